dekf_add_test(test_models SOURCES test_models.cpp DEPS dekf_backend LABEL unit)
dekf_add_test(test_ekf SOURCES test_ekf.cpp DEPS dekf_backend LABEL unit)
dekf_add_test(test_state_analysis SOURCES test_state_analysis.cpp DEPS dekf_backend LABEL unit)
dekf_add_test(test_paper_study SOURCES test_paper_study.cpp DEPS dekf_app LABEL integration)
