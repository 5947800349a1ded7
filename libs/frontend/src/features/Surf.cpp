/// \file Surf.cpp
/// SURF from Bay et al. (ECCV 2006, CVIU 2008). See Surf.h for the conventions.

#include "dekf/frontend/features/Surf.h"

#include <dekf/core/Config.h>
#include <dekf/core/Simd.h>

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <array>
#include <atomic>
#include <cfloat>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <mutex>
#include <numeric>
#include <set>
#include <stdexcept>
#include <tuple>

#if defined(__GNUC__) && defined(__x86_64__)
#include <immintrin.h>
#define DEKF_SURF_HAVE_AVX2 1
#define DEKF_SURF_ALWAYS_INLINE __attribute__((always_inline))
#else
#define DEKF_SURF_HAVE_AVX2 0
#define DEKF_SURF_ALWAYS_INLINE
#endif

namespace dekf::frontend
{
namespace
{
constexpr float kPi = 3.14159265358979323846f;
/// Relative weight of Dxy in the determinant (0.9^2, Bay et al. 2008 eq. 4).
constexpr float kDxyWeight = 0.81f;
/// Offset beyond which a fit moves to the neighbouring sample (interpolation_moves > 0).
constexpr float kMoveOffset = 0.5f;
/// Largest offset (samples, in x, y and layer) of the accepted fit without moves, as the
/// reference (OpenCV contrib SURF) accepts its single quadratic fit.
constexpr float kMaxOffsetNoMoves = 1.0f;
/// Orientation: samples within radius 6 s at step s, Gaussian sigma 2 s, window pi/3.
constexpr int kOriRadius = 6;
constexpr float kOriSigma = 2.0f;
/// Descriptor: 20 s square, 4x4 sub-regions of 5x5 samples, Gaussian sigma 3.3 s.
constexpr int kDescSamples = 20;
constexpr int kSubSamples = 5;
constexpr float kDescSigma = 3.3f;

/// Sum of rows [y0, y1) and columns [x0, x1) of the image behind integral `I` (stride S).
inline int32_t boxSum(const uint32_t* I, int S, int y0, int x0, int y1, int x1)
{
    return static_cast<int32_t>(I[y1 * S + x1] - I[y0 * S + x1] - I[y1 * S + x0] + I[y0 * S + x0]);
}

/// Integral image with its size, shared by the stages of one call.
struct Integral
{
    cv::Mat mat;  ///< (h+1) x (w+1) CV_32S holding uint32 values
    int w = 0, h = 0;
    const uint32_t* data() const { return reinterpret_cast<const uint32_t*>(mat.ptr<int32_t>(0)); }
    int stride() const { return static_cast<int>(mat.step1()); }
};

Integral makeIntegral(const cv::Mat& image)
{
    Integral in;
    const cv::Mat grey = surf_detail::toGrey8(image);
    // Reused per calling thread (see the response maps in fastHessian).
    thread_local cv::Mat sum;
    surf_detail::integralU32(grey, sum);
    in.mat = sum;
    in.w = grey.cols;
    in.h = grey.rows;
    return in;
}

/// One Fast-Hessian response map on the sampling grid of an octave.
struct ResponseLayer
{
    int size = 0;  ///< filter side L
    cv::Mat det;   ///< CV_32F, rows x cols of the octave grid; 0 where the filter does not fit
};

/// Integral-image offsets of the 32 box corners of Dxx, Dyy and Dxy around a centre pixel.
struct BoxOffsets
{
    int xa, xb, xc, xd, xma, xmb, xmc, xmd;  // Dxx: whole, middle lobe
    int ya, yb, yc, yd, yma, ymb, ymc, ymd;  // Dyy
    int tla, tlb, tlc, tld, tra, trb, trc, trd, bla, blb, blc, bld, bra, brb, brc, brd;  // Dxy
};

/// Determinant of the Hessian for grid columns [k0, k1) of one row, sampled every kStep pixels
/// (kStep = 0: every `step` pixels, not known at compile time). Always inlined, so that each
/// caller below compiles it for its own instruction set and its constant step.
template <int kStep>
DEKF_SURF_ALWAYS_INLINE inline void responseRow(const uint32_t* row, int k0, int k1, float* out,
                                                float inv_area, const BoxOffsets& offsets, int step)
{
    const BoxOffsets o = offsets;  // local copy: no reloads inside the loop
    for (int k = k0; k < k1; ++k)
    {
        const uint32_t* p = row + k * (kStep > 0 ? kStep : step);
        const auto dxx = static_cast<int32_t>(p[o.xa] - p[o.xb] - p[o.xc] + p[o.xd]) -
                         3 * static_cast<int32_t>(p[o.xma] - p[o.xmb] - p[o.xmc] + p[o.xmd]);
        const auto dyy = static_cast<int32_t>(p[o.ya] - p[o.yb] - p[o.yc] + p[o.yd]) -
                         3 * static_cast<int32_t>(p[o.yma] - p[o.ymb] - p[o.ymc] + p[o.ymd]);
        const auto dxy = static_cast<int32_t>(p[o.tla] - p[o.tlb] - p[o.tlc] + p[o.tld]) +
                         static_cast<int32_t>(p[o.bra] - p[o.brb] - p[o.brc] + p[o.brd]) -
                         static_cast<int32_t>(p[o.tra] - p[o.trb] - p[o.trc] + p[o.trd]) -
                         static_cast<int32_t>(p[o.bla] - p[o.blb] - p[o.blc] + p[o.bld]);
        const float fxx = static_cast<float>(dxx) * inv_area;
        const float fyy = static_cast<float>(dyy) * inv_area;
        const float fxy = static_cast<float>(dxy) * inv_area;
        out[k] = fxx * fyy - kDxyWeight * fxy * fxy;
    }
}

/// The rows of steps 1 and 2 (octaves 0 and 1, most of the work), once for the baseline
/// instruction set and, on x86-64, once for AVX2 (8 samples per instruction instead of SSE2's 4).
/// Integer box sums and float products without FMA contraction: both give the same bits.
template <int kStep>
void responseRowBaseline(const uint32_t* row, int k0, int k1, float* out, float inv_area,
                         const BoxOffsets& o)
{
    responseRow<kStep>(row, k0, k1, out, inv_area, o, kStep);
}
#if DEKF_SURF_HAVE_AVX2
template <int kStep>
__attribute__((target("avx2"))) void responseRowAvx2(const uint32_t* row, int k0, int k1,
                                                     float* out, float inv_area,
                                                     const BoxOffsets& o)
{
    responseRow<kStep>(row, k0, k1, out, inv_area, o, kStep);
}
#endif

/// 1 = AVX2 kernel, 0 = baseline; starts as what the CPU supports, unless DEKF_SIMD=0
/// (core::simdAllowed); surf_detail::setSimd changes it.
std::atomic<int>& simdChoice()
{
    static std::atomic<int> choice{surf_detail::simdAvailable() && core::simdAllowed() ? 1 : 0};
    return choice;
}

/// Fills `layer.det` for the grid rows [r0, r1) of an octave with sampling step `step`.
void computeResponseRows(const Integral& in, int step, ResponseLayer& layer, int r0, int r1)
{
    const int L = layer.size;
    const int l = L / 3;
    const int r = (L - 1) / 2;
    const int S = in.stride();
    const uint32_t* I = in.data();
    const float inv_area = 1.0f / static_cast<float>(L * L);
    const int cols = layer.det.cols;
    // Grid columns whose filter fits: r <= k*step <= w-1-r.
    const int k0 = (r + step - 1) / step;
    const int k1 = (in.w - 1 - r) >= 0 ? (in.w - 1 - r) / step + 1 : 0;  // exclusive
    // Offsets (relative to the integral index of the centre pixel) of the box corners.
    auto off = [S](int dy, int dx) { return dy * S + dx; };
    // Dxx: whole (rows [-(l-1), l), cols [-r, r+1)) minus 3 x middle (cols [-(l-1)/2, (l-1)/2+1)).
    const int hy0 = -(l - 1), hy1 = l, mx0 = -(l - 1) / 2, mx1 = (l - 1) / 2 + 1;
    const int xa = off(hy1, r + 1), xb = off(hy0, r + 1), xc = off(hy1, -r), xd = off(hy0, -r);
    const int xma = off(hy1, mx1), xmb = off(hy0, mx1), xmc = off(hy1, mx0), xmd = off(hy0, mx0);
    // Dyy: the transpose.
    const int ya = off(r + 1, hy1), yb = off(-r, hy1), yc = off(r + 1, hy0), yd = off(-r, hy0);
    const int yma = off(mx1, hy1), ymb = off(mx0, hy1), ymc = off(mx1, hy0), ymd = off(mx0, hy0);
    // Dxy: four l x l boxes around the centre pixel, one pixel gap.
    // top-left rows [-l, 0) cols [-l, 0); top-right cols [1, l+1); bottom rows [1, l+1).
    const int t0 = -l, t1 = 0, b0 = 1, b1 = l + 1;
    const int tla = off(t1, t1), tlb = off(t0, t1), tlc = off(t1, t0), tld = off(t0, t0);
    const int tra = off(t1, b1), trb = off(t0, b1), trc = off(t1, b0), trd = off(t0, b0);
    const int bla = off(b1, t1), blb = off(b0, t1), blc = off(b1, t0), bld = off(b0, t0);
    const int bra = off(b1, b1), brb = off(b0, b1), brc = off(b1, b0), brd = off(b0, b0);
    const BoxOffsets offs{xa,  xb,  xc,  xd,  xma, xmb, xmc, xmd, ya,  yb,  yc,
                          yd,  yma, ymb, ymc, ymd, tla, tlb, tlc, tld, tra, trb,
                          trc, trd, bla, blb, blc, bld, bra, brb, brc, brd};
    [[maybe_unused]] const bool avx2 = simdChoice().load(std::memory_order_relaxed) != 0;

    for (int j = r0; j < r1; ++j)
    {
        float* out = layer.det.ptr<float>(j);
        const int y = j * step;
        if (y < r || y > in.h - 1 - r || k1 <= k0)
        {
            std::fill(out, out + cols, 0.0f);
            continue;
        }
        std::fill(out, out + std::min(k0, cols), 0.0f);
        if (k1 < cols) std::fill(out + k1, out + cols, 0.0f);
        const uint32_t* row = I + y * S;
        // Steps 1 and 2 get loops of their own so that the compiler vectorises them.
        if (step > 2) responseRow<0>(row, k0, k1, out, inv_area, offs, step);
#if DEKF_SURF_HAVE_AVX2
        else if (avx2)
            (step == 1 ? responseRowAvx2<1> : responseRowAvx2<2>)(row, k0, k1, out, inv_area, offs);
#endif
        else
            (step == 1 ? responseRowBaseline<1> : responseRowBaseline<2>)(row, k0, k1, out,
                                                                          inv_area, offs);
    }
}

/// Laplacian (Dxx + Dyy) sign at pixel (x, y) for filter side L; +1 for a dark blob.
int laplacianSign(const Integral& in, int x, int y, int L)
{
    const int l = L / 3, r = (L - 1) / 2;
    const uint32_t* I = in.data();
    const int S = in.stride();
    x = std::clamp(x, r, in.w - 1 - r);
    y = std::clamp(y, r, in.h - 1 - r);
    const int dxx = boxSum(I, S, y - (l - 1), x - r, y + l, x + r + 1) -
                    3 * boxSum(I, S, y - (l - 1), x - (l - 1) / 2, y + l, x + (l - 1) / 2 + 1);
    const int dyy = boxSum(I, S, y - r, x - (l - 1), y + r + 1, x + l) -
                    3 * boxSum(I, S, y - (l - 1) / 2, x - (l - 1), y + (l - 1) / 2 + 1, x + l);
    return dxx + dyy >= 0 ? 1 : -1;
}

/// Solves the 3x3 system A x = b by Cramer's rule; false if singular.
bool solve3(const float A[3][3], const float b[3], float x[3])
{
    const float det = A[0][0] * (A[1][1] * A[2][2] - A[1][2] * A[2][1]) -
                      A[0][1] * (A[1][0] * A[2][2] - A[1][2] * A[2][0]) +
                      A[0][2] * (A[1][0] * A[2][1] - A[1][1] * A[2][0]);
    if (!(std::abs(det) > 1e-20f)) return false;
    for (int c = 0; c < 3; ++c)
    {
        float M[3][3];
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) M[i][j] = (j == c) ? b[i] : A[i][j];
        x[c] = (M[0][0] * (M[1][1] * M[2][2] - M[1][2] * M[2][1]) -
                M[0][1] * (M[1][0] * M[2][2] - M[1][2] * M[2][0]) +
                M[0][2] * (M[1][0] * M[2][1] - M[1][1] * M[2][0])) /
               det;
    }
    return true;
}

/// Sub-sample offset (x, y, layer) of the maximum of a 3x3x3 neighbourhood [layer][row][col]
/// by a quadratic fit (Brown and Lowe 2002); false if singular.
bool quadraticOffset(const float nb[3][3][3], float off[3])
{
    const float v = nb[1][1][1];
    const float g[3] = {0.5f * (nb[1][1][2] - nb[1][1][0]), 0.5f * (nb[1][2][1] - nb[1][0][1]),
                        0.5f * (nb[2][1][1] - nb[0][1][1])};
    const float dxx = nb[1][1][2] + nb[1][1][0] - 2 * v;
    const float dyy = nb[1][2][1] + nb[1][0][1] - 2 * v;
    const float dss = nb[2][1][1] + nb[0][1][1] - 2 * v;
    const float dxy = 0.25f * (nb[1][2][2] - nb[1][2][0] - nb[1][0][2] + nb[1][0][0]);
    const float dxs = 0.25f * (nb[2][1][2] - nb[2][1][0] - nb[0][1][2] + nb[0][1][0]);
    const float dys = 0.25f * (nb[2][2][1] - nb[2][0][1] - nb[0][2][1] + nb[0][0][1]);
    const float A[3][3] = {{dxx, dxy, dxs}, {dxy, dyy, dys}, {dxs, dys, dss}};
    const float b[3] = {-g[0], -g[1], -g[2]};
    return solve3(A, b, off);
}

/// Total order on keypoints (best response first) so that the output never depends on threads.
bool betterKeypoint(const cv::KeyPoint& a, const cv::KeyPoint& b)
{
    if (a.response != b.response) return a.response > b.response;
    if (a.pt.y != b.pt.y) return a.pt.y < b.pt.y;
    if (a.pt.x != b.pt.x) return a.pt.x < b.pt.x;
    if (a.size != b.size) return a.size < b.size;
    return a.octave < b.octave;
}

/// Fast-Hessian detection: response maps, 3x3x3 NMS and interpolation.
std::vector<cv::KeyPoint> fastHessian(const Integral& in, const SurfParams& p)
{
    std::vector<cv::KeyPoint> all;
    std::mutex all_mutex;
    const float threshold = static_cast<float>(p.hessian_threshold);
    for (int o = 0; o < p.octaves; ++o)
    {
        const int step = p.initial_step << std::max(0, o - p.first_subsampled_octave + 1);
        const int nl = p.layers + 2;
        if (surf_detail::filterSize(o, 0) > std::min(in.w, in.h)) break;
        const int rows = (in.h - 1) / step + 1, cols = (in.w - 1) / step + 1;
        // Response maps are kept per calling thread and reused by the next call of the same
        // size: fresh maps cost page faults that took longer than computing them.
        thread_local std::vector<std::vector<cv::Mat>> pool;
        if (pool.size() <= static_cast<size_t>(o)) pool.resize(static_cast<size_t>(o) + 1);
        auto& maps = pool[static_cast<size_t>(o)];
        if (maps.size() < static_cast<size_t>(nl)) maps.resize(static_cast<size_t>(nl));
        std::vector<ResponseLayer> layers(static_cast<size_t>(nl));
        for (int i = 0; i < nl; ++i)
        {
            layers[i].size = surf_detail::filterSize(o, i);
            maps[static_cast<size_t>(i)].create(rows, cols, CV_32F);
            layers[i].det = maps[static_cast<size_t>(i)];
        }
        // One job per block of rows, all layers of the octave in turn: the layers read the
        // same rows of the integral image while they are in cache.
        constexpr int kBlock = 16;
        const int blocks = (rows + kBlock - 1) / kBlock;
        cv::parallel_for_(cv::Range(0, blocks),
                          [&](const cv::Range& range)
                          {
                              for (int b = range.start; b < range.end; ++b)
                                  for (int i = 0; i < nl; ++i)
                                      computeResponseRows(in, step, layers[i], b * kBlock,
                                                          std::min(rows, (b + 1) * kBlock));
                          });

        const int dL = 6 << o;  // filter side increment between layers of this octave
        for (int i = 1; i <= p.layers; ++i)
        {
            // The largest filter (layer i+1) must fit at the neighbours of the sample.
            const int r = (layers[i + 1].size - 1) / 2;
            const int k0 = (r + step - 1) / step + 1;
            const int k1 = (in.w - 1 - r) / step - 1;  // inclusive
            const int j0 = (r + step - 1) / step + 1;
            const int j1 = (in.h - 1 - r) / step - 1;
            if (k1 < k0 || j1 < j0) continue;
            const cv::Mat& lo = layers[i - 1].det;
            const cv::Mat& mid = layers[i].det;
            const cv::Mat& hi = layers[i + 1].det;
            cv::parallel_for_(
                cv::Range(j0, j1 + 1),
                [&](const cv::Range& range)
                {
                    std::vector<cv::KeyPoint> found;
                    for (int j = range.start; j < range.end; ++j)
                    {
                        const float* m0 = mid.ptr<float>(j - 1);
                        const float* m1 = mid.ptr<float>(j);
                        const float* m2 = mid.ptr<float>(j + 1);
                        for (int k = k0; k <= k1; ++k)
                        {
                            // Most samples are below the threshold: test 8 at once (a loop
                            // the compiler vectorises) and skip them together.
                            if (k + 8 <= k1 + 1)
                            {
                                int above = 0;
                                for (int q = 0; q < 8; ++q) above |= m1[k + q] > threshold;
                                if (!above)
                                {
                                    k += 7;
                                    continue;
                                }
                            }
                            const float v = m1[k];
                            if (v <= threshold) continue;
                            if (!(v > m1[k - 1] && v > m1[k + 1] && v > m0[k - 1] && v > m0[k] &&
                                  v > m0[k + 1] && v > m2[k - 1] && v > m2[k] && v > m2[k + 1]))
                                continue;
                            bool is_max = true;
                            for (const cv::Mat* adj : {&lo, &hi})
                            {
                                for (int dj = -1; dj <= 1 && is_max; ++dj)
                                {
                                    const float* a = adj->ptr<float>(j + dj);
                                    if (!(v > a[k - 1] && v > a[k] && v > a[k + 1])) is_max = false;
                                }
                            }
                            if (!is_max) continue;
                            // Quadratic fit on the 3x3x3 neighbourhood [layer][row][col]
                            // (Brown and Lowe 2002). interpolation_moves = 0: one fit, kept when
                            // every offset is within one sample. Otherwise an offset beyond half
                            // a sample moves the fit to that neighbour, at most that many times.
                            int kk = k, jj = j, li = i;
                            float nb[3][3][3];
                            float off[3];
                            bool ok = false;
                            for (int move = 0; move <= p.interpolation_moves; ++move)
                            {
                                for (int ls = 0; ls < 3; ++ls)
                                    for (int dj = 0; dj < 3; ++dj)
                                    {
                                        const float* row =
                                            layers[static_cast<size_t>(li + ls - 1)].det.ptr<float>(
                                                jj + dj - 1);
                                        for (int dk = 0; dk < 3; ++dk)
                                            nb[ls][dj][dk] = row[kk + dk - 1];
                                    }
                                if (!quadraticOffset(nb, off)) break;
                                if (p.interpolation_moves == 0)
                                {
                                    // One fit, kept when within one sample (as the reference).
                                    ok = std::abs(off[0]) <= kMaxOffsetNoMoves &&
                                         std::abs(off[1]) <= kMaxOffsetNoMoves &&
                                         std::abs(off[2]) <= kMaxOffsetNoMoves;
                                    break;
                                }
                                auto sgn = [](float x)
                                { return x > kMoveOffset ? 1 : (x < -kMoveOffset ? -1 : 0); };
                                const int mk = sgn(off[0]), mj = sgn(off[1]), ml = sgn(off[2]);
                                if (mk == 0 && mj == 0 && ml == 0)
                                {
                                    ok = true;
                                    break;
                                }
                                if (move == p.interpolation_moves) break;
                                kk += mk;
                                jj += mj;
                                li += ml;
                                if (li < 1 || li > p.layers) break;
                                // The largest filter of the new triple must fit at the neighbours.
                                const int rr = (layers[static_cast<size_t>(li + 1)].size - 1) / 2;
                                if ((kk - 1) * step < rr || (kk + 1) * step > in.w - 1 - rr ||
                                    (jj - 1) * step < rr || (jj + 1) * step > in.h - 1 - rr)
                                    break;
                            }
                            if (!ok) continue;
                            const int px = kk * step, py = jj * step;
                            off[0] *= static_cast<float>(step);
                            off[1] *= static_cast<float>(step);
                            cv::KeyPoint kp;
                            kp.pt.x = static_cast<float>(px) + off[0];
                            kp.pt.y = static_cast<float>(py) + off[1];
                            kp.size = static_cast<float>(layers[static_cast<size_t>(li)].size) +
                                      off[2] * static_cast<float>(dL);
                            kp.angle = 0.0f;
                            kp.response = v;  // the maximum that was found
                            kp.octave = o;
                            kp.class_id =
                                laplacianSign(in, px, py, layers[static_cast<size_t>(li)].size);
                            found.push_back(kp);
                        }
                    }
                    std::lock_guard<std::mutex> lk(all_mutex);
                    all.insert(all.end(), found.begin(), found.end());
                });
        }
    }
    std::sort(all.begin(), all.end(), betterKeypoint);
    // Two maxima whose fits moved to the same sample give the same point: keep the stronger.
    std::set<std::tuple<int, float, float, float>> seen;
    std::vector<cv::KeyPoint> unique;
    unique.reserve(all.size());
    for (const auto& kp : all)
        if (seen.emplace(kp.octave, kp.pt.x, kp.pt.y, kp.size).second) unique.push_back(kp);
    return unique;
}

/// Gaussian weights of the orientation samples (sigma 2 s), indexed [j + 6][i + 6].
struct OrientationWeights
{
    float w[2 * kOriRadius + 1][2 * kOriRadius + 1];
    OrientationWeights()
    {
        for (int j = -kOriRadius; j <= kOriRadius; ++j)
            for (int i = -kOriRadius; i <= kOriRadius; ++i)
                w[j + kOriRadius][i + kOriRadius] =
                    std::exp(-static_cast<float>(i * i + j * j) / (2.0f * kOriSigma * kOriSigma));
    }
};

/// The 20 x 20 descriptor samples in the order n = 20 b + a (b: row, a: column): their grid
/// coordinates u, v (units of s, keypoint frame), Gaussian weights (sigma 3.3 s) and the index
/// of their 5 x 5 sub-region (4 (b / 5) + a / 5).
struct DescriptorGrid
{
    static constexpr int kCount = kDescSamples * kDescSamples;
    alignas(32) float u[kCount];
    alignas(32) float v[kCount];
    alignas(32) float w[kCount];
    int region[kCount];
    DescriptorGrid()
    {
        for (int b = 0; b < kDescSamples; ++b)
            for (int a = 0; a < kDescSamples; ++a)
            {
                const int n = b * kDescSamples + a;
                u[n] = static_cast<float>(a) - 9.5f;
                v[n] = static_cast<float>(b) - 9.5f;
                w[n] = std::exp(-(u[n] * u[n] + v[n] * v[n]) / (2.0f * kDescSigma * kDescSigma));
                region[n] = (b / kSubSamples) * 4 + a / kSubSamples;
            }
    }
};

/// Haar responses of half side `h` centred at pixel (x, y), no bounds check: the caller has
/// checked h <= x <= w - h and h <= y <= h_img - h. Eight integral values (the centre is not
/// needed): rx = box(right half) - box(left half), ry = box(lower half) - box(upper half).
DEKF_SURF_ALWAYS_INLINE inline void haarUnchecked(const uint32_t* I, int S, int x, int y, int h,
                                                  float& rx, float& ry)
{
    const uint32_t* r0 = I + (y - h) * S;
    const uint32_t* rc = I + y * S;
    const uint32_t* r1 = I + (y + h) * S;
    const int x0 = x - h, x1 = x + h;
    rx = static_cast<float>(
        static_cast<int32_t>((r1[x1] - r0[x1]) - 2u * (r1[x] - r0[x]) + (r1[x0] - r0[x0])));
    ry = static_cast<float>(
        static_cast<int32_t>((r1[x1] - r1[x0]) - 2u * (rc[x1] - rc[x0]) + (r0[x1] - r0[x0])));
}

/// atan2(y, x) in degrees, [0, 360): octant reduction and the odd degree-7 polynomial in
/// c = min / (max + DBL_EPSILON) of OpenCV's cv::fastAtan2 (its coefficients and operation order,
/// no FMA), so the same floats as cv::fastAtan2 and so the same orientation bins as before
/// (Surf.OwnAtan2GivesTheBitsOfFastAtan2). Branch-free, so that a loop over samples vectorises.
DEKF_SURF_ALWAYS_INLINE inline float atan2Degrees(float y, float x)
{
    constexpr float kDeg = static_cast<float>(180.0 / 3.14159265358979323846);
    constexpr float p1 = 0.9997878412794807f * kDeg, p3 = -0.3258083974640975f * kDeg;
    constexpr float p5 = 0.1555786518463281f * kDeg, p7 = -0.04432655554792128f * kDeg;
    const float ax = std::abs(x), ay = std::abs(y);
    const bool steep = ay > ax;
    const float lo = steep ? ax : ay;
    const float hi = steep ? ay : ax;
    const float c = lo / (hi + static_cast<float>(DBL_EPSILON));
    const float c2 = c * c;
    float a = (((p7 * c2 + p5) * c2 + p3) * c2 + p1) * c;
    a = steep ? 90.0f - a : a;
    a = x < 0.0f ? 180.0f - a : a;
    a = y < 0.0f ? 360.0f - a : a;
    return a;
}

/// Nearest integer, halves away from zero: std::lround for |v| < 2^31, without its library
/// call, so that loops over samples vectorise. v - trunc(v) is exact in float.
DEKF_SURF_ALWAYS_INLINE inline int roundHalfAway(float v)
{
    const int t = static_cast<int>(v);
    const float f = v - static_cast<float>(t);
    return t + (f >= 0.5f ? 1 : 0) - (f <= -0.5f ? 1 : 0);
}

/// Dominant orientation in radians [0, 2 pi), image coordinates (Bay et al. 2008 sec. 4.1).
/// The Haar responses are summed into 1-degree bins; the pi/3 window slides bin by bin.
/// The sample grid is separable: column i and row j are rounded once each.
DEKF_SURF_ALWAYS_INLINE inline float orientationImpl(const Integral& in, const cv::KeyPoint& kp)
{
    static const OrientationWeights kOriWeights;
    constexpr int kBins = 360;
    constexpr int kWindowBins = 60;  // pi/3
    constexpr int kSide = 2 * kOriRadius + 1;
    constexpr int kMaxSamples = kSide * kSide;
    const float s = 1.2f * kp.size / 9.0f;
    const int side = std::max(2, 2 * static_cast<int>(std::lround(2.0f * s)));
    const int h = side / 2;
    int xs[kSide], ys[kSide];
    bool x_ok[kSide], y_ok[kSide];
    for (int i = -kOriRadius; i <= kOriRadius; ++i)
    {
        const int x = roundHalfAway(kp.pt.x + static_cast<float>(i) * s);
        const int y = roundHalfAway(kp.pt.y + static_cast<float>(i) * s);
        xs[i + kOriRadius] = x;
        ys[i + kOriRadius] = y;
        x_ok[i + kOriRadius] = x - h >= 0 && x + h <= in.w;
        y_ok[i + kOriRadius] = y - h >= 0 && y + h <= in.h;
    }
    const uint32_t* I = in.data();
    const int S = in.stride();
    float rx[kMaxSamples], ry[kMaxSamples], wt[kMaxSamples];
    int n = 0;
    for (int j = -kOriRadius; j <= kOriRadius; ++j)
    {
        if (!y_ok[j + kOriRadius]) continue;
        for (int i = -kOriRadius; i <= kOriRadius; ++i)
        {
            if (i * i + j * j >= kOriRadius * kOriRadius || !x_ok[i + kOriRadius]) continue;
            float gx, gy;
            haarUnchecked(I, S, xs[i + kOriRadius], ys[j + kOriRadius], h, gx, gy);
            if (gx == 0.0f && gy == 0.0f) continue;
            rx[n] = gx;
            ry[n] = gy;
            wt[n] = kOriWeights.w[j + kOriRadius][i + kOriRadius];
            ++n;
        }
    }
    if (n == 0) return 0.0f;
    int bins[kMaxSamples];
    for (int k = 0; k < n; ++k)
    {
        const int b = static_cast<int>(atan2Degrees(ry[k], rx[k]));
        bins[k] = b < kBins - 1 ? b : kBins - 1;
    }
    std::array<float, kBins> bx{}, by{};
    for (int k = 0; k < n; ++k)
    {
        bx[static_cast<size_t>(bins[k])] += wt[k] * rx[k];
        by[static_cast<size_t>(bins[k])] += wt[k] * ry[k];
    }
    // Window sums for every start, by the same serial additions as a sliding window (so the
    // same floats), without a modulo or a branch inside the chain; then the first maximum.
    std::array<float, kBins> wx, wy;
    float sx = 0.0f, sy = 0.0f;
    for (int b = 0; b < kWindowBins; ++b)
    {
        sx += bx[static_cast<size_t>(b)];
        sy += by[static_cast<size_t>(b)];
    }
    wx[0] = sx;
    wy[0] = sy;
    for (int start = 1; start <= kBins - kWindowBins; ++start)
    {
        sx += bx[static_cast<size_t>(start + kWindowBins - 1)] - bx[static_cast<size_t>(start - 1)];
        sy += by[static_cast<size_t>(start + kWindowBins - 1)] - by[static_cast<size_t>(start - 1)];
        wx[static_cast<size_t>(start)] = sx;
        wy[static_cast<size_t>(start)] = sy;
    }
    for (int start = kBins - kWindowBins + 1; start < kBins; ++start)
    {
        sx += bx[static_cast<size_t>(start + kWindowBins - 1 - kBins)] -
              bx[static_cast<size_t>(start - 1)];
        sy += by[static_cast<size_t>(start + kWindowBins - 1 - kBins)] -
              by[static_cast<size_t>(start - 1)];
        wx[static_cast<size_t>(start)] = sx;
        wy[static_cast<size_t>(start)] = sy;
    }
    // Squared lengths are >= 0, so their bit patterns order as the floats do: an integer
    // maximum (vectorised), then its first start.
    std::array<int32_t, kBins> m;
    int32_t top = 0;
    for (size_t b = 0; b < kBins; ++b)
    {
        const float len2 = wx[b] * wx[b] + wy[b] * wy[b];
        int32_t bits;
        std::memcpy(&bits, &len2, sizeof bits);
        m[b] = bits;
        top = bits > top ? bits : top;
    }
    int best = 0;
    while (m[static_cast<size_t>(best)] != top) ++best;
    const float best_x = wx[static_cast<size_t>(best)], best_y = wy[static_cast<size_t>(best)];
    float a = std::atan2(best_y, best_x);
    if (a < 0) a += 2 * kPi;
    return a;
}

/// The rotated, weighted Haar responses (du, dv) of the descriptor samples of one keypoint;
/// a sample whose Haar box leaves the image gives (0, 0). x = kx + s (u co - v si),
/// y = ky + s (u si + v co), rounded to the nearest pixel, halves away from zero.
DEKF_SURF_ALWAYS_INLINE inline void descriptorSamplesImpl(const Integral& in,
                                                          const DescriptorGrid& g, float kx,
                                                          float ky, float s, int h, float co,
                                                          float si, float* du, float* dv)
{
    const uint32_t* I = in.data();
    const int S = in.stride();
    for (int n = 0; n < DescriptorGrid::kCount; ++n)
    {
        const int x = roundHalfAway(kx + s * (g.u[n] * co - g.v[n] * si));
        const int y = roundHalfAway(ky + s * (g.u[n] * si + g.v[n] * co));
        if (x - h < 0 || y - h < 0 || x + h > in.w || y + h > in.h)
        {
            du[n] = dv[n] = 0.0f;
            continue;
        }
        float rx, ry;
        haarUnchecked(I, S, x, y, h, rx, ry);
        du[n] = g.w[n] * (rx * co + ry * si);
        dv[n] = g.w[n] * (-rx * si + ry * co);
    }
}

#if DEKF_SURF_HAVE_AVX2
__attribute__((target("avx2"), always_inline)) inline __m256i gather(const int* I, __m256i idx)
{
    return _mm256_i32gather_epi32(I, idx, 4);
}

/// roundHalfAway for 8 floats: truncate, then +1 where the remainder is >= 0.5 and -1 where it is
/// <= -0.5 (a true comparison is all ones, -1 as an integer).
__attribute__((target("avx2"), always_inline)) inline __m256i roundHalfAwayAvx2(__m256 v)
{
    const __m256i t = _mm256_cvttps_epi32(v);
    const __m256 f = _mm256_sub_ps(v, _mm256_cvtepi32_ps(t));
    const __m256i up = _mm256_castps_si256(_mm256_cmp_ps(f, _mm256_set1_ps(0.5f), _CMP_GE_OQ));
    const __m256i down = _mm256_castps_si256(_mm256_cmp_ps(f, _mm256_set1_ps(-0.5f), _CMP_LE_OQ));
    return _mm256_add_epi32(_mm256_sub_epi32(t, up), down);
}

/// descriptorSamples for a keypoint whose samples all lie inside the image, 8 samples at a
/// time with gathers from the integral image: the same operations in the same order (no FMA),
/// so the same bits (Surf.Avx2AndBaselineKernelsGiveTheSameBits).
__attribute__((target("avx2"))) void descriptorSamplesInsideAvx2(const Integral& in,
                                                                 const DescriptorGrid& g, float kx,
                                                                 float ky, float s, int h, float co,
                                                                 float si, float* du, float* dv)
{
    const auto* I = reinterpret_cast<const int*>(in.data());
    const __m256 vkx = _mm256_set1_ps(kx), vky = _mm256_set1_ps(ky), vs = _mm256_set1_ps(s);
    const __m256 vco = _mm256_set1_ps(co), vsi = _mm256_set1_ps(si);
    const __m256 sign = _mm256_set1_ps(-0.0f);
    const __m256i vS = _mm256_set1_epi32(in.stride()), vh = _mm256_set1_epi32(h);
    static_assert(DescriptorGrid::kCount % 8 == 0, "whole vectors");
    for (int n = 0; n < DescriptorGrid::kCount; n += 8)
    {
        const __m256 u = _mm256_load_ps(g.u + n), v = _mm256_load_ps(g.v + n);
        const __m256 px = _mm256_add_ps(
            vkx, _mm256_mul_ps(vs, _mm256_sub_ps(_mm256_mul_ps(u, vco), _mm256_mul_ps(v, vsi))));
        const __m256 py = _mm256_add_ps(
            vky, _mm256_mul_ps(vs, _mm256_add_ps(_mm256_mul_ps(u, vsi), _mm256_mul_ps(v, vco))));
        const __m256i x = roundHalfAwayAvx2(px), y = roundHalfAwayAvx2(py);
        const __m256i row0 = _mm256_mullo_epi32(_mm256_sub_epi32(y, vh), vS);
        const __m256i rowc = _mm256_mullo_epi32(y, vS);
        const __m256i row1 = _mm256_mullo_epi32(_mm256_add_epi32(y, vh), vS);
        const __m256i x0 = _mm256_sub_epi32(x, vh), x1 = _mm256_add_epi32(x, vh);
        const __m256i r0x0 = gather(I, _mm256_add_epi32(row0, x0));
        const __m256i r0x = gather(I, _mm256_add_epi32(row0, x));
        const __m256i r0x1 = gather(I, _mm256_add_epi32(row0, x1));
        const __m256i rcx0 = gather(I, _mm256_add_epi32(rowc, x0));
        const __m256i rcx1 = gather(I, _mm256_add_epi32(rowc, x1));
        const __m256i r1x0 = gather(I, _mm256_add_epi32(row1, x0));
        const __m256i r1x = gather(I, _mm256_add_epi32(row1, x));
        const __m256i r1x1 = gather(I, _mm256_add_epi32(row1, x1));
        // The integers of haarUnchecked (wrap-around arithmetic).
        const __m256i mid_x = _mm256_sub_epi32(r1x, r0x);
        const __m256i irx = _mm256_add_epi32(
            _mm256_sub_epi32(_mm256_sub_epi32(r1x1, r0x1), _mm256_add_epi32(mid_x, mid_x)),
            _mm256_sub_epi32(r1x0, r0x0));
        const __m256i mid_y = _mm256_sub_epi32(rcx1, rcx0);
        const __m256i iry = _mm256_add_epi32(
            _mm256_sub_epi32(_mm256_sub_epi32(r1x1, r1x0), _mm256_add_epi32(mid_y, mid_y)),
            _mm256_sub_epi32(r0x1, r0x0));
        const __m256 rx = _mm256_cvtepi32_ps(irx), ry = _mm256_cvtepi32_ps(iry);
        const __m256 w = _mm256_load_ps(g.w + n);
        _mm256_storeu_ps(du + n, _mm256_mul_ps(w, _mm256_add_ps(_mm256_mul_ps(rx, vco),
                                                                _mm256_mul_ps(ry, vsi))));
        _mm256_storeu_ps(dv + n,
                         _mm256_mul_ps(w, _mm256_add_ps(_mm256_mul_ps(_mm256_xor_ps(rx, sign), vsi),
                                                        _mm256_mul_ps(ry, vco))));
    }
}
#endif

/// orientation and descriptorSamples compiled twice, for the baseline instruction set (inlined
/// into the dispatchers below) and for AVX2 (wider vectors for the angle and rounding loops);
/// the same operations without FMA give the same bits (Surf.Avx2AndBaselineKernelsGiveTheSameBits).
#if DEKF_SURF_HAVE_AVX2
__attribute__((target("avx2"))) float orientationAvx2(const Integral& in, const cv::KeyPoint& kp)
{
    return orientationImpl(in, kp);
}
__attribute__((target("avx2"))) void descriptorSamplesAvx2(const Integral& in,
                                                           const DescriptorGrid& g, float kx,
                                                           float ky, float s, int h, float co,
                                                           float si, float* du, float* dv)
{
    descriptorSamplesImpl(in, g, kx, ky, s, h, co, si, du, dv);
}
#endif

/// Dominant orientation in radians [0, 2 pi) with the kernel chosen by surf_detail::setSimd.
float orientation(const Integral& in, const cv::KeyPoint& kp)
{
#if DEKF_SURF_HAVE_AVX2
    if (simdChoice().load(std::memory_order_relaxed) != 0) return orientationAvx2(in, kp);
#endif
    return orientationImpl(in, kp);
}

void descriptorSamples(const Integral& in, const DescriptorGrid& g, float kx, float ky, float s,
                       int h, float co, float si, float* du, float* dv)
{
#if DEKF_SURF_HAVE_AVX2
    if (simdChoice().load(std::memory_order_relaxed) != 0)
        return descriptorSamplesAvx2(in, g, kx, ky, s, h, co, si, du, dv);
#endif
    descriptorSamplesImpl(in, g, kx, ky, s, h, co, si, du, dv);
}

/// Descriptor of one keypoint (Bay et al. 2008 sec. 4.2); `out` has 64 or 128 floats.
/// The samples' responses first (with AVX2 when every sample is inside the image), then their
/// sums per sub-region in sample order.
template <bool kExtended>
void describeT(const Integral& in, const cv::KeyPoint& kp, bool upright, float* out)
{
    const float s = 1.2f * kp.size / 9.0f;
    const int side = std::max(2, 2 * static_cast<int>(std::lround(s)));
    const int h = side / 2;
    float co = 1.0f, si = 0.0f;
    if (!upright)
    {
        const float a = kp.angle * kPi / 180.0f;
        co = std::cos(a);
        si = std::sin(a);
    }
    static const DescriptorGrid kGrid;
    alignas(32) float du[DescriptorGrid::kCount];
    alignas(32) float dv[DescriptorGrid::kCount];
#if DEKF_SURF_HAVE_AVX2
    // Farthest sample centre from the keypoint: 9.5 sqrt(2) s, plus 1 for the rounding.
    const float reach = 9.5f * 1.4142136f * s + 1.0f;
    const bool inside = kp.pt.x - reach >= static_cast<float>(h) &&
                        kp.pt.y - reach >= static_cast<float>(h) &&
                        kp.pt.x + reach <= static_cast<float>(in.w - h) &&
                        kp.pt.y + reach <= static_cast<float>(in.h - h);
    if (inside && simdChoice().load(std::memory_order_relaxed) != 0)
        descriptorSamplesInsideAvx2(in, kGrid, kp.pt.x, kp.pt.y, s, h, co, si, du, dv);
    else
#endif
        descriptorSamples(in, kGrid, kp.pt.x, kp.pt.y, s, h, co, si, du, dv);
    constexpr int dim = kExtended ? 128 : 64;
    std::fill(out, out + dim, 0.0f);
    for (int n = 0; n < DescriptorGrid::kCount; ++n)
    {
        float* d = out + kGrid.region[n] * (kExtended ? 8 : 4);
        if constexpr (!kExtended)
        {
            d[0] += du[n];
            d[1] += dv[n];
            d[2] += std::abs(du[n]);
            d[3] += std::abs(dv[n]);
        }
        else
        {
            // Sums of du split by the sign of dv, sums of dv split by the sign of du.
            if (dv[n] >= 0)
            {
                d[0] += du[n];
                d[1] += std::abs(du[n]);
            }
            else
            {
                d[2] += du[n];
                d[3] += std::abs(du[n]);
            }
            if (du[n] >= 0)
            {
                d[4] += dv[n];
                d[5] += std::abs(dv[n]);
            }
            else
            {
                d[6] += dv[n];
                d[7] += std::abs(dv[n]);
            }
        }
    }
    float norm2 = 0.0f;
    for (int i = 0; i < dim; ++i) norm2 += out[i] * out[i];
    if (norm2 > 0.0f)
    {
        const float inv = 1.0f / std::sqrt(norm2);
        for (int i = 0; i < dim; ++i) out[i] *= inv;
    }
}

void describe(const Integral& in, const cv::KeyPoint& kp, bool upright, bool extended, float* out)
{
    if (extended)
        describeT<true>(in, kp, upright, out);
    else
        describeT<false>(in, kp, upright, out);
}

void assignOrientations(const Integral& in, std::vector<cv::KeyPoint>& kps, bool only_missing)
{
    cv::parallel_for_(cv::Range(0, static_cast<int>(kps.size())),
                      [&](const cv::Range& r)
                      {
                          for (int i = r.start; i < r.end; ++i)
                          {
                              if (only_missing && kps[i].angle >= 0) continue;
                              kps[i].angle = orientation(in, kps[i]) * 180.0f / kPi;
                              if (kps[i].angle >= 360.0f) kps[i].angle -= 360.0f;
                          }
                      });
}

void describeAll(const Integral& in, std::vector<cv::KeyPoint>& kps, const SurfParams& p,
                 cv::OutputArray d)
{
    if (!p.upright) assignOrientations(in, kps, true);
    const int dim = p.extended ? 128 : 64;
    d.create(static_cast<int>(kps.size()), dim, CV_32F);
    if (kps.empty()) return;
    cv::Mat desc = d.getMat();
    cv::parallel_for_(cv::Range(0, static_cast<int>(kps.size())),
                      [&](const cv::Range& r)
                      {
                          for (int i = r.start; i < r.end; ++i)
                              describe(in, kps[i], p.upright, p.extended, desc.ptr<float>(i));
                      });
}

std::vector<cv::KeyPoint> detectKeypoints(const Integral& in, const SurfParams& p,
                                          const cv::Mat& mask)
{
    std::vector<cv::KeyPoint> kps = fastHessian(in, p);
    if (!mask.empty())
    {
        if (mask.type() != CV_8UC1 || mask.cols != in.w || mask.rows != in.h)
            CV_Error(cv::Error::StsBadArg,
                     "dekf::frontend::Surf: the mask must be 8UC1, image size");
        cv::KeyPointsFilter::runByPixelsMask(kps, mask);
    }
    if (p.max_keypoints > 0)
        surf_detail::retainBestSpread(kps, p.max_keypoints, cv::Size(in.w, in.h), p.spread_grid);
    if (!p.upright) assignOrientations(in, kps, false);
    return kps;
}
}  // namespace

