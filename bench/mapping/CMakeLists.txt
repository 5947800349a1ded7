# Time per keyframe of the static dense map "static_map" at VGA and QVGA (issue 5).
if(TARGET dekf_static_map)
  add_executable(bench_mapping bench_mapping.cpp)
  target_include_directories(bench_mapping PRIVATE ${CMAKE_SOURCE_DIR}/test/mapping)
  target_link_libraries(bench_mapping PRIVATE dekf_static_map benchmark::benchmark)
  dekf_set_warnings(bench_mapping)
endif()
