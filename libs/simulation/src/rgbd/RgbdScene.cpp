#include <dekf/simulation/rgbd/RgbdScene.h>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <stdexcept>
#include <thread>

namespace dekf::sim
{
namespace
{
constexpr float kInf = std::numeric_limits<float>::infinity();
constexpr float kMinT = 1e-4f;

uint64_t mix64(uint64_t z)
{
    z += 0x9E3779B97F4A7C15ULL;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

uint64_t fnv1a(const std::string& s)
{
    uint64_t h = 1469598103934665603ULL;
    for (unsigned char c : s) h = (h ^ c) * 1099511628211ULL;
    return h;
}

/// Uniform in [0, 1) from the top 53 bits: the same on every standard library.
double uni(std::mt19937_64& rng)
{
    return static_cast<double>(rng() >> 11) * 0x1.0p-53;
}
int uniInt(std::mt19937_64& rng, int lo, int hi)  // inclusive
{
    return lo + static_cast<int>(uni(rng) * (hi - lo + 1));
}

cv::Scalar randomColour(std::mt19937_64& rng)
{
    return cv::Scalar(uniInt(rng, 0, 255), uniInt(rng, 0, 255), uniInt(rng, 0, 255));
}

/// Light direction of the view-independent shading.
const Eigen::Vector3f kLight = Eigen::Vector3f(0.4f, 0.3f, 0.85f).normalized();

/// Object parts (object frame: footprint centred at the origin, bottom at z = 0).
std::vector<std::pair<Eigen::Vector3f, Eigen::Vector3f>> partsOf(const ObjectParams& o)
{
    const float sx = static_cast<float>(o.size_m[0]), sy = static_cast<float>(o.size_m[1]),
                sz = static_cast<float>(o.size_m[2]);
    std::vector<std::pair<Eigen::Vector3f, Eigen::Vector3f>> p;
    if (o.shape == "table")
    {
        const float top = std::min(0.05f, 0.3f * sz),
                    leg = std::min(0.06f, 0.2f * std::min(sx, sy));
        p.push_back({{-sx / 2, -sy / 2, sz - top}, {sx / 2, sy / 2, sz}});
        for (int i = 0; i < 4; ++i)
        {
            const float x0 = (i & 1) ? sx / 2 - leg : -sx / 2;
            const float y0 = (i & 2) ? sy / 2 - leg : -sy / 2;
            p.push_back({{x0, y0, 0}, {x0 + leg, y0 + leg, sz - top}});
        }
    }
    else if (o.shape == "shelf")
    {
        // Two sides, a back, and three boards; open at +x.
        const float t = std::min(0.03f, 0.1f * std::min(sx, sy));
        p.push_back({{-sx / 2, -sy / 2, 0}, {sx / 2, -sy / 2 + t, sz}});
        p.push_back({{-sx / 2, sy / 2 - t, 0}, {sx / 2, sy / 2, sz}});
        p.push_back({{-sx / 2, -sy / 2 + t, 0}, {-sx / 2 + t, sy / 2 - t, sz}});
        for (int k = 0; k < 3; ++k)
        {
            const float z = k * (sz - t) / 2;
            p.push_back({{-sx / 2 + t, -sy / 2 + t, z}, {sx / 2, sy / 2 - t, z + t}});
        }
    }
    else  // box, panel
        p.push_back({{-sx / 2, -sy / 2, 0}, {sx / 2, sy / 2, sz}});
    return p;
}
}  // namespace

/// Per-query placement of an object: world-to-object rotation (about z) and the ray origin in
/// the object frame; `u0..v1` is the screen rectangle that can show it (render only).
struct RgbdScene::Instance
{
    const Object* obj;
    uint16_t id;
    float c, s;                          // cos, sin of yaw
    Eigen::Vector3f pos;                 // world position of the object frame
    Eigen::Vector3f o_local;             // ray origin in the object frame
    int u0 = 0, u1 = 0, v0 = 0, v1 = 0;  // screen rectangle, inclusive
};

void RenderBuffers::resize(const PinholeModel& cam, bool with_colour)
{
    camera = cam;
    const size_t n = static_cast<size_t>(cam.width) * static_cast<size_t>(cam.height);
    depth.assign(n, 0.f);
    labels.assign(n, 0);
    cos_incidence.assign(n, 0.f);
    if (with_colour)
        bgr.assign(3 * n, 0.f);
    else
        bgr.clear();
}

RgbdScene::RgbdScene(const RoomParams& room, const std::vector<ObjectParams>& objects) : room_(room)
{
    const uint64_t s0 = mix64(room.texture_seed);
    const double X = room.size_x_m, Y = room.size_y_m, Z = room.size_z_m;
    // Room faces: floor, ceiling, wall x0, x1, y0, y1 (texture axes: (x,y), (x,y), (y,z), (x,z)).
    faces_.push_back({addTexture(X, Y, mix64(s0 + 1), 1)});
    faces_.push_back({addTexture(X, Y, mix64(s0 + 2), 2)});
    faces_.push_back({addTexture(Y, Z, mix64(s0 + 3), 0)});
    faces_.push_back({addTexture(Y, Z, mix64(s0 + 4), 0)});
    faces_.push_back({addTexture(X, Z, mix64(s0 + 5), 0)});
    faces_.push_back({addTexture(X, Z, mix64(s0 + 6), 0)});

    for (size_t i = 0; i < objects.size(); ++i)
    {
        const auto& op = objects[i];
        Object o;
        o.name = op.name;
        o.id = objectLabel(i);
        o.pose =
            ObjectPose{op.pose[0], op.pose[1], op.base_z_m, op.pose[2] * M_PI / 180, op.present};
        o.bb_lo = Eigen::Vector3f::Constant(kInf);
        o.bb_hi = -o.bb_lo;
        const uint64_t so = mix64(s0 ^ fnv1a(op.name));
        int k = 0;
        for (const auto& [lo, hi] : partsOf(op))
        {
            Part p{lo, hi, static_cast<int>(faces_.size())};
            const Eigen::Vector3f e = hi - lo;
            for (int f = 0; f < 6; ++f)
            {
                const int axis = f / 2;
                const int a = axis == 0 ? 1 : 0, b = axis == 2 ? 1 : 2;
                faces_.push_back({addTexture(e[a], e[b], mix64(so + static_cast<uint64_t>(k)), 3)});
                ++k;
            }
            o.bb_lo = o.bb_lo.cwiseMin(lo);
            o.bb_hi = o.bb_hi.cwiseMax(hi);
            o.parts.push_back(p);
        }
        objects_.push_back(std::move(o));
    }
}

int RgbdScene::addTexture(double w_m, double h_m, uint64_t seed, int style)
{
    const double tpm = room_.texels_per_m;
    const int w = std::max(8, static_cast<int>(std::ceil(w_m * tpm)) + 2);
    const int h = std::max(8, static_cast<int>(std::ceil(h_m * tpm)) + 2);
    std::mt19937_64 rng(seed);

    // Background: a base colour with a smooth random variation.
    cv::Mat img(h, w, CV_8UC3, randomColour(rng) * 0.6 + cv::Scalar(50, 50, 50));
    cv::Mat low(3, 3, CV_8UC3);
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c)
            low.at<cv::Vec3b>(r, c) = cv::Vec3b(static_cast<uint8_t>(uniInt(rng, 0, 60)),
                                                static_cast<uint8_t>(uniInt(rng, 0, 60)),
                                                static_cast<uint8_t>(uniInt(rng, 0, 60)));
    cv::resize(low, low, img.size(), 0, 0, cv::INTER_LINEAR);
    cv::add(img, low, img);

