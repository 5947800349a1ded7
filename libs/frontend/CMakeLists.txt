# Frontend stage: rawlog ingestion (range-bearing landmarks; RGB-D in features.cmake).
find_package(ZLIB REQUIRED)  # the rawlog reader reads gz and plain files through zlib
dekf_add_library(dekf_frontend
  SOURCES
    src/RawlogReader.cpp
    src/Odometry.cpp
    src/RangeBearingFrontend.cpp
  DEPS
    dekf_core mrpt::obs mrpt::io mrpt::serialization ZLIB::ZLIB
)

# Visual features (SURF and OpenCV detectors, depth processing): see features.cmake.
include(${CMAKE_CURRENT_SOURCE_DIR}/features.cmake OPTIONAL)
# RGB-D frontend stage "rgbd" (CObservation3DRangeScan + odometry, SURF with depth).
include(${CMAKE_CURRENT_SOURCE_DIR}/rgbd.cmake OPTIONAL)
