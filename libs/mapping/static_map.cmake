# Mapping stage "static_map": static dense map (PCL cloud and OctoMap), dynamic objects kept out.
# PCL only in src/static_map/PclExport.cpp (its headers cost ~10 s per translation unit).
# The units of src/static_map (private headers): docs/mapping.md "Source layout".
find_package(PCL 1.13 REQUIRED COMPONENTS common io)
find_package(octomap REQUIRED)
dekf_add_library(dekf_static_map
  SOURCES
    src/static_map/StaticMap.cpp
    src/static_map/VoxelMap.cpp
    src/static_map/StructureModel.cpp
    src/static_map/Segmentation.cpp
    src/static_map/ChangeDetection.cpp
    src/static_map/OctoMapLayer.cpp
    src/static_map/Exporters.cpp
    src/static_map/KeyframeWorker.cpp
    src/static_map/PclExport.cpp
  DEPS
    dekf_core
  PRIVATE_DEPS
    ${PCL_COMMON_LIBRARIES} ${PCL_IO_LIBRARIES} ${OCTOMAP_LIBRARIES} Eigen3::Eigen
)
target_include_directories(dekf_static_map SYSTEM PRIVATE ${PCL_INCLUDE_DIRS} ${OCTOMAP_INCLUDE_DIRS})
target_compile_definitions(dekf_static_map PRIVATE ${PCL_DEFINITIONS})
# OctoMapLayer.cpp repeats liboctomap's ray traversal and must round as the library does: no
# fused multiply-add, whatever the flags (-march=native).
set_source_files_properties(src/static_map/OctoMapLayer.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=off")
