add_executable(dekf-import main.cpp)
target_link_libraries(dekf-import PRIVATE dekf_app)
dekf_set_warnings(dekf-import)
