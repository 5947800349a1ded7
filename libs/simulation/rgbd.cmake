# Synthetic RGB-D rawlogs of a semi-static room (issue 4). Included by CMakeLists.txt here.
find_package(ZLIB REQUIRED)
dekf_add_library(dekf_simulation_rgbd
  SOURCES
    src/rgbd/RgbdScenario.cpp
    src/rgbd/RgbdScene.cpp
    src/rgbd/RgbdCamera.cpp
    src/rgbd/DiffDriveRobot.cpp
    src/rgbd/RgbdSimulator.cpp
    src/rgbd/RgbdGroundTruth.cpp
    src/rgbd/RandomScene.cpp
  DEPS
    dekf_core mrpt::obs mrpt::io mrpt::serialization mrpt::img Eigen3::Eigen
  PRIVATE_DEPS
    opencv_core opencv_imgproc opencv_imgcodecs Threads::Threads ZLIB::ZLIB
)
