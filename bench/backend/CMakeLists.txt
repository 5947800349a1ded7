add_executable(bench_ekf bench_ekf.cpp)
target_link_libraries(bench_ekf PRIVATE dekf_backend benchmark::benchmark)
dekf_set_warnings(bench_ekf)
