# Visual features (issue 3): our SURF, the detector registry with OpenCV's detectors, depth at
# keypoints with back-projection and covariance, and the dekf-features evaluation app logic.
dekf_add_library(dekf_features
  SOURCES
    src/features/Surf.cpp
    src/features/Detectors.cpp
    src/features/Depth.cpp
    src/features/Evaluation.cpp
    src/features/FeaturesApp.cpp
  DEPS
    dekf_core ${OpenCV_LIBS} mrpt::obs mrpt::poses mrpt::img Eigen3::Eigen
)
target_include_directories(dekf_features PUBLIC ${OpenCV_INCLUDE_DIRS})
# SURF's kernels promise the same bits on every x86-64 (baseline and AVX2, and cv::fastAtan2's
# orientation bins): no fused multiply-add, even when the build adds -march=native.
set_source_files_properties(src/features/Surf.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=off")
