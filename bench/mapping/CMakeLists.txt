# Time per keyframe of the static dense map "static_map" at VGA and QVGA (issue 5).
if(TARGET dekf_static_map)
  add_executable(bench_mapping bench_mapping.cpp)
  target_include_directories(bench_mapping PRIVATE ${CMAKE_SOURCE_DIR}/test/mapping)
  target_link_libraries(bench_mapping PRIVATE dekf_static_map benchmark::benchmark)
  dekf_set_warnings(bench_mapping)
endif()
# Mapping time by quarter of a long run through the whole pipeline (growth of the cost per frame).
if(TARGET dekf_static_map AND TARGET dekf_frontend_rgbd AND TARGET dekf_backend)
  add_executable(mapping_long_run mapping_long_run.cpp)
  # the stages register themselves from static initialisers: keep them linked
  target_link_options(mapping_long_run PRIVATE "LINKER:--no-as-needed")
  target_link_libraries(mapping_long_run PRIVATE dekf_frontend_rgbd dekf_backend dekf_static_map)
  dekf_set_warnings(mapping_long_run)
endif()
