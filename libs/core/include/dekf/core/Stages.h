#pragma once
/// \file Stages.h
/// The pipeline stage interfaces and their registries. Stage implementations live in
/// libs/frontend, libs/backend, libs/mapping or external plugins; they depend on this file only.

#include <dekf/core/Config.h>
#include <dekf/core/Registry.h>
#include <dekf/core/Types.h>
#include <mrpt/system/COutputLogger.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace dekf::core
{
/// Accumulated wall-clock seconds per named sub-stage (e.g. "ingest", "features").
using StageSeconds = std::map<std::string, double>;

/// A part of the input that could not be read (summary.json `first_bad_record`, `input_damage`).
struct InputDamage
{
    std::string file;
    size_t record = 0;         ///< 0-based index of the bad record
    uint64_t byte_offset = 0;  ///< of its first byte, in the uncompressed stream
    std::string what;          ///< the reader's message
    /// Reading went on at a later record (`bytes_skipped` later); false: the input ends here.
    bool resynchronised = false;
    uint64_t bytes_skipped = 0;
};

/// Reads a recorded log and turns it into Steps.
class Frontend : public mrpt::system::COutputLogger
{
   public:
    Frontend() : mrpt::system::COutputLogger("frontend") {}
    ~Frontend() override = default;
    /// Reads the parameters of `section`; throws ConfigError.
    virtual void configure(const Config& cfg, const std::string& section) = 0;
    /// Opens the input; throws with the path on failure.
    virtual void open(const std::string& path) = 0;
    /// Produces the next step; false at the end of the input. Throws naming file and record.
    virtual bool next(Step& step) = 0;
    /// Fraction of the input consumed so far (0..1), or a negative value when unknown.
    virtual double fractionRead() { return -1.0; }
    /// Time spent so far per sub-stage; empty when the frontend does not split its time.
    virtual StageSeconds stageSeconds() const { return {}; }
    /// Called before open(). Strict: a corrupt or truncated record throws (naming file and
    /// record). Not strict (the default of the shipped frontends): the reader goes on at the
    /// next readable record, or ends the input there, and reports it in inputDamage(). A
    /// frontend that cannot recover ignores this and always throws.
    virtual void setStrictInput(bool strict) { (void)strict; }
    /// What could not be read so far, in file order (empty: the input was read whole).
    virtual std::vector<InputDamage> inputDamage() const { return {}; }
    /// Named counts of input the frontend dropped without failing (summary.json
    /// `frontend_counters`), e.g. {"non_finite_points_dropped": 3}.
    virtual std::map<std::string, size_t> counters() const { return {}; }
};

/// Class of a landmark: part of the main filter, or tracked by its own filter.
enum class LandmarkClass
{
    Static,
    Dynamic
};

/// Landmark state of method.md section 3.
enum class LandmarkState
{
    New,
    Existing,
    Ingoing,
    Outgoing
};

const char* toString(LandmarkClass c);
const char* toString(LandmarkState s);

struct LandmarkEstimate
{
    LandmarkId id = kNoId;  ///< observation ID, or an internal one (>= 1e9) without IDs
    Eigen::Vector3d p_world = Eigen::Vector3d::Zero();  ///< z = 0 for planar landmarks
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    LandmarkClass cls = LandmarkClass::Static;
    LandmarkState state = LandmarkState::New;
    bool located = true;  ///< false for an outgoing landmark whose new place is unknown
    size_t observations = 0;
    size_t accepted = 0;  ///< observations accepted by a gate (the updates of its filter)
    /// Dynamic landmarks: the place it had while it was static (its old place).
    bool has_old_place = false;
    Eigen::Vector3d p_old = Eigen::Vector3d::Zero();
    size_t first_step = 0;      ///< step of the first observation
    size_t last_seen_step = 0;  ///< step of the latest associated observation
};

/// A change of landmark state, for events.csv and the detection metrics.
struct StateEvent
{
    mrpt::Clock::time_point stamp{};
    size_t step = 0;
    LandmarkId id = kNoId;
    LandmarkState from = LandmarkState::New;
    LandmarkState to = LandmarkState::New;
};

/// Robot pose estimate: planar, and under a 6-DoF backend (pose = se3) the full pose too.
struct RobotEstimate
{
    /// (x_m, y_m, theta_rad); for a 6-DoF pose its position in the plane and heading.
    Eigen::Vector3d x = Eigen::Vector3d::Zero();
    Eigen::Matrix3d P = Eigen::Matrix3d::Zero();
    /// The 6-DoF pose T_world_robot when the backend estimates one, with the covariance of
    /// its error (translation in the world, rotation vector on the right).
    bool full = false;
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    Eigen::Matrix<double, 6, 6> P6 = Eigen::Matrix<double, 6, 6>::Zero();
    /// Where "up" and the floor are in the world: planar, +z and z = 0; a 6-DoF backend gives
    /// the floor it found (height = up . p + floor_offset), or has_floor false and up its
    /// carrier's z axis.
    Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
    double floor_offset = 0;
    bool has_floor = true;
};

/// T_world_robot of an estimate: its full pose when it has one, else (x, y, 0, theta).
mrpt::poses::CPose3D worldRobotPose(const RobotEstimate& r);

/// Sizes and timing of the estimator, printed in the summary (method.md section 2).
struct BackendStats
{
    size_t static_landmarks = 0;
    size_t dynamic_landmarks = 0;
    size_t main_covariance_side = 0;         ///< N(l_s) Dim(l) + Dim(x)
    size_t individual_covariance_side = 0;   ///< Dim(l) + Dim(x), one per dynamic landmark
    size_t traditional_covariance_side = 0;  ///< N(l_s + l_d) Dim(l) + Dim(x)
    /// Rows of the covariance the main filter holds: the static part and the individual
    /// filters' landmarks, kept there as consider rows (backend IndividualFilters.h).
    size_t held_covariance_side = 0;
    /// Individual filters held (dynamic landmarks with a position; lost ones have none).
    size_t individual_filters = 0;
    size_t observations_used = 0;
    size_t observations_gated = 0;
    /// Consistent observations of anchors seen from a new view, held out of the update for
    /// want of other anchors in their step (backend anchor_quorum).
    size_t observations_held = 0;
    /// Observability-constrained Jacobians (backend jacobians): updates whose robot correction
    /// fell outside the prior's 99.9 % bound, after which the unobservable directions were
    /// taken again at the corrected estimate. Such a correction means the filter took in
    /// observations its model does not explain (a moved landmark).
    size_t linearisation_resets = 0;
    /// Cumulative counts for the per-step diagnostics (steps.csv): observations received,
    /// observations associated with a known landmark, landmarks created.
    size_t observations_seen = 0;
    size_t observations_matched = 0;
    size_t landmarks_created = 0;
    /// Landmarks removed by pruning (weak) and by eviction (map bound), cumulative.
    size_t landmarks_pruned = 0;
    size_t landmarks_evicted = 0;
    /// pose = se3: steps predicted by the constant-velocity prior (no motion came with them),
    /// and steps with planar odometry only (lifted to 6-DoF).
    size_t motion_prior_steps = 0;
    size_t motion_planar_steps = 0;
    /// The backend estimates a 6-DoF pose (pose = se3).
    bool full_pose = false;
};

/// The estimator.
class Backend : public mrpt::system::COutputLogger
{
   public:
    Backend() : mrpt::system::COutputLogger("backend") {}
    ~Backend() override = default;
    virtual void configure(const Config& cfg, const std::string& section) = 0;
    virtual void process(const Step& step) = 0;
    virtual RobotEstimate robot() const = 0;
    virtual std::vector<LandmarkEstimate> landmarks() const = 0;
    /// The landmarks of one class only (the same estimates as landmarks() gives them). A
    /// backend with many landmarks overrides it to skip the others before copying them.
    virtual std::vector<LandmarkEstimate> landmarksOfClass(LandmarkClass cls) const
    {
        std::vector<LandmarkEstimate> out;
        for (auto& l : landmarks())
            if (l.cls == cls) out.push_back(std::move(l));
        return out;
    }
    /// Events since the last call.
    virtual std::vector<StateEvent> takeEvents() = 0;
    virtual BackendStats stats() const = 0;
    /// Short name of the landmark policy in use (summary.json "policy").
    virtual std::string policy() const = 0;
    /// For the last processed step: the landmark each observation was associated with (same
    /// order as Step::observations), kNoId for an observation that was not used. Empty when
    /// the backend does not report it.
    virtual std::vector<LandmarkId> associations() const { return {}; }
    /// Time spent so far per sub-stage (e.g. "association", "filter").
    virtual StageSeconds stageSeconds() const { return {}; }
};

/// Points of a map product, for evaluation and rendering (world frame).
struct MapPoints
{
    std::vector<Eigen::Vector3f> xyz;
    std::vector<std::array<uint8_t, 3>> bgr;  ///< same length as xyz, or empty
};

/// Builds map products from the steps and the backend estimate, and writes them.
class Mapping : public mrpt::system::COutputLogger
{
   public:
    Mapping() : mrpt::system::COutputLogger("mapping") {}
    ~Mapping() override = default;
    virtual void configure(const Config& cfg, const std::string& section) = 0;
    virtual void update(const Step& step, const Backend& backend) = 0;
    /// Writes the products into `out_dir`; returns the names of the files written.
    virtual std::vector<std::string> write(const std::string& out_dir) = 0;
    /// The static map's points after write() (empty for mappings without a dense map).
    virtual MapPoints staticPoints() const { return {}; }
    /// Time spent so far per sub-stage (e.g. "integration", "export").
    virtual StageSeconds stageSeconds() const { return {}; }
    /// Named counts of the mapping's work (summary.json `mapping_counters`), e.g.
    /// {"keyframes": 120}; "keyframes" is what the worker's time per keyframe divides by.
    virtual std::map<std::string, size_t> counters() const { return {}; }
};

Registry<Frontend>& frontendRegistry();
Registry<Backend>& backendRegistry();
Registry<Mapping>& mappingRegistry();

}  // namespace dekf::core
