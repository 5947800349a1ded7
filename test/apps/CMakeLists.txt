add_library(dekf_test_plugin SHARED test_plugin.cpp)
target_link_libraries(dekf_test_plugin PRIVATE dekf_core)
dekf_set_warnings(dekf_test_plugin)

dekf_add_test(test_apps SOURCES test_apps.cpp DEPS dekf_core dekf_test_support mrpt::obs mrpt::io mrpt::serialization LABEL integration)
# The CLI tests run the apps and load the plugin.
add_dependencies(test_apps dekf-slam dekf-simulate dekf-experiment dekf_test_plugin)

# Issue 5: batch runs of dekf-slam (several rawlogs, parallel jobs, summary table).
dekf_add_test(test_batch SOURCES test_batch.cpp DEPS dekf_core dekf_test_support LABEL integration)
add_dependencies(test_batch dekf-slam dekf-simulate)
# Issue 14: the robot NEES of the evaluation (every step with a covariance, its position and
# rotation parts).
dekf_add_test(test_evaluation SOURCES test_evaluation.cpp DEPS dekf_app LABEL unit)
# Issue 5: the RGB-D ground-truth evaluation (contamination, landmark truth, detections).
if(TARGET dekf_simulation_rgbd)
  dekf_add_test(test_rgbd_evaluation SOURCES test_rgbd_evaluation.cpp DEPS dekf_app LABEL unit)
endif()
# Issue 11: dekf-import tum and lens distortion in the RGB-D frontend (real fr1/desk frames).
if(TARGET dekf_frontend_rgbd)
  dekf_add_test(test_import_tum SOURCES test_import_tum.cpp
    DEPS dekf_app dekf_frontend_rgbd dekf_test_support ${OpenCV_LIBS} mrpt::obs mrpt::io mrpt::serialization
    LABEL integration)
  target_include_directories(test_import_tum PRIVATE ${OpenCV_INCLUDE_DIRS})
  add_dependencies(test_import_tum dekf-import)
endif()
# Issue 12: the RGB-D study (dekf-experiment, [experiment] kind = rgbd) on two seeds of the small
# scene: results.csv, report.json/md, same seeds give the same results, bad input. About a minute
# on 2 cores (two studies of 4 runs).
if(TARGET dekf_simulation_rgbd AND TARGET dekf_frontend_rgbd)
  dekf_add_test(test_rgbd_study SOURCES test_rgbd_study.cpp DEPS dekf_core dekf_test_support LABEL integration)
  add_dependencies(test_rgbd_study dekf-experiment)
endif()
