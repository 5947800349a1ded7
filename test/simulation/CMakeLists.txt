dekf_add_test(test_landmark_sim SOURCES test_landmark_sim.cpp DEPS dekf_simulation dekf_backend LABEL unit)
