# Header-only helpers shared by the tests that run the apps (TestSupport.h).
add_library(dekf_test_support INTERFACE)
target_include_directories(dekf_test_support INTERFACE ${CMAKE_CURRENT_SOURCE_DIR})
