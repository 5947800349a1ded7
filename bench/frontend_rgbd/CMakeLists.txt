# Speed of the "rgbd" frontend (issue 5): time per frame for ingest, features and depth.
add_executable(bench_frontend_rgbd bench_frontend_rgbd.cpp)
target_link_libraries(bench_frontend_rgbd PRIVATE dekf_frontend_rgbd dekf_simulation_rgbd
  benchmark::benchmark)
target_compile_definitions(bench_frontend_rgbd PRIVATE DEKF_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
dekf_set_warnings(bench_frontend_rgbd)

# Issue 11: visual odometry candidates (ours against OpenCV contrib's rgbd module) on a rawlog
# with ground truth; accuracy, drift and time per frame.
find_package(OpenCV 4 QUIET COMPONENTS core imgproc rgbd)
if(OpenCV_rgbd_FOUND OR TARGET opencv_rgbd)
  add_executable(vo_candidates vo_candidates.cpp)
  target_link_libraries(vo_candidates PRIVATE dekf_frontend_rgbd opencv_rgbd opencv_imgproc)
  target_include_directories(vo_candidates PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_compile_definitions(vo_candidates PRIVATE DEKF_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  dekf_set_warnings(vo_candidates)
else()
  message(STATUS "OpenCV contrib rgbd module not found: vo_candidates not built")
endif()

# Issue 14: consistency (NEES) of the frontend's motion against the robot's ground truth.
add_executable(motion_consistency motion_consistency.cpp)
target_link_libraries(motion_consistency PRIVATE dekf_frontend_rgbd dekf_backend)
target_compile_definitions(motion_consistency PRIVATE DEKF_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
dekf_set_warnings(motion_consistency)
