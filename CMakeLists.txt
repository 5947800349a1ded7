cmake_minimum_required(VERSION 3.25)
# C is needed: PCL's VTK dependency probes MPI for C.
project(dekf VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(DEKF_BUILD_TESTS "Build the GoogleTest suites" ON)
option(DEKF_BUILD_BENCH "Build the Google Benchmark programs" ON)
option(DEKF_WERROR "Treat warnings as errors" OFF)
option(DEKF_FUZZ "libFuzzer targets in test/fuzz (clang; scripts/fuzz.sh)" OFF)

# Output all binaries in one place so apps find plugins and tests find apps.
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)
set(CMAKE_ARCHIVE_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)
set(CMAKE_BUILD_RPATH ${CMAKE_BINARY_DIR}/lib)

find_package(MRPT 2.5 REQUIRED
  COMPONENTS core system config math poses random io serialization rtti obs maps slam bayes)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d)
find_package(Threads REQUIRED)

# Shared data (Oxford sequences, real rawlog, paper map): beside the checkout, never copied.
set(DEKF_SHARED_DATA_DIR "${CMAKE_SOURCE_DIR}/../shared/data" CACHE PATH
  "Folder with the shared test data (tests skip when it is absent)")
get_filename_component(DEKF_SHARED_DATA_DIR "${DEKF_SHARED_DATA_DIR}" ABSOLUTE)

include(cmake/DekfTargets.cmake)

if(DEKF_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
endif()
if(DEKF_BUILD_BENCH)
  find_package(benchmark REQUIRED)
endif()

add_subdirectory(libs/core)
add_subdirectory(libs/frontend)
add_subdirectory(libs/backend)
add_subdirectory(libs/mapping)
add_subdirectory(libs/simulation)
add_subdirectory(libs/app)
add_subdirectory(apps)
if(DEKF_FUZZ)
  add_subdirectory(test/fuzz)
endif()
if(DEKF_BUILD_TESTS)
  add_subdirectory(test)
endif()
if(DEKF_BUILD_BENCH)
  add_subdirectory(bench)
endif()