namespace surf_detail
{
bool simdAvailable()
{
#if DEKF_SURF_HAVE_AVX2
    static const bool avx2 = __builtin_cpu_supports("avx2") != 0;
    return avx2;
#else
    return false;
#endif
}

bool setSimd(bool enabled)
{
    const bool use = enabled && simdAvailable();
    return simdChoice().exchange(use ? 1 : 0) != 0;
}

float fastAtan2Degrees(float y, float x)
{
    return atan2Degrees(y, x);
}

int roundHalfAwayFromZero(float v)
{
    return roundHalfAway(v);
}

int filterSize(int octave, int layer)
{
    return 3 * ((2 << octave) * (layer + 1) + 1);
}

cv::Mat toGrey8(const cv::Mat& image)
{
    if (image.empty()) return cv::Mat(0, 0, CV_8UC1);
    const int cn = image.channels();
    if (cn != 1 && cn != 3 && cn != 4)
        CV_Error(
            cv::Error::StsUnsupportedFormat,
            "dekf::frontend::Surf: images must have 1, 3 or 4 channels, got " + std::to_string(cn));
    cv::Mat grey;
    if (cn == 3)
        cv::cvtColor(image, grey, cv::COLOR_BGR2GRAY);
    else if (cn == 4)
        cv::cvtColor(image, grey, cv::COLOR_BGRA2GRAY);
    else
        grey = image;
    cv::Mat out;
    switch (grey.depth())
    {
        case CV_8U:
            out = grey.isContinuous() ? grey : grey.clone();
            break;
        case CV_16U:
            grey.convertTo(out, CV_8U, 1.0 / 257.0);
            break;
        case CV_32F:
            grey.convertTo(out, CV_8U, 255.0);
            break;
        default:
            CV_Error(cv::Error::StsUnsupportedFormat,
                     "dekf::frontend::Surf: unsupported image depth " +
                         cv::typeToString(image.type()) + " (use 8U, 16U or 32F in 0..1)");
    }
    return out;
}

cv::Mat integralU32(const cv::Mat& grey8)
{
    cv::Mat sum;
    integralU32(grey8, sum);
    return sum;
}

void integralU32(const cv::Mat& grey8, cv::Mat& sum)
{
    CV_Assert(grey8.type() == CV_8UC1);
    sum.create(grey8.rows + 1, grey8.cols + 1, CV_32S);
    auto* I = reinterpret_cast<uint32_t*>(sum.ptr<int32_t>(0));
    const int S = static_cast<int>(sum.step1());
    std::fill(I, I + S, 0u);
    for (int y = 0; y < grey8.rows; ++y)
    {
        const uint8_t* src = grey8.ptr<uint8_t>(y);
        uint32_t* prev = I + y * S;
        uint32_t* cur = I + (y + 1) * S;
        cur[0] = 0;
        uint32_t row = 0;
        for (int x = 0; x < grey8.cols; ++x)
        {
            row += src[x];
            cur[x + 1] = prev[x + 1] + row;  // wraps modulo 2^32 on huge images, by design
        }
    }
}

void retainBestSpread(std::vector<cv::KeyPoint>& kps, int n, cv::Size size, int grid)
{
    if (n <= 0 || static_cast<int>(kps.size()) <= n) return;
    std::sort(kps.begin(), kps.end(), betterKeypoint);
    grid = std::max(1, grid);
    const size_t cells = static_cast<size_t>(grid) * static_cast<size_t>(grid);
    const size_t quota = (static_cast<size_t>(n) + cells - 1) / cells;
    std::vector<size_t> count(cells, 0);
    std::vector<char> taken(kps.size(), 0);
    std::vector<cv::KeyPoint> out;
    out.reserve(static_cast<size_t>(n));
    const float cw = static_cast<float>(std::max(1, size.width)) / static_cast<float>(grid);
    const float ch = static_cast<float>(std::max(1, size.height)) / static_cast<float>(grid);
    for (size_t i = 0; i < kps.size() && out.size() < static_cast<size_t>(n); ++i)
    {
        const int cx = std::clamp(static_cast<int>(kps[i].pt.x / cw), 0, grid - 1);
        const int cy = std::clamp(static_cast<int>(kps[i].pt.y / ch), 0, grid - 1);
        size_t& c = count[static_cast<size_t>(cy * grid + cx)];
        if (c < quota)
        {
            ++c;
            taken[i] = 1;
            out.push_back(kps[i]);
        }
    }
    for (size_t i = 0; i < kps.size() && out.size() < static_cast<size_t>(n); ++i)
        if (!taken[i]) out.push_back(kps[i]);
    std::sort(out.begin(), out.end(), betterKeypoint);
    kps.swap(out);
}
}  // namespace surf_detail

