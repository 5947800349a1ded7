/// Offscreen renders (issue 5, "Offscreen export through OSMesa"): geometry at the right
/// pixels, parallel renders, determinism, clear errors.

#include <dekf/mapping/Render.h>

#include <gtest/gtest.h>
#include <unistd.h>

#include <opencv2/imgcodecs.hpp>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <set>
#include <thread>

namespace fs = std::filesystem;
using dekf::mapping::RenderParams;
using dekf::mapping::RenderScene;
using dekf::mapping::RenderStats;

namespace
{
// Colours the renderer uses (BGR), see Render.cpp.
const cv::Vec3b kStaticBgr(255, 0, 0), kNewBgr(0, 0, 255), kOldBgr(0, 140, 255), kEstBgr(0, 170, 0),
    kGtBgr(60, 60, 60);
// Ring colours (BGR), none equal to a renderer colour.
const std::array<std::array<uint8_t, 3>, 4> kRing = {
    {{200, 180, 40}, {40, 180, 200}, {120, 60, 200}, {80, 200, 120}}};
const std::array<uint8_t, 3> kCeilingBgr = {255, 0, 255};

constexpr int kNanPoints = 7;
constexpr int kCeilingPoints = 50;

fs::path tempDir()
{
    const fs::path d = fs::temp_directory_path() / ("dekf_test_render_" + std::to_string(getpid()));
    fs::create_directories(d);
    return d;
}

/// Removes the temp folder at the end unless DEKF_KEEP_TEST_OUTPUT is set (to look at the PNGs).
class RemoveTempDir : public ::testing::Environment
{
   public:
    void TearDown() override
    {
        if (std::getenv("DEKF_KEEP_TEST_OUTPUT")) return;
        std::error_code ec;
        fs::remove_all(tempDir(), ec);
    }
};
[[maybe_unused]] ::testing::Environment* const kRemoveTempDir =
    ::testing::AddGlobalTestEnvironment(new RemoveTempDir);

RenderScene syntheticScene(double shift = 0)
{
    RenderScene s;
    const int n = 4000;
    for (int i = 0; i < n; ++i)
    {
        const double a = 2 * M_PI * i / n;
        const double z = 1.5 * ((i * 37) % 100) / 100.0;
        s.points.emplace_back(float(3 * std::cos(a) + shift), float(3 * std::sin(a)), float(z));
        s.points_bgr.push_back(kRing[(i / 250) % 4]);
    }
    for (int i = 0; i < kCeilingPoints; ++i)  // a ceiling over the centre: not drawn
    {
        s.points.emplace_back(float(0.01 * i + shift), 0.2f, 2.5f);
        s.points_bgr.push_back(kCeilingBgr);
    }
    const float nan = std::numeric_limits<float>::quiet_NaN();
    for (int i = 0; i < kNanPoints; ++i)
    {
        s.points.emplace_back(nan, 1.0f, 1.0f);
        s.points_bgr.push_back(kCeilingBgr);
    }
    // Square trajectory, 2 m side; truth offset by 5 cm.
    for (int k = 0; k <= 4; ++k)
    {
        const double c[5][2] = {{-1, -1}, {1, -1}, {1, 1}, {-1, 1}, {-1, -1}};
        s.trajectory_est.emplace_back(c[k][0] + shift, c[k][1], 0.3);
        s.trajectory_gt.emplace_back(c[k][0] + 0.05 + shift, c[k][1] + 0.05, 0.3);
    }
    RenderScene::Landmark a, b, d;
    a.p = {1.5 + shift, 1.8, 0.5};
    b.p = {-1.6 + shift, 0.4, 0.5};
    d.p = {0.8 + shift, -1.8, 0.5};
    d.dynamic = true;
    d.has_old_place = true;
    d.p_old = {-1.0 + shift, -1.8, 0.5};
    s.landmarks = {a, b, d};
    s.title = "synthetic ring";
    return s;
}

RenderParams smallParams()
{
    RenderParams p;
    p.width_px = 800;
    p.height_px = 600;
    return p;
}

std::string bytes(const fs::path& f)
{
    std::ifstream in(f, std::ios::binary);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

/// Number of pixels of exactly `c` within `r` pixels of (u, v).
int countNear(const cv::Mat& img, const Eigen::Vector2d& uv, int r, const cv::Vec3b& c)
{
    int n = 0;
    for (int v = int(uv.y()) - r; v <= int(uv.y()) + r; ++v)
        for (int u = int(uv.x()) - r; u <= int(uv.x()) + r; ++u)
            if (u >= 0 && v >= 0 && u < img.cols && v < img.rows && img.at<cv::Vec3b>(v, u) == c)
                ++n;
    return n;
}
int countColour(const cv::Mat& img, const cv::Vec3b& c)
{
    int n = 0;
    for (int v = 0; v < img.rows; ++v)
        for (int u = 0; u < img.cols; ++u) n += img.at<cv::Vec3b>(v, u) == c;
    return n;
}
std::size_t distinctColours(const cv::Mat& img)
{
    std::set<uint32_t> s;
    for (int v = 0; v < img.rows; ++v)
        for (int u = 0; u < img.cols; ++u)
        {
            const auto& p = img.at<cv::Vec3b>(v, u);
            s.insert(uint32_t(p[0]) | uint32_t(p[1]) << 8 | uint32_t(p[2]) << 16);
        }
    return s.size();
}
}  // namespace

TEST(Render, TopdownGeometryAtTheRightPixels)
{
    const auto dir = tempDir();
    const RenderScene s = syntheticScene();
    const RenderParams p = smallParams();
    const auto file = dir / "render_topdown.png";
    RenderStats st;
    renderTopdown(s, p, file.string(), &st);
    EXPECT_FALSE(fs::exists(dir / "render_topdown.tmp.png"));
    EXPECT_EQ(st.points_nan, std::size_t(kNanPoints));
    EXPECT_EQ(st.points_ceiling, std::size_t(kCeilingPoints));
    EXPECT_EQ(st.points_drawn, std::size_t(4000));
    EXPECT_EQ(st.landmarks_drawn, 4u);  // 2 static, 1 new place, 1 old place
    EXPECT_FALSE(st.empty);

    const cv::Mat img = cv::imread(file.string(), cv::IMREAD_COLOR);
    ASSERT_FALSE(img.empty());
    EXPECT_EQ(img.cols, p.width_px);
    EXPECT_EQ(img.rows, p.height_px);

    const auto v = dekf::mapping::topdownView(s, p);
    // Bounds: the ring (radius 3) plus the margin, widened in x for 4:3.
    EXPECT_NEAR(v.y_max - v.y_min, 6 + 2 * p.topdown_margin_m, 1e-6);
    EXPECT_NEAR((v.x_max - v.x_min) / (v.y_max - v.y_min), 4.0 / 3.0, 1e-9);

    const int half = int(p.landmark_size_px / 2);
    for (int i : {0, 1})
        EXPECT_GE(
            countNear(img, v.toPixel(s.landmarks[i].p.x(), s.landmarks[i].p.y()), half, kStaticBgr),
            9)
            << "static landmark " << i;
    const auto& d = s.landmarks[2];
    EXPECT_GE(countNear(img, v.toPixel(d.p.x(), d.p.y()), half, kNewBgr), 9);
    // Hollow old place: orange ring around a white centre.
    const Eigen::Vector2d old_uv = v.toPixel(d.p_old.x(), d.p_old.y());
    EXPECT_GE(countNear(img, old_uv, half + 1, kOldBgr), 9);
    EXPECT_EQ(img.at<cv::Vec3b>(int(old_uv.y()), int(old_uv.x())), cv::Vec3b(255, 255, 255));
    // Nothing red or blue far from the landmarks (outside the legend swatches).
    EXPECT_EQ(countNear(img, v.toPixel(0, 0), 20, kNewBgr), 0);

    // Trajectories: the estimate's corner (1, -1) and the truth's dashes.
    EXPECT_GE(countNear(img, v.toPixel(1, -1), 3, kEstBgr), 3);
    EXPECT_GT(countColour(img, kEstBgr), 500);
    EXPECT_GT(countColour(img, kGtBgr), 200);
    // Ring colours present, ceiling colour absent, many colours in all.
    for (const auto& c : kRing) EXPECT_GT(countColour(img, cv::Vec3b(c[0], c[1], c[2])), 200);
    EXPECT_EQ(countColour(img, cv::Vec3b(kCeilingBgr[0], kCeilingBgr[1], kCeilingBgr[2])), 0);
    EXPECT_GT(distinctColours(img), 12u);
    // A ring point lands where the bounds say: (3, 0) -> right of the centre.
    EXPECT_GE(countNear(img, v.toPixel(3, 0), 2, cv::Vec3b(kRing[0][0], kRing[0][1], kRing[0][2])),
              1);
}

TEST(Render, PerspectiveNonBlankWithPointColours)
{
    const auto dir = tempDir();
    const RenderScene s = syntheticScene();
    const RenderParams p = smallParams();
    const auto file = dir / "render_3d.png";
    RenderStats st;
    renderPerspective(s, p, file.string(), &st);
    EXPECT_EQ(st.points_nan, std::size_t(kNanPoints));
    const cv::Mat img = cv::imread(file.string(), cv::IMREAD_COLOR);
    ASSERT_FALSE(img.empty());
    EXPECT_EQ(img.cols, p.width_px);
    EXPECT_EQ(img.rows, p.height_px);
    for (const auto& c : kRing) EXPECT_GT(countColour(img, cv::Vec3b(c[0], c[1], c[2])), 200);
    EXPECT_GT(countColour(img, kEstBgr), 300);
    EXPECT_GT(countColour(img, kStaticBgr), 2 * 25);
    EXPECT_GT(countColour(img, kNewBgr), 25);
    EXPECT_GT(distinctColours(img), 12u);
}

TEST(Render, HeightColoursWithoutPointColours)
{
    const auto dir = tempDir();
    RenderScene s = syntheticScene();
    s.points_bgr.clear();
    const auto file = dir / "height.png";
    renderTopdown(s, smallParams(), file.string());
    const cv::Mat img = cv::imread(file.string(), cv::IMREAD_COLOR);
    ASSERT_FALSE(img.empty());
    for (const auto& c : kRing) EXPECT_EQ(countColour(img, cv::Vec3b(c[0], c[1], c[2])), 0);
    EXPECT_GT(distinctColours(img), 30u);  // a colour ramp
}

TEST(Render, EmptySceneGivesAValidImage)
{
    const auto dir = tempDir();
    RenderScene s;
    RenderStats st;
    const RenderParams p = smallParams();
    for (const char* name : {"empty_top.png", "empty_3d.png"})
    {
        const auto file = dir / name;
        if (std::string(name) == "empty_top.png")
            renderTopdown(s, p, file.string(), &st);
        else
            renderPerspective(s, p, file.string(), &st);
        EXPECT_TRUE(st.empty);
        EXPECT_EQ(st.points_drawn, 0u);
        const cv::Mat img = cv::imread(file.string(), cv::IMREAD_COLOR);
        ASSERT_FALSE(img.empty()) << name;
        EXPECT_EQ(img.cols, p.width_px);
        EXPECT_GT(distinctColours(img), 3u) << name;  // grid, legend, text
    }
}

TEST(Render, ParallelThreadsGiveTheSameBytesAsSequential)
{
    const auto dir = tempDir();
    const RenderScene a = syntheticScene(0), b = syntheticScene(0.7);
    RenderParams pa = smallParams(), pb = smallParams();
    pb.width_px = 640;
    pb.height_px = 640;
    pb.view_azimuth_deg = 30;
    auto renderAll = [&](const std::string& tag, const RenderScene& s, const RenderParams& p)
    {
        renderTopdown(s, p, (dir / (tag + "_top.png")).string());
        renderPerspective(s, p, (dir / (tag + "_3d.png")).string());
    };
    renderAll("seq_a", a, pa);
    renderAll("seq_b", b, pb);
    for (int round = 0; round < 2; ++round)
    {
        std::thread ta([&] { renderAll("par_a", a, pa); });
        std::thread tb([&] { renderAll("par_b", b, pb); });
        ta.join();
        tb.join();
        for (const char* tag : {"a", "b"})
            for (const char* view : {"_top.png", "_3d.png"})
            {
                const auto seq = bytes(dir / (std::string("seq_") + tag + view));
                ASSERT_FALSE(seq.empty());
                EXPECT_EQ(seq, bytes(dir / (std::string("par_") + tag + view)))
                    << tag << view << " round " << round;
            }
    }
    EXPECT_NE(bytes(dir / "seq_a_top.png"), bytes(dir / "seq_b_top.png"));
}

TEST(Render, SameSceneSameBytes)
{
    const auto dir = tempDir();
    const RenderScene s = syntheticScene();
    const RenderParams p = smallParams();
    renderTopdown(s, p, (dir / "det1.png").string());
    renderTopdown(s, p, (dir / "det2.png").string());
    EXPECT_EQ(bytes(dir / "det1.png"), bytes(dir / "det2.png"));
    renderPerspective(s, p, (dir / "det3.png").string());
    renderPerspective(s, p, (dir / "det4.png").string());
    EXPECT_EQ(bytes(dir / "det3.png"), bytes(dir / "det4.png"));
}

namespace
{
std::string errorOf(const std::function<void()>& f)
{
    try
    {
        f();
    }
    catch (const std::exception& e)
    {
        return e.what();
    }
    return "<no error>";
}
}  // namespace

TEST(Render, BadParamsNameSectionKeyValue)
{
    RenderParams p;
    p.width_px = 10;
    EXPECT_NE(errorOf([&] { p.validate(); }).find("render.width_px = 10 violates"),
              std::string::npos);
    p = RenderParams();
    p.view_fov_deg = 170;
    EXPECT_NE(errorOf([&] { p.validate(); })
                  .find("render.view_fov_deg = 170 violates 1 < view_fov_deg < 170"),
              std::string::npos);
    p = RenderParams();
    p.point_size_px = 0;
    EXPECT_NE(errorOf([&] { p.validate(); }).find("point_size_px = 0"), std::string::npos);
    p = RenderParams();
    p.view_elevation_deg = 90;
    EXPECT_NE(errorOf([&] { p.validate(); }).find("view_elevation_deg = 90"), std::string::npos);
    p = RenderParams();
    p.height_px = 9000;
    // The render functions check too, before any drawing.
    EXPECT_NE(errorOf([&] { renderTopdown(syntheticScene(), p, (tempDir() / "x.png").string()); })
                  .find("render.height_px = 9000"),
              std::string::npos);

    const auto cfg = dekf::core::Config::fromText("[view]\nview_distance_factor = -2\n", "bad.ini");
    RenderParams q;
    const std::string e = errorOf([&] { q.load(cfg, "view"); });
    EXPECT_NE(e.find("bad.ini"), std::string::npos) << e;
    EXPECT_NE(e.find("view.view_distance_factor = -2"), std::string::npos) << e;
    const auto cfg2 = dekf::core::Config::fromText("[render]\nwidth_px = wide\n", "bad2.ini");
    EXPECT_NE(errorOf([&] { q.load(cfg2); }).find("width_px"), std::string::npos);
}

TEST(Render, ShippedConfigLoadsAndEqualsDefaults)
{
    const auto cfg =
        dekf::core::Config::fromFile(std::string(DEKF_SOURCE_DIR) + "/config/rgbd.ini");
    RenderParams p;
    p.load(cfg);
    for (const auto& sec : cfg.sections())  // the other stages' sections are not read here
        if (sec != "render") cfg.markSectionUsed(sec);
    EXPECT_NO_THROW(cfg.checkAllUsed());  // every [render] key is a RenderParams member
    const RenderParams d;
    EXPECT_EQ(p.width_px, d.width_px);
    EXPECT_EQ(p.height_px, d.height_px);
    EXPECT_EQ(p.point_size_px, d.point_size_px);
    EXPECT_EQ(p.landmark_size_px, d.landmark_size_px);
    EXPECT_EQ(p.topdown_margin_m, d.topdown_margin_m);
    EXPECT_EQ(p.topdown_max_z_m, d.topdown_max_z_m);
    EXPECT_EQ(p.view_azimuth_deg, d.view_azimuth_deg);
    EXPECT_EQ(p.view_elevation_deg, d.view_elevation_deg);
    EXPECT_EQ(p.view_fov_deg, d.view_fov_deg);
    EXPECT_EQ(p.view_distance_factor, d.view_distance_factor);
    EXPECT_EQ(p.view_max_z_m, d.view_max_z_m);
    EXPECT_EQ(p.enabled, d.enabled);
}

TEST(Render, UnwritablePathAndBadSceneGiveClearErrors)
{
    const RenderScene s = syntheticScene();
    const RenderParams p = smallParams();
    const std::string missing = "/nonexistent_dekf_dir/render_topdown.png";
    const std::string e = errorOf([&] { renderTopdown(s, p, missing); });
    EXPECT_NE(e.find(missing), std::string::npos) << e;
    EXPECT_NE(e.find("cannot write"), std::string::npos) << e;
    EXPECT_NE(errorOf([&] { renderPerspective(s, p, missing); }).find(missing), std::string::npos);
    EXPECT_NE(errorOf([&] { renderTopdown(s, p, (tempDir() / "x.jpg").string()); }).find(".png"),
              std::string::npos);
    RenderScene bad = s;
    bad.points_bgr.pop_back();
    EXPECT_NE(
        errorOf([&] { renderTopdown(bad, p, (tempDir() / "bad.png").string()); }).find("colours"),
        std::string::npos);
}

TEST(Render, SmallestAndNonSquareSizes)
{
    const auto dir = tempDir();
    RenderParams p;
    p.width_px = 64;
    p.height_px = 200;
    renderTopdown(syntheticScene(), p, (dir / "tiny.png").string());
    renderPerspective(syntheticScene(), p, (dir / "tiny3d.png").string());
    const cv::Mat img = cv::imread((dir / "tiny.png").string(), cv::IMREAD_COLOR);
    ASSERT_FALSE(img.empty());
    EXPECT_EQ(img.cols, 64);
    EXPECT_EQ(img.rows, 200);
    p.width_px = 8192;  // the largest size allowed
    p.height_px = 64;
    renderTopdown(syntheticScene(), p, (dir / "wide.png").string());
    EXPECT_EQ(cv::imread((dir / "wide.png").string(), cv::IMREAD_COLOR).cols, 8192);
}

TEST(Render, PerspectiveProjectsLikeAPinholeCamera)
{
    // Cube [-1, 1]^3 (corners as map points): centre 0, radius sqrt(3). Camera on +x looking at
    // the centre (azimuth 0, elevation 0): +y is to the right, +z up.
    RenderScene s;
    for (int i = 0; i < 8; ++i)
    {
        s.points.emplace_back(i & 1 ? 1.f : -1.f, i & 2 ? 1.f : -1.f, i & 4 ? 1.f : -1.f);
        s.points_bgr.push_back(kRing[0]);
    }
    RenderScene::Landmark centre, right, up;
    right.p = {0, 0.5, 0};
    right.dynamic = true;
    up.p = {0, 0, 0.5};
    up.dynamic = true;
    s.landmarks = {centre, right, up};
    RenderParams p = smallParams();
    p.view_azimuth_deg = 0;
    p.view_elevation_deg = 0;
    p.view_max_z_m = 0;  // keep the top corners
    const auto file = tempDir() / "pinhole.png";
    renderPerspective(s, p, file.string());
    const cv::Mat img = cv::imread(file.string(), cv::IMREAD_COLOR);
    ASSERT_FALSE(img.empty());
    const double dist = p.view_distance_factor * std::sqrt(3.0);
    const double f_px = 0.5 * p.height_px / std::tan(0.5 * p.view_fov_deg * M_PI / 180);
    const Eigen::Vector2d c(0.5 * p.width_px, 0.5 * p.height_px);
    const int half = int(p.landmark_size_px / 2);
    EXPECT_GE(countNear(img, c, half, kStaticBgr), 9);
    EXPECT_GE(countNear(img, c + Eigen::Vector2d(0.5 / dist * f_px, 0), half, kNewBgr), 9);
    EXPECT_GE(countNear(img, c - Eigen::Vector2d(0, 0.5 / dist * f_px), half, kNewBgr), 9);
    // The near corner (1, -1, -1) at depth dist - 1: bottom left (the top right one may lie
    // under the legend).
    const double d_near = dist - 1;
    EXPECT_GE(countNear(img, c + Eigen::Vector2d(-f_px / d_near, f_px / d_near), 2,
                        cv::Vec3b(kRing[0][0], kRing[0][1], kRing[0][2])),
              1);
}
