# support first: header-only helpers (dekf_test_support) used by the test folders below.
foreach(dir support core backend frontend frontend_rgbd simulation simulation_rgbd mapping render apps pipeline)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