// ---------------------------------------------------------------------------------------------

SurfParams SurfParams::load(const core::Config& cfg, const std::string& section)
{
    SurfParams p;
    DEKF_LOAD(cfg, section, p, hessian_threshold);
    DEKF_LOAD(cfg, section, p, octaves);
    DEKF_LOAD(cfg, section, p, layers);
    DEKF_LOAD(cfg, section, p, extended);
    DEKF_LOAD(cfg, section, p, upright);
    DEKF_LOAD(cfg, section, p, max_keypoints);
    DEKF_LOAD(cfg, section, p, spread_grid);
    DEKF_LOAD(cfg, section, p, initial_step);
    DEKF_LOAD(cfg, section, p, first_subsampled_octave);
    DEKF_LOAD(cfg, section, p, interpolation_moves);
    p.validate(cfg, section);
    return p;
}

void SurfParams::validate(const core::Config& cfg, const std::string& section) const
{
    core::checkNonNegative(cfg, section, "hessian_threshold", hessian_threshold);
    core::checkRange(cfg, section, "octaves", octaves, 1, 8);
    core::checkRange(cfg, section, "layers", layers, 1, 8);
    core::checkNonNegative(cfg, section, "max_keypoints", max_keypoints);
    core::checkRange(cfg, section, "spread_grid", spread_grid, 1, 64);
    core::checkRange(cfg, section, "initial_step", initial_step, 1, 2);
    core::checkRange(cfg, section, "first_subsampled_octave", first_subsampled_octave, 1, 8);
    core::checkRange(cfg, section, "interpolation_moves", interpolation_moves, 0, 4);
}

