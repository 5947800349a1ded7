dekf_add_library(dekf_mapping
  SOURCES
    src/LandmarkMapPlot.cpp
  DEPS
    dekf_core
)

# Static dense map "static_map" (PCL cloud and OctoMap, dynamic objects kept out).
include(${CMAKE_CURRENT_SOURCE_DIR}/static_map.cmake OPTIONAL)
# Offscreen renders through OSMesa (target dekf_render).
include(${CMAKE_CURRENT_SOURCE_DIR}/render.cmake OPTIONAL)
