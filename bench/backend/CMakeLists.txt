add_executable(bench_ekf bench_ekf.cpp)
target_link_libraries(bench_ekf PRIVATE dekf_backend benchmark::benchmark)
dekf_set_warnings(bench_ekf)
add_executable(bench_rgbd_backend bench_rgbd_backend.cpp)
target_include_directories(bench_rgbd_backend PRIVATE ${CMAKE_SOURCE_DIR}/test/backend)
target_link_libraries(bench_rgbd_backend PRIVATE dekf_backend benchmark::benchmark)
# The shipped config/rgbd.ini is read from the source tree.
target_compile_definitions(bench_rgbd_backend PRIVATE DEKF_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
dekf_set_warnings(bench_rgbd_backend)
