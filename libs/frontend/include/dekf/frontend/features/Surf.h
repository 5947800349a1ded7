#pragma once
/// \file Surf.h
/// SURF (Speeded-Up Robust Features), written from the published algorithm: H. Bay, T.
/// Tuytelaars, L. Van Gool, "SURF: Speeded Up Robust Features", ECCV 2006, and H. Bay, A. Ess,
/// T. Tuytelaars, L. Van Gool, "Speeded-Up Robust Features (SURF)", CVIU 110(3), 2008.
///
/// Pipeline: integral image; Fast-Hessian determinant from box filters over octaves and layers
/// (filter sizes 9, 15, 21, 27 in octave 0, doubling the increment per octave); 3x3x3
/// non-maximum suppression with sub-pixel and sub-scale quadratic interpolation; orientation as
/// the longest sum of Haar responses in a sliding pi/3 window (1-degree steps); 4x4 sub-region
/// descriptor of (sum dx, sum dy, sum |dx|, sum |dy|) (64 values, or 128 when extended), unit
/// length.
///
/// Keypoints are filled as OpenCV's SURF does: `pt`, `size` = interpolated filter side L in
/// pixels (so the scale is s = 1.2 L / 9), `angle` in degrees [0, 360) in image coordinates
/// (0 for the upright variant), `response` = normalised Hessian determinant, `octave`,
/// `class_id` = sign of the Laplacian (+1 dark blob on bright background, -1 bright blob).

#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>

#include <string>
#include <vector>

namespace dekf::core
{
class Config;
}

namespace dekf::frontend
{
/// Parameters of our SURF; INI section `[surf]` by default, keys equal to the member names.
struct SurfParams
{
    /// Threshold on the normalised Hessian determinant (intensities 0..255); higher = fewer.
    double hessian_threshold = 400.0;
    /// Number of octaves (each doubles the filter size increment).
    int octaves = 4;
    /// Detection layers per octave (the octave holds layers + 2 filter responses).
    int layers = 2;
    /// 128-element descriptor (sums split by the sign of the other derivative) instead of 64.
    bool extended = false;
    /// Upright SURF (U-SURF): no orientation, faster, not rotation invariant.
    bool upright = false;
    /// Keep at most this many keypoints (best responses, spread over the image); 0 = all.
    int max_keypoints = 0;
    /// Cells per image side for the spreading of `max_keypoints` (1 = plain best-N).
    int spread_grid = 8;
    /// Sampling step of the first octave in pixels (1 or 2; the paper's implementation uses 2).
    int initial_step = 1;
    /// Octaves before this one are sampled at `initial_step`; from it on the step doubles per
    /// octave. 1 is the paper's (and OpenCV's) scheme, which keeps the 3x3 suppression window
    /// proportional to the filter; 2 keeps octave 1 at full resolution (the earlier default:
    /// several maxima per blob in low-contrast images, see docs/features.md).
    int first_subsampled_octave = 1;
    /// Sub-pixel interpolation: 0 = one quadratic fit, kept when its offset is within one
    /// sample in x, y and layer (as OpenCV contrib's SURF); n > 0 = an offset beyond half a
    /// sample moves the fit to that neighbour, at most n times, else the point is dropped.
    int interpolation_moves = 0;

    /// Reads every key of `section` (missing keys keep their defaults), then validate().
    static SurfParams load(const core::Config& cfg, const std::string& section = "surf");
    /// Throws core::ConfigError "section.key = value violates ..." on a bad value.
    void validate(const core::Config& cfg, const std::string& section = "surf") const;
    /// Checks without a Config (throws std::invalid_argument naming the member and value).
    void validate() const;
};

/// Our SURF as an OpenCV feature detector and descriptor extractor.
///
/// Thread safety: const after construction; detect/compute may run concurrently on different
/// images. Each calling thread keeps its integral image and response maps between calls (about
/// 40 bytes per pixel of the last image size) to avoid the page faults of fresh buffers. Internally
/// the response maps and descriptors are computed with cv::parallel_for_, so cv::setNumThreads()
/// controls the parallelism; the output is the same for any thread count.
class Surf : public cv::Feature2D
{
   public:
    explicit Surf(const SurfParams& params = SurfParams());
    static cv::Ptr<Surf> create(const SurfParams& params = SurfParams());

    /// Detects keypoints (with orientation unless upright). Accepts 8-bit, 16-bit (scaled by
    /// 1/257) or 32-bit float (0..1) images with 1, 3 (BGR) or 4 (BGRA) channels, any stride.
    /// Images smaller than the first filter give no keypoints. Other types throw cv::Exception.
    void detect(cv::InputArray image, std::vector<cv::KeyPoint>& keypoints,
                cv::InputArray mask = cv::noArray()) override;

    /// Describes the given keypoints (scale from `size`, orientation from `angle`; a negative
    /// angle is computed here). Keypoints are kept in order; none is removed.
    void compute(cv::InputArray image, std::vector<cv::KeyPoint>& keypoints,
                 cv::OutputArray descriptors) override;

    void detectAndCompute(cv::InputArray image, cv::InputArray mask,
                          std::vector<cv::KeyPoint>& keypoints, cv::OutputArray descriptors,
                          bool useProvidedKeypoints = false) override;

    int descriptorSize() const override { return params_.extended ? 128 : 64; }
    int descriptorType() const override { return CV_32F; }
    int defaultNorm() const override { return cv::NORM_L2; }
    bool empty() const override { return false; }
    cv::String getDefaultName() const override { return "dekf.Surf"; }

    const SurfParams& params() const { return params_; }

   private:
    SurfParams params_;
};

namespace surf_detail
{
/// Integral image of an 8-bit grey image, (h+1) x (w+1), uint32 with wrap-around arithmetic:
/// box sums are exact whenever the true sum fits in 31 bits, for any image size.
cv::Mat integralU32(const cv::Mat& grey8);
/// The same into `sum`, reusing its memory when the size matches.
void integralU32(const cv::Mat& grey8, cv::Mat& sum);
/// Converts any supported input to a contiguous 8-bit grey image (throws on unsupported type).
cv::Mat toGrey8(const cv::Mat& image);
/// True when this CPU runs the AVX2 kernel of the response maps (x86-64 with AVX2). Both kernels
/// give the same bits; the choice is made once, at the first call.
bool simdAvailable();
/// Uses the AVX2 kernel when `enabled` and available, else the baseline one, for every Surf
/// from now on (for tests and benchmarks: the default is the fastest available). Returns
/// whether AVX2 was in use before.
bool setSimd(bool enabled);
/// The angle of (x, y) in degrees, [0, 360), as SURF's orientation bins use it: the same floats as
/// cv::fastAtan2 (its polynomial), computed so that loops over samples vectorise.
float fastAtan2Degrees(float y, float x);
/// Nearest integer with halves away from zero (std::lround) for |v| < 2^31, as SURF rounds its
/// sample positions.
int roundHalfAwayFromZero(float v);
/// Filter side of layer `layer` (0 .. layers+1) in octave `octave`: 3 (2^(octave+1)(layer+1) + 1).
int filterSize(int octave, int layer);
/// Keeps the `n` best keypoints (by response), at most ceil(n / cells) per grid cell first.
void retainBestSpread(std::vector<cv::KeyPoint>& kps, int n, cv::Size image_size, int grid);
}  // namespace surf_detail

}  // namespace dekf::frontend
