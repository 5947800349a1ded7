add_executable(dekf-features main.cpp)
target_link_libraries(dekf-features PRIVATE dekf_features)
dekf_set_warnings(dekf-features)
