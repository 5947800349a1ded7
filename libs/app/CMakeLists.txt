# The applications' logic (tiny mains under apps/ call these), so tests can drive them.
dekf_add_library(dekf_app
  SOURCES
    src/Evaluation.cpp
    src/SlamApp.cpp
    src/BatchRunner.cpp
    src/Slurm.cpp
    src/SimulateApp.cpp
    src/ExperimentApp.cpp
    src/RgbdStudy.cpp
    src/ImportApp.cpp
    src/TumLists.cpp
  DEPS
    dekf_core dekf_frontend dekf_backend dekf_mapping dekf_simulation Threads::Threads
    mrpt::obs mrpt::io mrpt::serialization mrpt::img
)
# dekf-import reads the TUM images with OpenCV.
target_link_libraries(dekf_app PRIVATE ${OpenCV_LIBS})
target_include_directories(dekf_app PRIVATE ${OpenCV_INCLUDE_DIRS})
# Stage libraries register their implementations from static initialisers: keep them linked
# even where no symbol of theirs is referenced.
target_link_options(dekf_app PUBLIC "LINKER:--no-as-needed")
if(TARGET dekf_simulation_rgbd)
  # RGB-D simulator (dekf-simulate mode rgbd) and the RGB-D ground-truth evaluation.
  target_sources(dekf_app PRIVATE src/RgbdEvaluation.cpp)
  target_link_libraries(dekf_app PUBLIC dekf_simulation_rgbd PRIVATE ${OpenCV_LIBS})
  target_include_directories(dekf_app PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_compile_definitions(dekf_app PUBLIC DEKF_HAVE_RGBD_SIM=1)
endif()
# Optional stages and the renderer, each when its target is part of the build (they register
# themselves: linking is all it takes).
if(TARGET dekf_frontend_rgbd)
  target_link_libraries(dekf_app PUBLIC dekf_frontend_rgbd)
  target_compile_definitions(dekf_app PUBLIC DEKF_HAVE_FRONTEND_RGBD=1)
endif()
if(TARGET dekf_static_map)
  target_link_libraries(dekf_app PUBLIC dekf_static_map)
  target_compile_definitions(dekf_app PUBLIC DEKF_HAVE_STATIC_MAP=1)
endif()
if(TARGET dekf_render)
  target_link_libraries(dekf_app PUBLIC dekf_render)
  target_compile_definitions(dekf_app PUBLIC DEKF_HAVE_RENDER=1)
endif()
