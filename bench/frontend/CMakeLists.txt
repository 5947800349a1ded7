# Feature detector speed (issue 3): our SURF against OpenCV's ORB, AKAZE, SIFT.
add_executable(bench_frontend_features bench_features.cpp)
target_link_libraries(bench_frontend_features PRIVATE dekf_features benchmark::benchmark)
target_compile_definitions(bench_frontend_features PRIVATE DEKF_SHARED_DATA_DIR="${DEKF_SHARED_DATA_DIR}")
dekf_set_warnings(bench_frontend_features)
