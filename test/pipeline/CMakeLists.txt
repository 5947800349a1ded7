# Issue 5: the RGB-D pipeline end to end (runs dekf-simulate and dekf-slam; about 2 min).
if(TARGET dekf_frontend_rgbd AND TARGET dekf_static_map)
  find_package(octomap REQUIRED)
  dekf_add_test(test_pipeline_rgbd
    SOURCES test_pipeline_rgbd.cpp
    DEPS dekf_core dekf_test_support ${OpenCV_LIBS} ${OCTOMAP_LIBRARIES}
    LABEL integration)
  target_include_directories(test_pipeline_rgbd PRIVATE ${OpenCV_INCLUDE_DIRS} ${OCTOMAP_INCLUDE_DIRS})
  add_dependencies(test_pipeline_rgbd dekf-slam dekf-simulate)
endif()

# Issue 11 (motion): another robot's odometry, and no odometry (visual odometry), with the
# shipped config. Issue 12 (drift): odometry drift of decimetres at the loop is not read as
# objects moving. Issue 13 (handheld): a hand-held camera under pose = se3.
if(TARGET dekf_frontend_rgbd AND TARGET dekf_static_map)
  foreach(name motion drift handheld)
    dekf_add_test(test_pipeline_${name}
      SOURCES test_pipeline_${name}.cpp
      DEPS dekf_core dekf_test_support
      LABEL integration)
    add_dependencies(test_pipeline_${name} dekf-slam dekf-simulate)
  endforeach()
endif()
