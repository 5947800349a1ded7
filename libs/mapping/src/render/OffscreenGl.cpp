/// \file OffscreenGl.cpp

#include "OffscreenGl.h"

#include <GL/osmesa.h>

#include <opencv2/imgproc.hpp>

#include <stdexcept>

namespace dekf::mapping::detail
{
namespace
{
template <typename F>
void resolve(F& f, const char* name, const std::string& what)
{
    f = reinterpret_cast<F>(OSMesaGetProcAddress(name));
    if (!f) throw std::runtime_error(what + ": OSMesa does not provide " + name);
}
}  // namespace

OffscreenGl::OffscreenGl(int width_px, int height_px, const std::string& what)
    : rgba_(static_cast<std::size_t>(width_px) * static_cast<std::size_t>(height_px) * 4u, 0),
      width_px_(width_px),
      height_px_(height_px),
      what_(what)
{
    OSMesaContext ctx = OSMesaCreateContextExt(OSMESA_RGBA, 24, 0, 0, nullptr);
    if (!ctx)
        throw std::runtime_error(what_ + ": cannot create the OSMesa context (RGBA, depth 24)");
    ctx_ = ctx;
    if (!OSMesaMakeCurrent(ctx, rgba_.data(), GL_UNSIGNED_BYTE, width_px_, height_px_))
    {
        OSMesaDestroyContext(ctx);
        ctx_ = nullptr;
        throw std::runtime_error(what_ + ": cannot make the OSMesa context current for " +
                                 std::to_string(width_px_) + "x" + std::to_string(height_px_) +
                                 " pixels");
    }
    try
    {
#define DEKF_GL_RESOLVE(name) resolve(api_.name, #name, what_);
        DEKF_GL_FUNCTIONS(DEKF_GL_RESOLVE)
#undef DEKF_GL_RESOLVE
    }
    catch (...)
    {
        OSMesaMakeCurrent(nullptr, nullptr, GL_UNSIGNED_BYTE, 0, 0);
        OSMesaDestroyContext(ctx);
        ctx_ = nullptr;
        throw;
    }
    // Row 0 of the buffer is the bottom row (GL's convention); readBgr() flips.
    OSMesaPixelStore(OSMESA_Y_UP, 1);
    api_.glViewport(0, 0, width_px_, height_px_);
}

OffscreenGl::~OffscreenGl()
{
    if (!ctx_) return;
    auto* ctx = static_cast<OSMesaContext>(ctx_);
    if (OSMesaGetCurrentContext() == ctx)
        OSMesaMakeCurrent(nullptr, nullptr, GL_UNSIGNED_BYTE, 0, 0);
    OSMesaDestroyContext(ctx);
}

cv::Mat OffscreenGl::readBgr() const
{
    api_.glFinish();
    const GLenum err = api_.glGetError();
    if (err != GL_NO_ERROR)
        throw std::runtime_error(what_ + ": OpenGL error " + std::to_string(err) +
                                 " while drawing");
    const cv::Mat rgba(height_px_, width_px_, CV_8UC4, const_cast<uint8_t*>(rgba_.data()));
    cv::Mat bgr;
    cv::cvtColor(rgba, bgr, cv::COLOR_RGBA2BGR);
    cv::flip(bgr, bgr, 0);
    return bgr;
}

}  // namespace dekf::mapping::detail
