dekf_add_library(dekf_mapping
  SOURCES
    src/LandmarkMapPlot.cpp
  DEPS
    dekf_core
)
