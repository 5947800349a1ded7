# Tests of the synthetic RGB-D rawlogs (issue 4).
dekf_add_test(test_simulation_rgbd
  SOURCES test_rgbd_config.cpp test_rgbd_scene.cpp test_rgbd_rawlog.cpp test_random_scene.cpp
  DEPS dekf_simulation_rgbd mrpt::maps opencv_core opencv_imgproc opencv_imgcodecs opencv_features2d
  LABEL integration)

# Test-only command line (the project's CLI is apps/dekf-simulate).
add_executable(rgbd_sim_tool rgbd_sim_tool.cpp)
target_link_libraries(rgbd_sim_tool PRIVATE dekf_simulation_rgbd)
dekf_set_warnings(rgbd_sim_tool)
