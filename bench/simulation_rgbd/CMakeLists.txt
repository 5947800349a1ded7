# Speed of the synthetic RGB-D simulator (issue 4): frames per second and time per config.
add_executable(bench_simulation_rgbd bench_simulation_rgbd.cpp)
target_link_libraries(bench_simulation_rgbd PRIVATE dekf_simulation_rgbd benchmark::benchmark)
target_compile_definitions(bench_simulation_rgbd PRIVATE DEKF_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
dekf_set_warnings(bench_simulation_rgbd)
