# Issue 5: the "rgbd" frontend stage on synthetic scenes, the real MRPT sample and bad input.
dekf_add_test(test_frontend_rgbd
  SOURCES test_rgbd_frontend_sim.cpp test_rgbd_frontend_formats.cpp
  DEPS dekf_frontend_rgbd dekf_simulation_rgbd mrpt::obs mrpt::io mrpt::serialization
  LABEL integration)

dekf_add_test(test_frontend_rgbd_unit
  SOURCES test_rgbd_frontend_unit.cpp
  DEPS dekf_frontend_rgbd mrpt::obs mrpt::io mrpt::serialization
  LABEL unit)

# Issue 11: frame-to-frame visual odometry on synthetic matched point sets.
dekf_add_test(test_frontend_visual_odometry
  SOURCES test_visual_odometry.cpp
  DEPS dekf_frontend_rgbd
  LABEL unit)
