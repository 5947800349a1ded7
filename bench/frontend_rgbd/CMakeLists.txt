# Speed of the "rgbd" frontend (issue 5): time per frame for ingest, features and depth.
add_executable(bench_frontend_rgbd bench_frontend_rgbd.cpp)
target_link_libraries(bench_frontend_rgbd PRIVATE dekf_frontend_rgbd dekf_simulation_rgbd
  benchmark::benchmark)
target_compile_definitions(bench_frontend_rgbd PRIVATE DEKF_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
dekf_set_warnings(bench_frontend_rgbd)
