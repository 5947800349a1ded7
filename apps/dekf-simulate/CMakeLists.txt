add_executable(dekf-simulate main.cpp)
target_link_libraries(dekf-simulate PRIVATE dekf_app)
dekf_set_warnings(dekf-simulate)
