/// \file Render.cpp
/// Top-down and perspective renders: OSMesa + fixed-function OpenGL for the geometry, OpenCV
/// for title, legend and scale bar, then an atomic PNG write.

#include <dekf/mapping/Render.h>

#include "OffscreenGl.h"

#include <GL/gl.h>

#include <Eigen/Geometry>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <stdexcept>

namespace dekf::mapping
{
namespace
{
using detail::GlApi;
using detail::OffscreenGl;

/// Colours, 8-bit RGB (GL order).
struct Rgb
{
    uint8_t r, g, b;
};
constexpr Rgb kWhite{255, 255, 255};
constexpr Rgb kBlack{0, 0, 0};
constexpr Rgb kGrid{225, 225, 225};
constexpr Rgb kStatic{0, 0, 255};  ///< static landmark: blue
constexpr Rgb kNew{255, 0, 0};     ///< dynamic landmark, new place: red
constexpr Rgb kOld{255, 140, 0};   ///< dynamic landmark, old place: orange (hollow)
constexpr Rgb kMove{150, 0, 150};  ///< line old -> new place: purple
constexpr Rgb kEst{0, 170, 0};     ///< estimated trajectory: green
constexpr Rgb kGt{60, 60, 60};     ///< true trajectory: dark grey, dashed

cv::Scalar toScalar(Rgb c)
{
    return {double(c.b), double(c.g), double(c.r)};
}
Rgb fade(Rgb c, double keep)
{
    auto f = [keep](uint8_t v)
    { return static_cast<uint8_t>(std::lround(255 - (255 - v) * keep)); };
    return {f(c.r), f(c.g), f(c.b)};
}
void setColour(const GlApi& g, Rgb c)
{
    g.glColor3ub(c.r, c.g, c.b);
}

/// Height colour map (viridis-like, piecewise linear): never pure red, blue or green.
Rgb heightColour(double t)
{
    static constexpr Rgb stops[] = {
        {68, 1, 84}, {59, 82, 139}, {33, 145, 140}, {94, 201, 98}, {253, 231, 37}};
    t = std::clamp(t, 0.0, 1.0) * 4.0;
    const int i = std::min(3, static_cast<int>(t));
    const double a = t - i;
    auto mix = [a](uint8_t u, uint8_t v)
    { return static_cast<uint8_t>(std::lround(u + (v - u) * a)); };
    return {mix(stops[i].r, stops[i + 1].r), mix(stops[i].g, stops[i + 1].g),
            mix(stops[i].b, stops[i + 1].b)};
}

template <typename V>
bool isFinite(const V& v)
{
    return std::isfinite(v.x()) && std::isfinite(v.y()) && std::isfinite(v.z());
}

/// max_z <= 0 means no ceiling.
bool belowCeiling(double z, double max_z)
{
    return max_z <= 0 || z <= max_z;
}

struct Box3
{
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
    Eigen::Vector3d hi = -lo;
    bool any = false;
    void add(const Eigen::Vector3d& v)
    {
        lo = lo.cwiseMin(v);
        hi = hi.cwiseMax(v);
        any = true;
    }
};

void checkScene(const RenderScene& s, const std::string& what)
{
    if (!s.points_bgr.empty() && s.points_bgr.size() != s.points.size())
        throw std::runtime_error(what + ": render scene has " + std::to_string(s.points.size()) +
                                 " points but " + std::to_string(s.points_bgr.size()) +
                                 " colours (must be equal, or no colours)");
}

/// Bounds of everything drawn: kept points, landmark places, trajectories.
Box3 contentBox(const RenderScene& s, double max_z)
{
    Box3 b;
    for (const auto& q : s.points)
        if (isFinite(q) && belowCeiling(q.z(), max_z)) b.add(q.cast<double>());
    for (const auto& l : s.landmarks)
    {
        if (l.located && isFinite(l.p)) b.add(l.p);
        if (l.dynamic && l.has_old_place && isFinite(l.p_old)) b.add(l.p_old);
    }
    for (const auto* t : {&s.trajectory_est, &s.trajectory_gt})
        for (const auto& q : *t)
            if (isFinite(q)) b.add(q);
    return b;
}

/// The points to draw, as GL arrays, with counts of skipped ones.
struct PointArrays
{
    std::vector<float> xyz;
    std::vector<uint8_t> rgb;
    std::size_t nan = 0, ceiling = 0;
};

PointArrays pointArrays(const RenderScene& s, double max_z)
{
    PointArrays a;
    const bool coloured = !s.points_bgr.empty();
    float z_lo = std::numeric_limits<float>::infinity(), z_hi = -z_lo;
    for (const auto& q : s.points)
        if (isFinite(q) && belowCeiling(q.z(), max_z))
        {
            z_lo = std::min(z_lo, q.z());
            z_hi = std::max(z_hi, q.z());
        }
    const double z_span = std::max(1e-6, double(z_hi) - double(z_lo));
    a.xyz.reserve(3 * s.points.size());
    a.rgb.reserve(3 * s.points.size());
    for (std::size_t i = 0; i < s.points.size(); ++i)
    {
        const auto& q = s.points[i];
        if (!isFinite(q))
        {
            ++a.nan;
            continue;
        }
        if (!belowCeiling(q.z(), max_z))
        {
            ++a.ceiling;
            continue;
        }
        a.xyz.insert(a.xyz.end(), {q.x(), q.y(), q.z()});
        if (coloured)
        {
            const auto& c = s.points_bgr[i];
            a.rgb.insert(a.rgb.end(), {c[2], c[1], c[0]});
        }
        else
        {
            const Rgb c = heightColour((q.z() - z_lo) / z_span);
            a.rgb.insert(a.rgb.end(), {c.r, c.g, c.b});
        }
    }
    return a;
}

void drawPoints(const GlApi& g, const PointArrays& a, double size_px)
{
    if (a.xyz.empty()) return;
    g.glPointSize(static_cast<GLfloat>(size_px));
    g.glEnableClientState(GL_VERTEX_ARRAY);
    g.glEnableClientState(GL_COLOR_ARRAY);
    g.glVertexPointer(3, GL_FLOAT, 0, a.xyz.data());
    g.glColorPointer(3, GL_UNSIGNED_BYTE, 0, a.rgb.data());
    // Chunks with a flush between them: one huge draw makes llvmpipe bin every point before
    // rasterising any (measured: 1e6 points 1.4 s -> 0.3-0.5 s of GL time, same pixels).
    const std::size_t n = a.xyz.size() / 3;
    constexpr std::size_t kChunk = 1 << 13;
    for (std::size_t first = 0; first < n; first += kChunk)
    {
        g.glDrawArrays(GL_POINTS, static_cast<GLint>(first),
                       static_cast<GLsizei>(std::min(kChunk, n - first)));
        g.glFlush();
    }
    g.glDisableClientState(GL_COLOR_ARRAY);
    g.glDisableClientState(GL_VERTEX_ARRAY);
}

/// A line strip through the finite positions (broken at non-finite ones); `z` overrides the
/// height when finite (top-down view).
void drawStrip(const GlApi& g, const std::vector<Eigen::Vector3d>& t, Rgb c, double width_px,
               bool dashed, double z = std::numeric_limits<double>::quiet_NaN())
{
    if (t.empty()) return;
    g.glLineWidth(static_cast<GLfloat>(width_px));
    if (dashed)
    {
        g.glEnable(GL_LINE_STIPPLE);
        g.glLineStipple(std::max(1, static_cast<int>(std::lround(width_px))), 0x0FFF);
    }
    setColour(g, c);
    bool open = false;
    for (const auto& q : t)
    {
        if (!isFinite(q))
        {
            if (open) g.glEnd();
            open = false;
            continue;
        }
        if (!open) g.glBegin(GL_LINE_STRIP);
        open = true;
        g.glVertex3d(q.x(), q.y(), std::isfinite(z) ? z : q.z());
    }
    if (open) g.glEnd();
    if (dashed) g.glDisable(GL_LINE_STIPPLE);
}

/// Landmarks: line old -> new place, old place (hollow orange), new place (red) or static
/// (blue). Returns the number of glyphs drawn.
std::size_t drawLandmarks(const GlApi& g, const RenderScene& s, double size_px,
                          double z = std::numeric_limits<double>::quiet_NaN())
{
    auto at = [&g, z](const Eigen::Vector3d& q)
    { g.glVertex3d(q.x(), q.y(), std::isfinite(z) ? z : q.z()); };
    g.glLineWidth(static_cast<GLfloat>(std::max(1.5, size_px / 4)));
    setColour(g, kMove);
    g.glBegin(GL_LINES);
    for (const auto& l : s.landmarks)
        if (l.dynamic && l.has_old_place && l.located && isFinite(l.p) && isFinite(l.p_old))
        {
            at(l.p_old);
            at(l.p);
        }
    g.glEnd();

    std::size_t n = 0;
    const double hole_px = size_px - 2 * std::max(1.5, size_px / 4);
    g.glPointSize(static_cast<GLfloat>(size_px));
    g.glBegin(GL_POINTS);
    setColour(g, kOld);
    for (const auto& l : s.landmarks)
        if (l.dynamic && l.has_old_place && isFinite(l.p_old))
        {
            at(l.p_old);
            ++n;
        }
    g.glEnd();
    if (hole_px >= 1)
    {
        g.glPointSize(static_cast<GLfloat>(hole_px));
        g.glBegin(GL_POINTS);
        setColour(g, kWhite);
        for (const auto& l : s.landmarks)
            if (l.dynamic && l.has_old_place && isFinite(l.p_old)) at(l.p_old);
        g.glEnd();
    }
    g.glPointSize(static_cast<GLfloat>(size_px));
    g.glBegin(GL_POINTS);
    for (const auto& l : s.landmarks)
        if (l.located && isFinite(l.p))
        {
            setColour(g, l.dynamic ? kNew : kStatic);
            at(l.p);
            ++n;
        }
    g.glEnd();
    return n;
}

/// Largest 1, 2 or 5 times a power of ten not above `v` (v > 0).
double niceBelow(double v)
{
    const double e = std::pow(10.0, std::floor(std::log10(v)));
    for (double m : {5.0, 2.0, 1.0})
        if (m * e <= v * (1 + 1e-9)) return m * e;
    return e;
}

std::string metres(double v)
{
    char buf[32];
    std::snprintf(buf, sizeof buf, "%g m", v);
    return buf;
}

// ---------------------------------------------------------------- annotation (OpenCV)

struct Font
{
    int face = cv::FONT_HERSHEY_SIMPLEX;
    double scale = 0.5;
    int thickness = 1;
    int line_px = 20;  ///< line height
    int pad_px = 6;
    double k = 1;  ///< size factor w.r.t. an 800-pixel image
};

Font fontFor(const cv::Mat& img)
{
    Font f;
    f.k = std::clamp(std::min(img.cols, img.rows) / 800.0, 0.3, 6.0);
    f.scale = 0.55 * f.k;
    f.thickness = std::max(1, static_cast<int>(std::lround(1.2 * f.k)));
    int base = 0;
    const cv::Size s = cv::getTextSize("Ag", f.face, f.scale, f.thickness, &base);
    f.line_px = static_cast<int>(std::lround((s.height + base) * 1.5));
    f.pad_px = std::max(2, static_cast<int>(std::lround(6 * f.k)));
    return f;
}

cv::Rect clip(const cv::Mat& img, cv::Rect r)
{
    return r & cv::Rect(0, 0, img.cols, img.rows);
}

/// Draws `text` with its top-left corner at `org` on a white box; returns the box.
cv::Rect textBox(cv::Mat& img, const std::string& text, cv::Point org, const Font& f)
{
    int base = 0;
    const cv::Size s = cv::getTextSize(text, f.face, f.scale, f.thickness, &base);
    const cv::Rect box(org.x, org.y, s.width + 2 * f.pad_px, s.height + base + 2 * f.pad_px);
    const cv::Rect c = clip(img, box);
    if (!c.empty()) img(c).setTo(cv::Scalar(255, 255, 255));
    cv::putText(img, text, {org.x + f.pad_px, org.y + f.pad_px + s.height}, f.face, f.scale,
                cv::Scalar(0, 0, 0), f.thickness, cv::LINE_AA);
    return box;
}

enum class Swatch
{
    Points,
    Dot,
    Hollow,
    Line,
    Dashed
};
struct LegendEntry
{
    Swatch kind;
    Rgb colour;
    std::string label;
};

std::vector<LegendEntry> legendEntries(const RenderScene& s)
{
    std::vector<LegendEntry> e;
    e.push_back(
        {Swatch::Points, kBlack, s.points_bgr.empty() ? "map points (by height)" : "map points"});
    e.push_back({Swatch::Dot, kStatic, "static landmark"});
    e.push_back({Swatch::Dot, kNew, "dynamic landmark, new place"});
    e.push_back({Swatch::Hollow, kOld, "dynamic landmark, old place"});
    e.push_back({Swatch::Line, kEst, "estimated trajectory"});
    if (!s.trajectory_gt.empty()) e.push_back({Swatch::Dashed, kGt, "true trajectory"});
    return e;
}

/// Legend box in the corner (top right, bottom right, top left, bottom left: first of equals)
/// that hides the least: landmarks and trajectories weigh 100 times a map point.
void drawLegend(cv::Mat& img, const std::vector<LegendEntry>& entries, const Font& f,
                const std::vector<cv::Point>& corners_tl_offsets)
{
    const int sw = static_cast<int>(std::lround(28 * f.k));  // swatch width
    int text_w = 0;
    for (const auto& e : entries)
    {
        int base = 0;
        text_w =
            std::max(text_w, cv::getTextSize(e.label, f.face, f.scale, f.thickness, &base).width);
    }
    const cv::Size box(3 * f.pad_px + sw + text_w, 2 * f.pad_px + f.line_px * int(entries.size()));
    const int m = f.pad_px;
    // Candidates: top-right, bottom-right, top-left, bottom-left, each shifted by the offset
    // given for it (room for the title or the scale bar).
    const std::vector<cv::Point> base = {{img.cols - box.width - m, m},
                                         {img.cols - box.width - m, img.rows - box.height - m},
                                         {m, m},
                                         {m, img.rows - box.height - m}};
    // Cost of hiding a pixel: 1 for grid and map points, 100 for landmarks and trajectories.
    cv::Mat drawn;
    cv::inRange(img, cv::Scalar(255, 255, 255), cv::Scalar(255, 255, 255), drawn);
    cv::bitwise_not(drawn, drawn);
    cv::Mat overlay = cv::Mat::zeros(img.size(), CV_8U);
    for (const Rgb c : {kStatic, kNew, kOld, kMove, kEst, kGt})
    {
        cv::Mat m;
        cv::inRange(img, toScalar(c), toScalar(c), m);
        overlay |= m;
    }
    long best_cost = std::numeric_limits<long>::max();
    cv::Rect best_r;
    for (std::size_t i = 0; i < base.size(); ++i)
    {
        const cv::Point off = i < corners_tl_offsets.size() ? corners_tl_offsets[i] : cv::Point();
        const cv::Rect r(base[i] + off, box);
        const cv::Rect c = clip(img, r);
        const long cost =
            c.empty() ? 0 : cv::countNonZero(drawn(c)) + 100L * cv::countNonZero(overlay(c));
        if (cost < best_cost)
        {
            best_cost = cost;
            best_r = r;
        }
    }
    const cv::Rect c = clip(img, best_r);
    if (!c.empty()) img(c).setTo(cv::Scalar(255, 255, 255));
    cv::rectangle(img, best_r, cv::Scalar(0, 0, 0), 1);
    for (std::size_t i = 0; i < entries.size(); ++i)
    {
        const auto& e = entries[i];
        const int y_mid = best_r.y + f.pad_px + f.line_px * int(i) + f.line_px / 2;
        const int x0 = best_r.x + f.pad_px, x1 = x0 + sw;
        const int d = std::max(3, static_cast<int>(std::lround(9 * f.k)));
        const cv::Scalar col = toScalar(e.colour);
        switch (e.kind)
        {
            case Swatch::Points:
            {
                const int ps = std::max(3, d / 2);
                for (int j = 0; j < 3; ++j)
                {
                    const Rgb c3 = heightColour(j / 2.0);
                    const cv::Point p(x0 + ps + j * (sw - 2 * ps) / 2, y_mid + (j == 1 ? -ps : ps));
                    cv::rectangle(img, cv::Rect(p.x - ps / 2, p.y - ps / 2, ps, ps), toScalar(c3),
                                  cv::FILLED);
                }
                break;
            }
            case Swatch::Dot:
                cv::rectangle(img, cv::Rect((x0 + x1) / 2 - d / 2, y_mid - d / 2, d, d), col,
                              cv::FILLED);
                break;
            case Swatch::Hollow:
                cv::rectangle(img, cv::Rect((x0 + x1) / 2 - d / 2, y_mid - d / 2, d, d), col,
                              std::max(2, d / 4));
                break;
            case Swatch::Line:
                cv::line(img, {x0, y_mid}, {x1, y_mid}, col, std::max(2, f.thickness + 1));
                break;
            case Swatch::Dashed:
            {
                const int dash = std::max(3, sw / 4);
                for (int x = x0; x < x1; x += 2 * dash)
                    cv::line(img, {x, y_mid}, {std::min(x1, x + dash), y_mid}, col,
                             std::max(2, f.thickness));
                break;
            }
        }
        int bl = 0;
        const cv::Size ts = cv::getTextSize(e.label, f.face, f.scale, f.thickness, &bl);
        cv::putText(img, e.label, {x1 + f.pad_px, y_mid + ts.height / 2}, f.face, f.scale,
                    cv::Scalar(0, 0, 0), f.thickness, cv::LINE_AA);
    }
}

/// Scale bar of a nice length (about a fifth of the image width) at the bottom left, with
/// ticks at 0, half and full length; returns its box.
cv::Rect drawScaleBar(cv::Mat& img, double px_per_m, const Font& f)
{
    const double len_m = niceBelow(0.2 * img.cols / px_per_m);
    const int len_px = static_cast<int>(std::lround(len_m * px_per_m));
    const std::string label = metres(len_m);
    int base = 0;
    const cv::Size ts = cv::getTextSize(label, f.face, f.scale, f.thickness, &base);
    const int tick = std::max(3, static_cast<int>(std::lround(8 * f.k)));
    const int w = std::max(len_px, ts.width) + 2 * f.pad_px;
    const int h = ts.height + base + tick + 3 * f.pad_px;
    const cv::Rect box(f.pad_px, img.rows - h - f.pad_px, w, h);
    const cv::Rect c = clip(img, box);
    if (!c.empty()) img(c).setTo(cv::Scalar(255, 255, 255));
    const int x0 = box.x + f.pad_px, y = box.y + box.height - f.pad_px;
    const int t = std::max(1, f.thickness);
    cv::line(img, {x0, y}, {x0 + len_px, y}, cv::Scalar(0, 0, 0), t + 1);
    for (int j = 0; j <= 2; ++j)
    {
        const int x = x0 + len_px * j / 2;
        cv::line(img, {x, y}, {x, y - (j == 1 ? tick / 2 : tick)}, cv::Scalar(0, 0, 0), t);
    }
    cv::putText(img, label, {x0 + std::max(0, (len_px - ts.width) / 2), y - tick - f.pad_px / 2},
                f.face, f.scale, cv::Scalar(0, 0, 0), f.thickness, cv::LINE_AA);
    return box;
}

std::string titleText(const RenderScene& s, const std::string& def, std::size_t n_points,
                      bool empty)
{
    std::string t = s.title.empty() ? def : s.title;
    if (empty) return t + " (empty scene)";
    return t + " - " + std::to_string(n_points) + " points, " + std::to_string(s.landmarks.size()) +
           " landmarks";
}

// ---------------------------------------------------------------- output

bool endsWithPng(const std::string& p)
{
    if (p.size() < 5) return false;
    std::string e = p.substr(p.size() - 4);
    std::transform(e.begin(), e.end(), e.begin(),
                   [](unsigned char ch) { return std::tolower(ch); });
    return e == ".png";
}

void writePngAtomically(const cv::Mat& img, const std::string& path)
{
    const std::string tmp = path.substr(0, path.size() - 4) + ".tmp.png";
    bool ok = false;
    try
    {
        ok = cv::imwrite(tmp, img);
    }
    catch (const cv::Exception& e)
    {
        throw std::runtime_error(path + ": cannot write the PNG " + tmp + ": " + e.what());
    }
    if (!ok)
        throw std::runtime_error(path + ": cannot write the PNG " + tmp +
                                 " (does the folder exist and is it writable?)");
    std::error_code ec;
    std::filesystem::rename(tmp, path, ec);
    if (ec)
    {
        std::error_code ignore;
        std::filesystem::remove(tmp, ignore);
        throw std::runtime_error(path + ": cannot rename " + tmp + ": " + ec.message());
    }
}

void prepare(const RenderScene& scene, const RenderParams& p, const std::string& path)
{
    if (!endsWithPng(path))
        throw std::runtime_error("render output '" + path + "' must be a file name ending in .png");
    p.validate();
    checkScene(scene, path);
}

// ---------------------------------------------------------------- matrices (no GLU)

Eigen::Matrix4d perspective(double fovy_rad, double aspect, double n, double f)
{
    const double c = 1.0 / std::tan(fovy_rad / 2);
    Eigen::Matrix4d m = Eigen::Matrix4d::Zero();
    m(0, 0) = c / aspect;
    m(1, 1) = c;
    m(2, 2) = (f + n) / (n - f);
    m(2, 3) = 2 * f * n / (n - f);
    m(3, 2) = -1;
    return m;
}

Eigen::Matrix4d lookAt(const Eigen::Vector3d& eye, const Eigen::Vector3d& target,
                       const Eigen::Vector3d& up)
{
    const Eigen::Vector3d fwd = (target - eye).normalized();
    const Eigen::Vector3d s = fwd.cross(up).normalized();
    const Eigen::Vector3d u = s.cross(fwd);
    Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
    m.block<1, 3>(0, 0) = s.transpose();
    m.block<1, 3>(1, 0) = u.transpose();
    m.block<1, 3>(2, 0) = -fwd.transpose();
    m(0, 3) = -s.dot(eye);
    m(1, 3) = -u.dot(eye);
    m(2, 3) = fwd.dot(eye);
    return m;
}

double secondsSince(std::chrono::steady_clock::time_point t0)
{
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

void finishStats(RenderStats* stats, RenderStats st, std::chrono::steady_clock::time_point t0)
{
    st.seconds = secondsSince(t0);
    if (stats) *stats = st;
}

}  // namespace

TopdownView topdownView(const RenderScene& scene, const RenderParams& p)
{
    const Box3 b = contentBox(scene, p.topdown_max_z_m);
    TopdownView v;
    v.width_px = p.width_px;
    v.height_px = p.height_px;
    v.empty = !b.any;
    double x0 = -1, x1 = 1, y0 = -1, y1 = 1;
    if (b.any)
    {
        x0 = b.lo.x() - p.topdown_margin_m;
        x1 = b.hi.x() + p.topdown_margin_m;
        y0 = b.lo.y() - p.topdown_margin_m;
        y1 = b.hi.y() + p.topdown_margin_m;
    }
    // A single point (or a line) without margin: show at least 1 m.
    constexpr double kMinSpan = 1.0;
    if (x1 - x0 < kMinSpan && y1 - y0 < kMinSpan)
    {
        const double cx = 0.5 * (x0 + x1), cy = 0.5 * (y0 + y1);
        x0 = cx - kMinSpan / 2, x1 = cx + kMinSpan / 2;
        y0 = cy - kMinSpan / 2, y1 = cy + kMinSpan / 2;
    }
    const double aspect = double(p.width_px) / p.height_px;
    double w = x1 - x0, h = y1 - y0;
    if (w < h * aspect)
        w = h * aspect;
    else
        h = w / aspect;
    const double cx = 0.5 * (x0 + x1), cy = 0.5 * (y0 + y1);
    v.x_min = cx - w / 2, v.x_max = cx + w / 2;
    v.y_min = cy - h / 2, v.y_max = cy + h / 2;
    return v;
}

void renderTopdown(const RenderScene& scene, const RenderParams& p, const std::string& png_path,
                   RenderStats* stats)
{
    const auto t0 = std::chrono::steady_clock::now();
    prepare(scene, p, png_path);
    const TopdownView v = topdownView(scene, p);
    const PointArrays pts = pointArrays(scene, p.topdown_max_z_m);
    Box3 b = contentBox(scene, p.topdown_max_z_m);
    if (!b.any) b.add(Eigen::Vector3d::Zero());
    const double z_top = b.hi.z() + 1, z_bottom = b.lo.z() - 1;

    RenderStats st;
    st.points_nan = pts.nan;
    st.points_ceiling = pts.ceiling;
    st.points_drawn = pts.xyz.size() / 3;
    st.empty = v.empty;
    cv::Mat img;
    {
        const auto t_gl = std::chrono::steady_clock::now();
        OffscreenGl gl(p.width_px, p.height_px, png_path);
        const GlApi& g = gl.api();
        g.glClearColor(1, 1, 1, 1);
        g.glClearDepth(1);
        g.glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
        g.glMatrixMode(GL_PROJECTION);
        g.glLoadIdentity();
        // Eye above, looking down -z: higher points are nearer (win the depth test).
        g.glOrtho(v.x_min, v.x_max, v.y_min, v.y_max, -(z_top + 1), -(z_bottom - 1));
        g.glMatrixMode(GL_MODELVIEW);
        g.glLoadIdentity();

        // Grid (below everything).
        g.glDisable(GL_DEPTH_TEST);
        const double step = niceBelow((v.x_max - v.x_min) / 8);
        g.glLineWidth(1);
        setColour(g, kGrid);
        g.glBegin(GL_LINES);
        for (double x = std::ceil(v.x_min / step) * step; x <= v.x_max; x += step)
        {
            g.glVertex3d(x, v.y_min, z_bottom);
            g.glVertex3d(x, v.y_max, z_bottom);
        }
        for (double y = std::ceil(v.y_min / step) * step; y <= v.y_max; y += step)
        {
            g.glVertex3d(v.x_min, y, z_bottom);
            g.glVertex3d(v.x_max, y, z_bottom);
        }
        g.glEnd();

        g.glEnable(GL_DEPTH_TEST);
        g.glDepthFunc(GL_LESS);
        drawPoints(g, pts, p.point_size_px);

        // Overlays always on top.
        g.glDisable(GL_DEPTH_TEST);
        const double line_px = std::max(2.0, 0.4 * p.landmark_size_px);
        drawStrip(g, scene.trajectory_gt, kGt, line_px, true, z_top);
        drawStrip(g, scene.trajectory_est, kEst, line_px, false, z_top);
        st.landmarks_drawn = drawLandmarks(g, scene, p.landmark_size_px, z_top);
        img = gl.readBgr();
        st.gl_seconds = secondsSince(t_gl);
    }
    const Font f = fontFor(img);
    const cv::Rect title = textBox(img, titleText(scene, "top-down view", st.points_drawn, v.empty),
                                   {f.pad_px, f.pad_px}, f);
    const cv::Rect bar = drawScaleBar(img, v.pixelsPerMetre(), f);
    drawLegend(img, legendEntries(scene), f,
               {{0, 0}, {0, 0}, {0, title.height + f.pad_px}, {0, -bar.height - f.pad_px}});
    const auto t_png = std::chrono::steady_clock::now();
    writePngAtomically(img, png_path);
    st.png_seconds = secondsSince(t_png);
    finishStats(stats, st, t0);
}

void renderPerspective(const RenderScene& scene, const RenderParams& p, const std::string& png_path,
                       RenderStats* stats)
{
    const auto t0 = std::chrono::steady_clock::now();
    prepare(scene, p, png_path);
    const PointArrays pts = pointArrays(scene, p.view_max_z_m);
    Box3 b = contentBox(scene, p.view_max_z_m);
    RenderStats st;
    st.points_nan = pts.nan;
    st.points_ceiling = pts.ceiling;
    st.points_drawn = pts.xyz.size() / 3;
    st.empty = !b.any;
    if (!b.any)
    {
        b.add({-1, -1, 0});
        b.add({1, 1, 0});
    }
    const Eigen::Vector3d centre = 0.5 * (b.lo + b.hi);
    const double radius = std::max(0.5, 0.5 * (b.hi - b.lo).norm());
    constexpr double kDeg = M_PI / 180;
    const double az = p.view_azimuth_deg * kDeg, el = p.view_elevation_deg * kDeg;
    const Eigen::Vector3d dir(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az),
                              std::sin(el));
    const double dist = p.view_distance_factor * radius;
    const Eigen::Vector3d eye = centre + dist * dir;
    const double z_near = std::max(dist - 1.1 * radius, 1e-3 * dist);
    const double z_far = dist + 1.1 * radius;
    const Eigen::Matrix4d P =
        perspective(p.view_fov_deg * kDeg, double(p.width_px) / p.height_px, z_near, z_far);
    const Eigen::Matrix4d V = lookAt(eye, centre, Eigen::Vector3d::UnitZ());

