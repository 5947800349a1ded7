# Backend stage: the EKF (main filter, state analysis, individual filters of dynamic landmarks),
# one unit per phase of DynamicEkfBackend::process (docs/backend.md, code map).
# The covariance rank update compiled for AVX2 + FMA, in a library of its own with hidden
# symbols (its Eigen instantiations must not replace the baseline ones); called only on CPUs
# that have both (src/simd/RankUpdate.h).
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
  add_library(dekf_backend_avx2 SHARED src/simd/RankUpdateAvx2.cpp)
  target_link_libraries(dekf_backend_avx2 PRIVATE Eigen3::Eigen)
  target_compile_options(dekf_backend_avx2 PRIVATE -mavx2 -mfma)
  set_target_properties(dekf_backend_avx2 PROPERTIES
    CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
  dekf_set_warnings(dekf_backend_avx2)
endif()

dekf_add_library(dekf_backend
  SOURCES
    src/Models.cpp
    src/Se3Models.cpp
    src/EkfSlam.cpp
    src/Visibility.cpp
    src/BackendParams.cpp
    src/LandmarkRecord.cpp
    src/LandmarkMap.cpp
    src/Prediction.cpp
    src/Association.cpp
    src/MahalanobisAssociation.cpp
    src/DescriptorAssociation.cpp
    src/MainUpdate.cpp
    src/ChangeDetection.cpp
    src/VisibilityEvidence.cpp
    src/DepthImageEvidence.cpp
    src/IndividualFilters.cpp
    src/MapManagement.cpp
    src/DynamicEkfBackend.cpp
    src/PoseConsensus.cpp
    src/MovedObjectSearch.cpp
    src/GroundPlane.cpp
    src/simd/RankUpdate.cpp
  DEPS
    dekf_core mrpt::slam mrpt::math
)
if(TARGET dekf_backend_avx2)
  target_link_libraries(dekf_backend PRIVATE dekf_backend_avx2)
  target_compile_definitions(dekf_backend PRIVATE DEKF_HAVE_AVX2_RANK_UPDATE=1)
endif()
# The descriptor distances are (-2 q.d + |q|^2) + |d|^2 in that order on every machine: no fused
# multiply-add, even when the build adds -march=native (near-ties of the ratio test).
set_source_files_properties(src/DescriptorAssociation.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=off")