    // Shapes: density per m2 and size range (m) by style (0 wall, 1 floor, 2 ceiling, 3 object).
    const double density[] = {120, 150, 60, 250};
    const double smin[] = {0.02, 0.015, 0.03, 0.01};
    const double smax[] = {0.25, 0.12, 0.30, 0.08};
    if (style == 1)  // floor tiles
    {
        const int step = std::max(4, static_cast<int>(0.5 * tpm));
        for (int x = 0; x < w; x += step) cv::line(img, {x, 0}, {x, h}, cv::Scalar(30, 30, 30), 2);
        for (int y = 0; y < h; y += step) cv::line(img, {0, y}, {w, y}, cv::Scalar(30, 30, 30), 2);
    }
    const double area = (w / tpm) * (h / tpm);
    const int n = std::max(6, static_cast<int>(density[style] * area));
    const double lmin = std::log(smin[style] * tpm), lmax = std::log(smax[style] * tpm);
    static const char* kGlyphs = "ABCDEFGHJKLMNPQRSTUVWXYZ0123456789#%&@";
    for (int i = 0; i < n; ++i)
    {
        const cv::Point c(uniInt(rng, 0, w - 1), uniInt(rng, 0, h - 1));
        const int sz = std::max(2, static_cast<int>(std::exp(lmin + (lmax - lmin) * uni(rng))));
        const cv::Scalar col = randomColour(rng);
        switch (uniInt(rng, 0, 5))
        {
            case 0:
                cv::rectangle(img, c, c + cv::Point(sz, uniInt(rng, sz / 3 + 1, sz)), col,
                              cv::FILLED);
                break;
            case 1:
                cv::circle(img, c, sz / 2 + 1, col, cv::FILLED, cv::LINE_AA);
                break;
            case 2:
                cv::ellipse(img, c, cv::Size(sz / 2 + 1, sz / 4 + 1), uni(rng) * 180, 0, 360, col,
                            cv::FILLED, cv::LINE_AA);
                break;
            case 3:
            {
                const cv::Point pts[3] = {c, c + cv::Point(sz, uniInt(rng, -sz, sz)),
                                          c + cv::Point(uniInt(rng, -sz, sz), sz)};
                cv::fillConvexPoly(img, pts, 3, col, cv::LINE_AA);
                break;
            }
            case 4:
                cv::line(img, c, c + cv::Point(uniInt(rng, -sz, sz), uniInt(rng, -sz, sz)), col,
                         std::max(1, sz / 8), cv::LINE_AA);
                break;
            default:
            {
                const std::string g(1, kGlyphs[uniInt(rng, 0, 37)]);
                cv::putText(img, g, c, cv::FONT_HERSHEY_SIMPLEX, sz / 22.0, col,
                            std::max(1, sz / 12), cv::LINE_AA);
                break;
            }
        }
    }
    cv::GaussianBlur(img, img, cv::Size(3, 3), 0.7);