void SurfParams::validate() const
{
    auto bad = [](const std::string& key, double v, const std::string& rule) {
        throw std::invalid_argument("surf." + key + " = " + cv::format("%g", v) + " violates " +
                                    rule);
    };
    if (!(hessian_threshold >= 0)) bad("hessian_threshold", hessian_threshold, ">= 0");
    if (octaves < 1 || octaves > 8) bad("octaves", octaves, "1 <= octaves <= 8");
    if (layers < 1 || layers > 8) bad("layers", layers, "1 <= layers <= 8");
    if (max_keypoints < 0) bad("max_keypoints", max_keypoints, ">= 0");
    if (spread_grid < 1 || spread_grid > 64)
        bad("spread_grid", spread_grid, "1 <= spread_grid <= 64");
    if (initial_step < 1 || initial_step > 2)
        bad("initial_step", initial_step, "1 <= initial_step <= 2");
    if (first_subsampled_octave < 1 || first_subsampled_octave > 8)
        bad("first_subsampled_octave", first_subsampled_octave,
            "1 <= first_subsampled_octave <= 8");
    if (interpolation_moves < 0 || interpolation_moves > 4)
        bad("interpolation_moves", interpolation_moves, "0 <= interpolation_moves <= 4");
}

Surf::Surf(const SurfParams& params) : params_(params)
{
    params_.validate();
}

