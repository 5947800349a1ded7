dekf_add_library(dekf_core
  SOURCES
    src/AllocationLimit.cpp
    src/Config.cpp
    src/CommandLine.cpp
    src/Json.cpp
    src/Plugins.cpp
    src/Progress.cpp
    src/Stages.cpp
    src/Trajectory.cpp
    src/GroundTruth.cpp
    src/Gnuplot.cpp
    src/Interrupt.cpp
    src/SO3.cpp
    src/Simd.cpp
  DEPS
    mrpt::config mrpt::system mrpt::poses Eigen3::Eigen
)
