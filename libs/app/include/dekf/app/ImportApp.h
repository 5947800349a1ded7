#pragma once
/// \file ImportApp.h
/// `dekf-import tum DIR --out FILE.rawlog [--camera fr1|fr2|fr3 | --intrinsics
/// fx,fy,cx,cy[,k1,k2,p1,p2,k3]] [--depth-scale 5000] [--max-dt 0.02] [--skip-unpaired]`
///
/// Converts a TUM RGB-D benchmark folder (Sturm et al., IROS 2012: rgb.txt, depth.txt, the
/// images they list, groundtruth.txt when present) into an observation-only MRPT rawlog of
/// `CObservation3DRangeScan` (colour as external images in `<stem>_Images/`) and, with ground
/// truth, `<stem>.gt_camera.tum`: the colour camera's optical frame at each written frame.
/// Details in docs/apps.md ("dekf-import").

#include <array>
#include <optional>
#include <string>
#include <vector>

namespace dekf::app
{
/// Intrinsics of a TUM camera (pixels) and its lens distortion k1, k2, p1, p2, k3.
struct TumCamera
{
    std::string name;
    double fx = 0, fy = 0, cx = 0, cy = 0;
    std::array<double, 5> dist{};
};

/// The benchmark's published intrinsics for "fr1", "fr2", "fr3"; nullopt for other names.
std::optional<TumCamera> tumCamera(const std::string& name);
/// "fr1".."fr3" when a component of the folder path names it (`freiburg1`, `fr1`, ...).
std::optional<std::string> guessTumCamera(const std::string& dir);

/// One line of rgb.txt or depth.txt.
struct TumListEntry
{
    double t = 0;      ///< seconds
    std::string file;  ///< relative to the dataset folder
    size_t line = 0;   ///< 1-based line number in the list
};
/// Reads a TUM image list ("timestamp filename" per line, '#' comments); throws naming file,
/// line and content on a malformed line, and the file when it cannot be read.
std::vector<TumListEntry> readTumList(const std::string& path);

struct TumImportOptions
{
    std::string dir;         ///< the dataset folder
    std::string out_rawlog;  ///< FILE.rawlog
    std::string camera;      ///< fr1, fr2, fr3; empty: --intrinsics, else guessed from `dir`
    /// fx, fy, cx, cy and optionally k1, k2, p1, p2, k3 (then `camera` must be empty).
    std::vector<double> intrinsics;
    double depth_scale = 5000;  ///< depth PNG units per metre
    double max_dt_s = 0.02;     ///< rgb/depth association tolerance
    /// Skip colour or depth frames without a partner within max_dt_s (counted) instead of
    /// failing.
    bool skip_unpaired = false;
};

struct TumImportResult
{
    size_t frames = 0;          ///< observations written
    size_t unpaired_rgb = 0;    ///< colour frames skipped (skip_unpaired)
    size_t unpaired_depth = 0;  ///< depth frames skipped (skip_unpaired)
    bool ground_truth = false;  ///< groundtruth.txt present
    size_t gt_poses = 0;        ///< lines written to gt_camera.tum
    size_t gt_outside = 0;      ///< frames outside the ground truth's time range (left out)
    TumCamera camera;
    std::string gt_camera_tum;  ///< path written, empty without ground truth
    std::string images_dir;
};

/// The import; throws std::runtime_error naming file, line, key and value on bad input. Outputs
/// are written through temporaries and renames (images folder, rawlog, ground truth).
TumImportResult importTum(const TumImportOptions& o);

class ImportApp
{
   public:
    /// Returns the process exit code; prints errors to stderr.
    int main(int argc, const char* const* argv);
};
}  // namespace dekf::app
