add_executable(dekf-experiment main.cpp)
target_link_libraries(dekf-experiment PRIVATE dekf_app)
dekf_set_warnings(dekf-experiment)
