#pragma once
/// \file OffscreenGl.h
/// One OSMesa context bound to a colour buffer owned by this object, current in the calling
/// thread for the object's life time (OSMesa contexts are per thread: create, draw, read and
/// destroy in one thread).

#include <GL/gl.h>

#include <opencv2/core.hpp>

#include <cstdint>
#include <string>
#include <vector>

namespace dekf::mapping::detail
{
/// The GL entry points the renders use.
// clang-format off
#define DEKF_GL_FUNCTIONS(X)                                                                   \
    X(glBegin) X(glEnd) X(glClear) X(glClearColor) X(glClearDepth) X(glColor3ub)               \
    X(glColorPointer) X(glDepthFunc) X(glDisable) X(glEnable) X(glDisableClientState)          \
    X(glEnableClientState) X(glDrawArrays) X(glFinish) X(glFlush) X(glGetError) X(glLineStipple)          \
    X(glLineWidth) X(glLoadIdentity) X(glLoadMatrixd) X(glMatrixMode) X(glOrtho)               \
    X(glPointSize) X(glVertex3d) X(glVertexPointer) X(glViewport)
// clang-format on

/// GL functions resolved through OSMesaGetProcAddress, not by the dynamic linker: when a
/// process also loads libGL (GLVND; e.g. through VTK), a plain call to glBegin may bind to
/// libGL's dispatch, which knows nothing of the OSMesa context, and draw nothing.
struct GlApi
{
#define DEKF_GL_MEMBER(name) decltype(&::name) name = nullptr;
    DEKF_GL_FUNCTIONS(DEKF_GL_MEMBER)
#undef DEKF_GL_MEMBER
};

class OffscreenGl
{
   public:
    /// Creates an RGBA context with a 24-bit depth buffer and makes it current.
    /// Throws std::runtime_error mentioning `what` (the output file) on failure.
    OffscreenGl(int width_px, int height_px, const std::string& what);
    ~OffscreenGl();
    OffscreenGl(const OffscreenGl&) = delete;
    OffscreenGl& operator=(const OffscreenGl&) = delete;

    /// glFinish, check glGetError, and copy the buffer to a BGR image (row 0 at the top).
    cv::Mat readBgr() const;
    /// GL functions for this context.
    const GlApi& api() const { return api_; }

   private:
    void* ctx_ = nullptr;  ///< OSMesaContext
    GlApi api_;
    std::vector<uint8_t> rgba_;
    int width_px_;
    int height_px_;
    std::string what_;
};

}  // namespace dekf::mapping::detail
