if(NOT TARGET dekf_render)
  message(STATUS "test_render: dekf_render not built (no OSMesa), skipped")
  return()
endif()

dekf_add_test(test_render
  SOURCES test_render.cpp
  DEPS dekf_render ${OpenCV_LIBS}
  LABEL unit)
target_include_directories(test_render PRIVATE ${OpenCV_INCLUDE_DIRS})

if(TARGET benchmark::benchmark)
  add_executable(bench_render bench_render.cpp)
  target_link_libraries(bench_render PRIVATE dekf_render benchmark::benchmark)
  dekf_set_warnings(bench_render)
endif()

# Regression: libGL (GLVND) loaded ahead of libOSMesa must not break the renders.
find_library(DEKF_LIBGL_FOR_TEST NAMES GL)
if(DEKF_LIBGL_FOR_TEST)
  dekf_add_test(test_render_libgl
    SOURCES test_render_libgl.cpp
    DEPS -Wl,--no-as-needed ${DEKF_LIBGL_FOR_TEST} dekf_render ${OpenCV_LIBS} ${CMAKE_DL_LIBS}
    LABEL unit)
  target_include_directories(test_render_libgl PRIVATE ${OpenCV_INCLUDE_DIRS})
endif()
