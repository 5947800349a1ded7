# Frontend stage "rgbd" (issue 5): CObservation3DRangeScan + odometry rawlogs into Point3D steps
# with SURF (or another registered detector) and depth. Registers itself in frontendRegistry().
dekf_add_library(dekf_frontend_rgbd
  SOURCES
    src/rgbd/OpenCvThreads.cpp
    src/rgbd/RgbdFrontend.cpp
    src/rgbd/VisualOdometry.cpp
  DEPS
    dekf_frontend dekf_features ${OpenCV_LIBS} mrpt::obs mrpt::img mrpt::poses mrpt::system
)
