# Offscreen renders through OSMesa (no X server): target dekf_render.
# Included from libs/mapping/CMakeLists.txt; skipped with a message when OSMesa is absent.
find_package(PkgConfig QUIET)
if(PkgConfig_FOUND)
  pkg_check_modules(DEKF_OSMESA QUIET IMPORTED_TARGET osmesa)
endif()
find_path(DEKF_GL_INCLUDE_DIR GL/gl.h)
if(NOT DEKF_OSMESA_FOUND OR NOT DEKF_GL_INCLUDE_DIR)
  message(STATUS "dekf_render: OSMesa (pkg-config osmesa) or GL/gl.h not found, not built")
  return()
endif()

dekf_add_library(dekf_render
  SOURCES
    ${CMAKE_CURRENT_LIST_DIR}/src/render/RenderParams.cpp
    ${CMAKE_CURRENT_LIST_DIR}/src/render/OffscreenGl.cpp
    ${CMAKE_CURRENT_LIST_DIR}/src/render/Render.cpp
  DEPS
    dekf_core
  PRIVATE_DEPS
    ${OpenCV_LIBS}
    PkgConfig::DEKF_OSMESA
)
# Paths from this file's folder so the file also works when included from elsewhere.
target_include_directories(dekf_render PUBLIC ${CMAKE_CURRENT_LIST_DIR}/include)
target_include_directories(dekf_render PRIVATE ${OpenCV_INCLUDE_DIRS} ${DEKF_GL_INCLUDE_DIR}
  ${CMAKE_CURRENT_LIST_DIR}/src/render)