    cv::Mat img;
    {
        const auto t_gl = std::chrono::steady_clock::now();
        OffscreenGl gl(p.width_px, p.height_px, png_path);
        const GlApi& g = gl.api();
        g.glClearColor(1, 1, 1, 1);
        g.glClearDepth(1);
        g.glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
        g.glMatrixMode(GL_PROJECTION);
        g.glLoadMatrixd(P.data());
        g.glMatrixMode(GL_MODELVIEW);
        g.glLoadMatrixd(V.data());

        // Ground grid at the lowest height of the content.
        g.glDisable(GL_DEPTH_TEST);
        const double span = std::max(b.hi.x() - b.lo.x(), b.hi.y() - b.lo.y());
        const double step = niceBelow(std::max(span, 1.0) / 8);
        const double gx0 = std::floor(b.lo.x() / step) * step,
                     gx1 = std::ceil(b.hi.x() / step) * step;
        const double gy0 = std::floor(b.lo.y() / step) * step,
                     gy1 = std::ceil(b.hi.y() / step) * step;
        const double gz = b.lo.z();
        g.glLineWidth(1);
        setColour(g, kGrid);
        g.glBegin(GL_LINES);
        for (double x = gx0; x <= gx1 + 1e-9; x += step)
        {
            g.glVertex3d(x, gy0, gz);
            g.glVertex3d(x, gy1, gz);
        }
        for (double y = gy0; y <= gy1 + 1e-9; y += step)
        {
            g.glVertex3d(gx0, y, gz);
            g.glVertex3d(gx1, y, gz);
        }
        g.glEnd();

        g.glEnable(GL_DEPTH_TEST);
        g.glDepthFunc(GL_LEQUAL);
        drawPoints(g, pts, p.point_size_px);

        // Trajectories: hidden parts faint (no depth test), visible parts thick.
        const double line_px = std::max(3.0, 0.6 * p.landmark_size_px);
        g.glDisable(GL_DEPTH_TEST);
        drawStrip(g, scene.trajectory_gt, fade(kGt, 0.35), 1.5, true);
        drawStrip(g, scene.trajectory_est, fade(kEst, 0.35), 1.5, false);
        g.glEnable(GL_DEPTH_TEST);
        drawStrip(g, scene.trajectory_gt, kGt, line_px, true);
        drawStrip(g, scene.trajectory_est, kEst, line_px, false);
        // Landmarks always visible.
        g.glDisable(GL_DEPTH_TEST);
        st.landmarks_drawn = drawLandmarks(g, scene, p.landmark_size_px);
        img = gl.readBgr();
        st.gl_seconds = secondsSince(t_gl);
    }
    const Font f = fontFor(img);
    const cv::Rect title =
        textBox(img, titleText(scene, "perspective view", st.points_drawn, st.empty),
                {f.pad_px, f.pad_px}, f);
    drawLegend(img, legendEntries(scene), f,
               {{0, 0}, {0, 0}, {0, title.height + f.pad_px}, {0, 0}});
    const auto t_png = std::chrono::steady_clock::now();
    writePngAtomically(img, png_path);
    st.png_seconds = secondsSince(t_png);
    finishStats(stats, st, t0);
}

}  // namespace dekf::mapping
