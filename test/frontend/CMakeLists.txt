# Issue 3: SURF, detector registry, depth side and the dekf-features app.
dekf_add_test(test_frontend_surf
  SOURCES test_surf.cpp
  DEPS dekf_features
  LABEL unit)

dekf_add_test(test_frontend_detectors
  SOURCES test_detectors.cpp
  DEPS dekf_features
  LABEL unit)

dekf_add_test(test_frontend_depth
  SOURCES test_depth.cpp
  DEPS dekf_features mrpt::maps mrpt::io mrpt::serialization
  LABEL unit)

dekf_add_test(test_frontend_features_app
  SOURCES test_features_app.cpp
  DEPS dekf_features
  LABEL integration)

# Runs on the shared Oxford data (skips when ../shared/data/oxford is absent); about 20 s.
dekf_add_test(test_frontend_oxford
  SOURCES test_oxford.cpp
  DEPS dekf_features
  LABEL integration)
add_dependencies(test_frontend_features_app dekf-features)

# Issue 11: the odometry track of the RGB-D frontend (interpolation, noise model, wrap-around).
dekf_add_test(test_frontend_odometry
  SOURCES test_odometry.cpp
  DEPS dekf_frontend mrpt::obs
  LABEL unit)

# Issue 15: the rawlog reader keeps the good part of a truncated or corrupt file.
dekf_add_test(test_frontend_rawlog_reader
  SOURCES test_rawlog_reader.cpp
  DEPS dekf_frontend mrpt::obs mrpt::io mrpt::serialization
  LABEL unit)
