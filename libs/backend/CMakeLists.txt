# Backend stage: the EKF (main filter, state analysis, individual filters of dynamic landmarks),
# one unit per phase of DynamicEkfBackend::process (docs/backend.md, code map).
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
  DEPS
    dekf_core mrpt::slam mrpt::math
)
