/// Regression (issue 5, offscreen export): with GLVND's libGL loaded before libOSMesa (as in a
/// process that also links VTK), plain gl* calls bind to libGL and draw nothing; the renderer
/// resolves its GL functions through OSMesaGetProcAddress and must still draw.

#include <dekf/mapping/Render.h>

#include <dlfcn.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <opencv2/imgcodecs.hpp>

#include <filesystem>
#include <string>

TEST(RenderWithLibGl, DrawsWhenLibGlBindsTheGlSymbols)
{
    // The condition this test is about: glBegin, looked up globally, is libGL's.
    void* sym = dlsym(RTLD_DEFAULT, "glBegin");
    ASSERT_NE(sym, nullptr);
    Dl_info info{};
    ASSERT_NE(dladdr(sym, &info), 0);
    ASSERT_NE(std::string(info.dli_fname).find("libGL.so"), std::string::npos) << info.dli_fname;

    dekf::mapping::RenderScene s;
    for (int i = 0; i < 100; ++i) s.trajectory_est.emplace_back(0.02 * i, 0.0, 0.0);
    dekf::mapping::RenderScene::Landmark l;
    l.p = {1.0, 1.0, 0.0};
    s.landmarks.push_back(l);
    dekf::mapping::RenderParams p;
    p.width_px = 320;
    p.height_px = 240;
    const auto dir = std::filesystem::temp_directory_path() /
                     ("dekf_test_render_libgl_" + std::to_string(getpid()));
    std::filesystem::create_directories(dir);
    const std::string file = (dir / "top.png").string();
    dekf::mapping::renderTopdown(s, p, file);
    const cv::Mat img = cv::imread(file, cv::IMREAD_COLOR);
    ASSERT_FALSE(img.empty());
    const auto v = dekf::mapping::topdownView(s, p);
    const Eigen::Vector2d uv = v.toPixel(1.0, 1.0);
    EXPECT_EQ(img.at<cv::Vec3b>(int(uv.y()), int(uv.x())), cv::Vec3b(255, 0, 0));  // blue (BGR)
    const Eigen::Vector2d mid = v.toPixel(1.0, 0.0);
    EXPECT_EQ(img.at<cv::Vec3b>(int(mid.y()), int(mid.x())), cv::Vec3b(0, 170, 0));  // green
    std::filesystem::remove_all(dir);
}
