# Backend stage: the EKF (main filter, state analysis, individual filters of dynamic landmarks).
dekf_add_library(dekf_backend
  SOURCES
    src/Models.cpp
    src/EkfSlam.cpp
    src/Visibility.cpp
    src/DynamicEkfBackend.cpp
    src/PoseConsensus.cpp
  DEPS
    dekf_core mrpt::slam mrpt::math
)
