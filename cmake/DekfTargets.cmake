# Helpers shared by every target of the project.

# Warnings on, for every project target (not for third-party headers).
function(dekf_set_warnings target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic)
  if(DEKF_WERROR)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
endfunction()

# dekf_add_library(name SOURCES ... DEPS ...): a shared library with include/ public.
function(dekf_add_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS;PRIVATE_DEPS" ${ARGN})
  add_library(${name} SHARED ${ARG_SOURCES})
  target_include_directories(${name} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_link_libraries(${name} PUBLIC ${ARG_DEPS} PRIVATE ${ARG_PRIVATE_DEPS})
  dekf_set_warnings(${name})
endfunction()

# dekf_add_test(name SOURCES ... DEPS ... LABEL unit|integration)
function(dekf_add_test name)
  cmake_parse_arguments(ARG "" "LABEL" "SOURCES;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} GTest::gtest GTest::gtest_main)
  target_compile_definitions(${name} PRIVATE
    DEKF_SHARED_DATA_DIR="${DEKF_SHARED_DATA_DIR}"
    DEKF_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
    DEKF_BIN_DIR="${CMAKE_RUNTIME_OUTPUT_DIRECTORY}"
    DEKF_LIB_DIR="${CMAKE_LIBRARY_OUTPUT_DIRECTORY}")
  dekf_set_warnings(${name})
  if(NOT ARG_LABEL)
    set(ARG_LABEL unit)
  endif()
  gtest_discover_tests(${name} PROPERTIES LABELS ${ARG_LABEL} DISCOVERY_TIMEOUT 60)
endfunction()
