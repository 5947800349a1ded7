# The applications' logic (tiny mains under apps/ call these), so tests can drive them.
dekf_add_library(dekf_app
  SOURCES
    src/Evaluation.cpp
    src/SlamApp.cpp
    src/SimulateApp.cpp
    src/ExperimentApp.cpp
  DEPS
    dekf_core dekf_frontend dekf_backend dekf_mapping dekf_simulation Threads::Threads
)
# Stage libraries register their implementations from static initialisers: keep them linked
# even where no symbol of theirs is referenced.
target_link_options(dekf_app PUBLIC "LINKER:--no-as-needed")
if(TARGET dekf_simulation_rgbd)
  target_link_libraries(dekf_app PUBLIC dekf_simulation_rgbd)
  target_compile_definitions(dekf_app PRIVATE DEKF_HAVE_RGBD_SIM=1)
endif()
