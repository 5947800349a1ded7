# Synthetic data: the 2D landmark world of the paper (this file) and RGB-D rooms (rgbd.cmake).
dekf_add_library(dekf_simulation
  SOURCES
    src/LandmarkSimulator.cpp
  DEPS
    dekf_core mrpt::obs mrpt::io mrpt::serialization
)
include(${CMAKE_CURRENT_SOURCE_DIR}/rgbd.cmake OPTIONAL)
