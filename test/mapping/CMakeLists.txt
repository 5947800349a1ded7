# Tests of the static dense map "static_map" (issue 5, Mapping).
if(TARGET dekf_static_map)
  find_package(octomap REQUIRED)
  find_package(PCL 1.13 REQUIRED COMPONENTS common io)
  dekf_add_test(test_static_map
    SOURCES test_static_map.cpp
    DEPS dekf_static_map ${OCTOMAP_LIBRARIES}
    LABEL unit)
  target_include_directories(test_static_map SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})

  dekf_add_test(test_static_map_files
    SOURCES test_static_map_files.cpp
    DEPS dekf_static_map ${OCTOMAP_LIBRARIES} ${PCL_IO_LIBRARIES} ${PCL_COMMON_LIBRARIES}
    LABEL unit)
  target_include_directories(test_static_map_files SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS}
    ${PCL_INCLUDE_DIRS})
endif()

if(TARGET dekf_static_map AND TARGET dekf_simulation_rgbd)
  dekf_add_test(test_static_map_sim
    SOURCES test_static_map_sim.cpp
    DEPS dekf_static_map dekf_simulation_rgbd mrpt::obs mrpt::io opencv_core opencv_imgcodecs
    LABEL integration)
endif()

# Tests of the units of src/static_map (private headers; docs/mapping.md "Source layout").
if(TARGET dekf_static_map)
  foreach(unit voxels structure segmentation change octomap export worker)
    dekf_add_test(test_static_map_${unit}
      SOURCES test_static_map_${unit}.cpp
      DEPS dekf_static_map ${OCTOMAP_LIBRARIES}
      LABEL unit)
    target_include_directories(test_static_map_${unit} PRIVATE
      ${PROJECT_SOURCE_DIR}/libs/mapping/src/static_map)
    target_include_directories(test_static_map_${unit} SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  endforeach()
endif()
