add_executable(dekf-slam main.cpp)
target_link_libraries(dekf-slam PRIVATE dekf_app)
dekf_set_warnings(dekf-slam)
