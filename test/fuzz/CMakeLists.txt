# Issue 15, item 2: libFuzzer targets. Built only with -DDEKF_FUZZ=ON and clang
# (scripts/fuzz.sh configures build-fuzz/ so, with ASan and UBSan on every translation unit).
foreach(t fuzz_rawlog fuzz_config fuzz_ground_truth fuzz_tum_lists)
  add_executable(${t} ${t}.cpp)
  # Without ASan, dekf's capped operator new in the executable (libFuzzer's runtime puts
  # libstdc++ first among the libraries, so the library's definition would not be used). With
  # ASan, ASan's allocator stays in charge (its delete would report ours as a mismatch).
  if(NOT CMAKE_CXX_FLAGS MATCHES "address")
    target_sources(${t} PRIVATE ${PROJECT_SOURCE_DIR}/libs/core/src/CappedNew.cpp)
  endif()
  target_compile_options(${t} PRIVATE -fsanitize=fuzzer)
  target_link_options(${t} PRIVATE -fsanitize=fuzzer -Wl,--no-as-needed)
endforeach()
target_link_libraries(fuzz_rawlog PRIVATE dekf_frontend)
target_link_libraries(fuzz_config PRIVATE dekf_frontend dekf_backend)
target_link_libraries(fuzz_ground_truth PRIVATE dekf_core)
# The TUM list parser alone (dekf_app would bring the whole pipeline into the fuzz build).
target_sources(fuzz_tum_lists PRIVATE ${PROJECT_SOURCE_DIR}/libs/app/src/TumLists.cpp)
target_include_directories(fuzz_tum_lists PRIVATE ${PROJECT_SOURCE_DIR}/libs/app/include)
