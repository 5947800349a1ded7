# Issue 11: core helpers (TUM camera-trajectory metrics, timestamp association, key suggestions).
dekf_add_test(test_core SOURCES test_trajectory_metrics.cpp test_config_suggest.cpp
  test_config_base.cpp test_allocation_limit.cpp test_ground_truth_fuzz.cpp test_command_line.cpp test_simd.cpp DEPS dekf_core LABEL unit)
target_compile_definitions(test_core PRIVATE DEKF_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