cv::Ptr<Surf> Surf::create(const SurfParams& params)
{
    return cv::makePtr<Surf>(params);
}

void Surf::detect(cv::InputArray image, std::vector<cv::KeyPoint>& keypoints, cv::InputArray mask)
{
    keypoints.clear();
    const Integral in = makeIntegral(image.getMat());
    if (in.w == 0 || in.h == 0) return;
    keypoints = detectKeypoints(in, params_, mask.getMat());
}

void Surf::compute(cv::InputArray image, std::vector<cv::KeyPoint>& keypoints,
                   cv::OutputArray descriptors)
{
    detectAndCompute(image, cv::noArray(), keypoints, descriptors, true);
}

void Surf::detectAndCompute(cv::InputArray image, cv::InputArray mask,
                            std::vector<cv::KeyPoint>& keypoints, cv::OutputArray descriptors,
                            bool useProvidedKeypoints)
{
    const Integral in = makeIntegral(image.getMat());
    if (!useProvidedKeypoints)
    {
        keypoints.clear();
        if (in.w > 0 && in.h > 0) keypoints = detectKeypoints(in, params_, mask.getMat());
    }
    if (!descriptors.needed()) return;
    if (in.w == 0 || in.h == 0)
    {
        descriptors.create(static_cast<int>(keypoints.size()), descriptorSize(), CV_32F);
        if (!keypoints.empty()) descriptors.getMat().setTo(0);
        return;
    }
    describeAll(in, keypoints, params_, descriptors);
}

}  // namespace dekf::frontend