    Texture t;
    t.width = w;
    t.height = h;
    t.texels_per_m = static_cast<float>(tpm);
    t.bgr.assign(img.data, img.data + static_cast<size_t>(w) * h * 3);
    textures_.push_back(std::move(t));
    return static_cast<int>(textures_.size()) - 1;
}

Eigen::Vector3d RgbdScene::objectSize(size_t i) const
{
    const auto& o = objects_.at(i);
    return (o.bb_hi - o.bb_lo).cast<double>();
}

std::vector<Eigen::Vector3d> RgbdScene::objectCorners(size_t i, const ObjectPose& p) const
{
    const auto& o = objects_.at(i);
    std::vector<Eigen::Vector3d> out;
    const double c = std::cos(p.yaw), s = std::sin(p.yaw);
    for (int k = 0; k < 8; ++k)
    {
        const double x = (k & 1) ? o.bb_hi.x() : o.bb_lo.x();
        const double y = (k & 2) ? o.bb_hi.y() : o.bb_lo.y();
        const double z = (k & 4) ? o.bb_hi.z() : o.bb_lo.z();
        out.emplace_back(p.x + c * x - s * y, p.y + s * x + c * y, p.base_z + z);
    }
    return out;
}

bool RgbdScene::footprintContains(size_t i, const ObjectPose& p, double x, double y,
                                  double margin) const
{
    const auto& o = objects_.at(i);
    const double c = std::cos(p.yaw), s = std::sin(p.yaw);
    const double lx = c * (x - p.x) + s * (y - p.y), ly = -s * (x - p.x) + c * (y - p.y);
    return lx >= o.bb_lo.x() - margin && lx <= o.bb_hi.x() + margin && ly >= o.bb_lo.y() - margin &&
           ly <= o.bb_hi.y() + margin;
}

void RgbdScene::buildInstances(const Eigen::Vector3f& origin, std::vector<Instance>& out) const
{
    out.clear();
    auto add = [&](const Object& o, const ObjectPose& p)
    {
        Instance in;
        in.obj = &o;
        in.id = o.id;
        in.c = static_cast<float>(std::cos(p.yaw));
        in.s = static_cast<float>(std::sin(p.yaw));
        in.pos = Eigen::Vector3d(p.x, p.y, p.base_z).cast<float>();
        const Eigen::Vector3f r = origin - in.pos;
        in.o_local =
            Eigen::Vector3f(in.c * r.x() + in.s * r.y(), -in.s * r.x() + in.c * r.y(), r.z());
        out.push_back(in);
    };
    for (const auto& o : objects_)
        if (o.pose.present) add(o, o.pose);
    for (const auto& g : ghosts_) add(objects_.at(g.object), g.pose);
}

bool RgbdScene::castRayImpl(const Eigen::Vector3f& o, const Eigen::Vector3f& d,
                            const Instance* const* inst, size_t n_inst, SurfaceHit& hit) const
{
    // Room, from the inside: the nearest exit plane.
    const float X = static_cast<float>(room_.size_x_m), Y = static_cast<float>(room_.size_y_m),
                Z = static_cast<float>(room_.size_z_m);
    float best = kInf;
    int face = -1;
    {
        const float tx = d.x() > 0 ? (X - o.x()) / d.x() : (d.x() < 0 ? -o.x() / d.x() : kInf);
        const float ty = d.y() > 0 ? (Y - o.y()) / d.y() : (d.y() < 0 ? -o.y() / d.y() : kInf);
        const float tz = d.z() > 0 ? (Z - o.z()) / d.z() : (d.z() < 0 ? -o.z() / d.z() : kInf);
        if (tz <= tx && tz <= ty)
        {
            best = tz;
            face = d.z() > 0 ? 1 : 0;
        }
        else if (tx <= ty)
        {
            best = tx;
            face = d.x() > 0 ? 3 : 2;
        }
        else
        {
            best = ty;
            face = d.y() > 0 ? 5 : 4;
        }
    }
    uint16_t id = static_cast<uint16_t>(label::kFloor + face);
    const Instance* hit_inst = nullptr;
    int hit_axis = -1;
    const Part* hit_part = nullptr;
    Eigen::Vector3f hit_dl(0, 0, 0);

    for (size_t q = 0; q < n_inst; ++q)
    {
        const Instance& in = *inst[q];
        const Eigen::Vector3f dl(in.c * d.x() + in.s * d.y(), -in.s * d.x() + in.c * d.y(), d.z());
        const Eigen::Vector3f& ol = in.o_local;
        // Bounding box first.
        const Eigen::Vector3f inv(1.f / (std::abs(dl.x()) > 1e-12f ? dl.x() : 1e-12f),
                                  1.f / (std::abs(dl.y()) > 1e-12f ? dl.y() : 1e-12f),
                                  1.f / (std::abs(dl.z()) > 1e-12f ? dl.z() : 1e-12f));
        {
            float tmin = kMinT, tmax = best;
            bool miss = false;
            for (int k = 0; k < 3 && !miss; ++k)
            {
                float t1 = (in.obj->bb_lo[k] - ol[k]) * inv[k],
                      t2 = (in.obj->bb_hi[k] - ol[k]) * inv[k];
                if (t1 > t2) std::swap(t1, t2);
                tmin = std::max(tmin, t1);
                tmax = std::min(tmax, t2);
                miss = tmin > tmax;
            }
            if (miss) continue;
        }
        for (const auto& p : in.obj->parts)
        {
            float tmin = kMinT, tmax = best;
            int axis = -1;
            bool miss = false;
            for (int k = 0; k < 3 && !miss; ++k)
            {
                const float t1 = (p.lo[k] - ol[k]) * inv[k], t2 = (p.hi[k] - ol[k]) * inv[k];
                const float tn = std::min(t1, t2), tf = std::max(t1, t2);
                if (tn > tmin)
                {
                    tmin = tn;
                    axis = 2 * k + (dl[k] > 0 ? 0 : 1);
                }
                tmax = std::min(tmax, tf);
                miss = tmin > tmax;
            }
            if (miss || axis < 0 || tmin >= best) continue;
            best = tmin;
            hit_inst = &in;
            hit_axis = axis;
            hit_part = &p;
            hit_dl = dl;
        }
    }
    if (!std::isfinite(best)) return false;

    hit.t = best;
    const float dn = d.norm();
    if (hit_inst == nullptr)
    {
        const Eigen::Vector3f P = o + best * d;
        static const float kN[6][3] = {{0, 0, 1},  {0, 0, -1}, {1, 0, 0},
                                       {-1, 0, 0}, {0, 1, 0},  {0, -1, 0}};
        hit.normal_world = Eigen::Vector3f(kN[face][0], kN[face][1], kN[face][2]);
        hit.face = face;
        hit.label = id;
        if (face <= 1)
        {
            hit.s = P.x();
            hit.u = P.y();
        }
        else if (face <= 3)
        {
            hit.s = P.y();
            hit.u = P.z();
        }
        else
        {
            hit.s = P.x();
            hit.u = P.z();
        }
        hit.cos_incidence = std::abs(hit.normal_world.dot(d)) / dn;
        return true;
    }
    const Eigen::Vector3f Pl = hit_inst->o_local + best * hit_dl;
    const int k = hit_axis / 2;
    const float sign = (hit_axis & 1) ? 1.f : -1.f;
    Eigen::Vector3f nl = Eigen::Vector3f::Zero();
    nl[k] = sign;
    hit.normal_world = Eigen::Vector3f(hit_inst->c * nl.x() - hit_inst->s * nl.y(),
                                       hit_inst->s * nl.x() + hit_inst->c * nl.y(), nl.z());
    const int a = k == 0 ? 1 : 0, b = k == 2 ? 1 : 2;
    hit.s = Pl[a] - hit_part->lo[a];
    hit.u = Pl[b] - hit_part->lo[b];
    hit.face = hit_part->first_face + hit_axis;
    hit.label = hit_inst->id;
    hit.cos_incidence = std::abs(hit.normal_world.dot(d)) / dn;
    return true;
}

Eigen::Vector3f RgbdScene::sampleTexture(int face, float s, float u) const
{
    const Texture& t = textures_[static_cast<size_t>(faces_[static_cast<size_t>(face)].texture)];
    // Texel centres at (i + 0.5) / texels_per_m, one texel of border; bilinear.
    float x = s * t.texels_per_m + 0.5f, y = u * t.texels_per_m + 0.5f;
    x = std::min(std::max(x, 0.f), static_cast<float>(t.width - 2));
    y = std::min(std::max(y, 0.f), static_cast<float>(t.height - 2));
    const int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
    const float fx = x - x0, fy = y - y0;
    const uint8_t* p00 = &t.bgr[(static_cast<size_t>(y0) * t.width + x0) * 3];
    const uint8_t* p01 = p00 + 3;
    const uint8_t* p10 = p00 + static_cast<size_t>(t.width) * 3;
    const uint8_t* p11 = p10 + 3;
    Eigen::Vector3f c;
    for (int ch = 0; ch < 3; ++ch)
        c[ch] = (1 - fy) * ((1 - fx) * p00[ch] + fx * p01[ch]) +
                fy * ((1 - fx) * p10[ch] + fx * p11[ch]);
    return c;
}

Eigen::Vector3f RgbdScene::shade(const SurfaceHit& hit) const
{
    const float lambert = 0.45f + 0.55f * std::max(0.f, hit.normal_world.dot(kLight));
    return lambert * sampleTexture(hit.face, hit.s, hit.u);
}

bool RgbdScene::castRay(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir,
                        SurfaceHit& hit) const
{
    std::vector<Instance> inst;
    const Eigen::Vector3f o = origin.cast<float>();
    buildInstances(o, inst);
    std::vector<const Instance*> list;
    for (const auto& in : inst) list.push_back(&in);
    return castRayImpl(o, dir.cast<float>(), list.data(), list.size(), hit);
}

void RgbdScene::render(const PinholeModel& cam, const Eigen::Isometry3d& T_world_cam,
                       RenderBuffers& out, int threads, bool labels_only) const
{
    out.resize(cam, !labels_only);
    const Eigen::Matrix3f R = T_world_cam.rotation().cast<float>();
    const Eigen::Vector3f C = T_world_cam.translation().cast<float>();
    std::vector<Instance> inst;
    buildInstances(C, inst);
    const int W = cam.width, H = cam.height;
    const float fx = static_cast<float>(cam.fx), fy = static_cast<float>(cam.fy),
                cx = static_cast<float>(cam.cx), cy = static_cast<float>(cam.cy);

    // Screen rectangle of each object from its projected bounding box (conservative: the image
    // of a convex box in front of the camera is the hull of its projected corners).
    for (auto& in : inst)
    {
        float u0 = kInf, u1 = -kInf, v0 = kInf, v1 = -kInf;
        int behind = 0;
        for (int k = 0; k < 8; ++k)
        {
            const Eigen::Vector3f cl((k & 1) ? in.obj->bb_hi.x() : in.obj->bb_lo.x(),
                                     (k & 2) ? in.obj->bb_hi.y() : in.obj->bb_lo.y(),
                                     (k & 4) ? in.obj->bb_hi.z() : in.obj->bb_lo.z());
            const Eigen::Vector3f pw =
                in.pos + Eigen::Vector3f(in.c * cl.x() - in.s * cl.y(),
                                         in.s * cl.x() + in.c * cl.y(), cl.z());
            const Eigen::Vector3f pc = R.transpose() * (pw - C);
            if (pc.z() < 0.02f)
            {
                ++behind;
                continue;
            }
            const float u = fx * pc.x() / pc.z() + cx, v = fy * pc.y() / pc.z() + cy;
            u0 = std::min(u0, u);
            u1 = std::max(u1, u);
            v0 = std::min(v0, v);
            v1 = std::max(v1, v);
        }
        if (behind == 8)
        {
            in.u0 = in.v0 = 1;
            in.u1 = in.v1 = 0;  // empty
        }
        else if (behind > 0)
        {
            in.u0 = in.v0 = 0;
            in.u1 = W - 1;
            in.v1 = H - 1;
        }
        else
        {
            in.u0 = std::max(0, static_cast<int>(std::floor(std::max(u0, -1e6f))) - 1);
            in.v0 = std::max(0, static_cast<int>(std::floor(std::max(v0, -1e6f))) - 1);
            in.u1 = std::min(W - 1, static_cast<int>(std::ceil(std::min(u1, 1e6f))) + 1);
            in.v1 = std::min(H - 1, static_cast<int>(std::ceil(std::min(v1, 1e6f))) + 1);
        }
    }

    constexpr int kTile = 16;
    const int ntx = (W + kTile - 1) / kTile, nty = (H + kTile - 1) / kTile;
    const int ntiles = ntx * nty;
    auto work = [&](int first, int stride)
    {
        std::vector<const Instance*> list;
        SurfaceHit hit;
        for (int tile = first; tile < ntiles; tile += stride)
        {
            const int tu0 = (tile % ntx) * kTile, tv0 = (tile / ntx) * kTile;
            const int tu1 = std::min(W, tu0 + kTile) - 1, tv1 = std::min(H, tv0 + kTile) - 1;
            list.clear();
            for (const auto& in : inst)
                if (in.u0 <= tu1 && in.u1 >= tu0 && in.v0 <= tv1 && in.v1 >= tv0)
                    list.push_back(&in);
            for (int v = tv0; v <= tv1; ++v)
            {
                const Eigen::Vector3f row =
                    R.col(1) * ((static_cast<float>(v) - cy) / fy) + R.col(2);
                for (int u = tu0; u <= tu1; ++u)
                {
                    const Eigen::Vector3f d = row + R.col(0) * ((static_cast<float>(u) - cx) / fx);
                    const size_t i =
                        static_cast<size_t>(v) * static_cast<size_t>(W) + static_cast<size_t>(u);
                    if (!castRayImpl(C, d, list.data(), list.size(), hit)) continue;
                    out.depth[i] = hit.t;  // the optical z of d is 1, so t is the depth
                    out.labels[i] = hit.label;
                    out.cos_incidence[i] = hit.cos_incidence;
                    if (!labels_only)
                    {
                        const Eigen::Vector3f c = shade(hit);
                        out.bgr[3 * i] = c[0];
                        out.bgr[3 * i + 1] = c[1];
                        out.bgr[3 * i + 2] = c[2];
                    }
                }
            }
        }
    };
    const int n = std::max(1, std::min(threads, ntiles));
    if (n == 1)
    {
        work(0, 1);
        return;
    }
    std::vector<std::thread> pool;
    for (int k = 1; k < n; ++k) pool.emplace_back(work, k, n);
    work(0, n);
    for (auto& t : pool) t.join();
}

bool RgbdScene::surfaceNear(const Eigen::Vector3d& p_world, uint16_t id, SurfaceHit& hit,
                            double& dist) const
{
    const Eigen::Vector3f p = p_world.cast<float>();
    if (id >= label::kFloor && id <= label::kWallY1)
    {
        const int face = id - label::kFloor;
        static const float kN[6][3] = {{0, 0, 1},  {0, 0, -1}, {1, 0, 0},
                                       {-1, 0, 0}, {0, 1, 0},  {0, -1, 0}};
        const float planes[6] = {0.f, static_cast<float>(room_.size_z_m),
                                 0.f, static_cast<float>(room_.size_x_m),
                                 0.f, static_cast<float>(room_.size_y_m)};
        const int axis = face <= 1 ? 2 : (face <= 3 ? 0 : 1);
        dist = std::abs(p[axis] - planes[face]);
        hit.face = face;
        hit.label = id;
        hit.normal_world = Eigen::Vector3f(kN[face][0], kN[face][1], kN[face][2]);
        hit.s = axis == 0 ? p.y() : p.x();
        hit.u = axis == 2 ? p.y() : p.z();
        return true;
    }
    if (id < label::kFirstObject || id - label::kFirstObject >= static_cast<int>(objects_.size()))
        return false;
    const Object& o = objects_[id - label::kFirstObject];
    if (!o.pose.present) return false;
    const float c = static_cast<float>(std::cos(o.pose.yaw)),
                s = static_cast<float>(std::sin(o.pose.yaw));
    const Eigen::Vector3f r = p - Eigen::Vector3d(o.pose.x, o.pose.y, o.pose.base_z).cast<float>();
    const Eigen::Vector3f q(c * r.x() + s * r.y(), -s * r.x() + c * r.y(), r.z());
    double best = std::numeric_limits<double>::infinity();
    for (const auto& part : o.parts)
        for (int f = 0; f < 6; ++f)
        {
            const int k = f / 2;
            Eigen::Vector3f on = q.cwiseMax(part.lo).cwiseMin(part.hi);
            on[k] = (f & 1) ? part.hi[k] : part.lo[k];
            const double dd = (q - on).norm();
            if (dd >= best) continue;
            best = dd;
            const int a = k == 0 ? 1 : 0, b = k == 2 ? 1 : 2;
            Eigen::Vector3f nl = Eigen::Vector3f::Zero();
            nl[k] = (f & 1) ? 1.f : -1.f;
            hit.normal_world =
                Eigen::Vector3f(c * nl.x() - s * nl.y(), s * nl.x() + c * nl.y(), nl.z());
            hit.s = on[a] - part.lo[a];
            hit.u = on[b] - part.lo[b];
            hit.face = part.first_face + f;
            hit.label = id;
        }
    dist = best;
    return true;
}

double RgbdScene::distanceToSurface(const Eigen::Vector3d& p_world, uint16_t id) const
{
    SurfaceHit h;
    double d = 0;
    return surfaceNear(p_world, id, h, d) ? d : std::numeric_limits<double>::infinity();
}

bool RgbdScene::colourAt(const Eigen::Vector3d& p_world, uint16_t id, Eigen::Vector3f& bgr) const
{
    SurfaceHit h;
    double d = 0;
    if (!surfaceNear(p_world, id, h, d)) return false;
    bgr = shade(h);
    return true;
}

Eigen::Isometry3d depthFrameOnRobot(const CameraParams& cam)
{
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(cam.x_m, cam.y_m, cam.height_m);
    // MRPT CPose3D(x, y, z, yaw, pitch, roll): R = Rz(yaw) Ry(pitch) Rx(roll); pitch > 0 looks
    // down.
    T.linear() = (Eigen::AngleAxisd(cam.yaw_deg * M_PI / 180, Eigen::Vector3d::UnitZ()) *
                  Eigen::AngleAxisd(cam.tilt_down_deg * M_PI / 180, Eigen::Vector3d::UnitY()))
                     .toRotationMatrix();
    return T;
}

Eigen::Isometry3d opticalInDepthFrame()
{
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = (Eigen::AngleAxisd(-M_PI / 2, Eigen::Vector3d::UnitZ()) *
                  Eigen::AngleAxisd(-M_PI / 2, Eigen::Vector3d::UnitX()))
                     .toRotationMatrix();
    return T;
}

namespace
{
/// Hand-held motion: roll, pitch and height each follow a sine of their own period, the
/// periods in ratios that never repeat together over a run (1 : 1.37 : 0.71 of
/// handheld_period_s), with fixed phases so that the three do not start at zero together.
constexpr double kPitchPeriodRatio = 1.37, kHeightPeriodRatio = 0.71;
constexpr double kPitchPhaseRad = 1.0, kHeightPhaseRad = 2.0;
}  // namespace

Eigen::Isometry3d carrierPoseInWorld(const CameraParams& cam, double x, double y, double theta,
                                     double t_s)
{
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(x, y, 0);
    T.linear() = Eigen::AngleAxisd(theta, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    if (cam.path != "handheld") return T;
    const double w = 2 * M_PI / cam.handheld_period_s, a = cam.handheld_tilt_deg * M_PI / 180;
    const double roll = a * std::sin(w * t_s);
    const double pitch = a * std::sin(w / kPitchPeriodRatio * t_s + kPitchPhaseRad);
    const double dz =
        cam.handheld_height_m * std::sin(w / kHeightPeriodRatio * t_s + kHeightPhaseRad);
    // Tilted about the mount point (the camera), not about the floor below it.
    const Eigen::Vector3d pivot(cam.x_m, cam.y_m, cam.height_m);
    Eigen::Isometry3d W = Eigen::Isometry3d::Identity();
    W.linear() = (Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
                  Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()))
                     .toRotationMatrix();
    W.translation() = pivot - W.linear() * pivot + Eigen::Vector3d(0, 0, dz);
    return T * W;
}

Eigen::Isometry3d cameraPoseInWorld(const CameraParams& cam, double x, double y, double theta,
                                    double t_s)
{
    return carrierPoseInWorld(cam, x, y, theta, t_s) * depthFrameOnRobot(cam) *
           opticalInDepthFrame();
}

PinholeModel pinholeFrom(const CameraParams& cam)
{
    return PinholeModel{cam.width_px, cam.height_px, cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px};
}
}  // namespace dekf::sim
