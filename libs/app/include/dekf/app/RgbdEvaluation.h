#pragma once
/// \file RgbdEvaluation.h
/// Evaluation of an RGB-D run against the ground truth written by the RGB-D simulator beside
/// the rawlog (docs/simulation_rgbd.md; definitions in docs/apps.md): landmark truth by ray
/// casting the true scene, change detection per moved object, and map contamination.
///
/// Robot metrics (ATE, RPE, unaligned error, NEES) come from dekf::app::evaluate() with the
/// RGB-D robot path (<stem>.gt.tum) as core::GroundTruth; this file adds what needs the scene.

#include <dekf/app/Evaluation.h>
#include <dekf/core/Stages.h>
#include <dekf/simulation/rgbd/RgbdGroundTruth.h>
#include <dekf/simulation/rgbd/RgbdScene.h>

#include <Eigen/Geometry>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

namespace dekf::app
{
/// Planar transform from the estimate's frame to the ground-truth world, anchored at the first
/// matched pose: the RGB-D pipeline starts its map at the origin, the simulator's world has
/// the robot elsewhere. Identity when the estimate starts at the true pose.
struct FrameAnchor
{
    /// Planar estimates: a rotation about z by `yaw_rad` and t.z() = 0. 6-DoF estimates
    /// (`full`): the whole rigid transform of the first pose, `yaw_rad` its heading.
    Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
    Eigen::Vector3d t = Eigen::Vector3d::Zero();
    double yaw_rad = 0;
    bool full = false;
    Eigen::Vector3d operator()(const Eigen::Vector3d& p) const { return R * p + t; }
    Eigen::Vector3d inverse(const Eigen::Vector3d& p) const { return R.transpose() * (p - t); }
};
/// The anchor of the first step matched (within `max_dt_s`) to a pose of `gt_robot`.
FrameAnchor firstPoseAnchor(const std::vector<StepRecord>& steps, const core::Trajectory& gt_robot,
                            double max_dt_s);
/// `steps` with their robot estimate (pose and covariance) expressed in the world by `a`.
std::vector<StepRecord> anchoredSteps(const std::vector<StepRecord>& steps, const FrameAnchor& a);

/// What the evaluator keeps per landmark (bounded: one running sum, not every observation).
struct LandmarkTruthTrack
{
    /// Label of the surface at the landmark's first associated observation (label::kFirstObject
    /// + i = object i; smaller ids are room surfaces).
    uint16_t label = 0;
    size_t first_frame = 0;  ///< ground-truth frame of the first associated observation
    /// Sum of the true points of the observations that hit `label`, in the frame of that
    /// surface: world for room surfaces, the object's own frame (footprint centre, base) for
    /// objects, so that a moved object carries its landmarks' truth with it.
    Eigen::Vector3d sum_local = Eigen::Vector3d::Zero();
    /// Sum of the squared norms of the same points: their spread (RMS distance from the mean)
    /// shows a landmark whose observations were different surface points (mis-association).
    double sum_sq_local = 0;
    size_t n_on_label = 0;  ///< observations whose true ray hit `label`
    /// RMS distance of the true points from their mean (0 with fewer than 2).
    double spread() const;
    size_t n_total = 0;  ///< observations associated with the landmark
    /// Sum of the unit vectors from the true point towards the camera, in the same frame as
    /// sum_local, over the observations on `label` (the directions it was seen from).
    Eigen::Vector3d sum_view_local = Eigen::Vector3d::Zero();
    /// Sum of the distances from the true camera to the true point over the same observations
    /// (the mean distance the landmark was seen from).
    double sum_distance_m = 0;
};

/// Consistency of a measured quantity against the covariance the pipeline gave it, over the
/// samples of one distance band: NEES mean and the RMS of the error and of the model's sigma.
struct ConsistencyBin
{
    double from_m = 0, to_m = 0;  ///< distance band [from_m, to_m)
    double limit_99 = 0;          ///< chi-square 99 % quantile of the samples' dimension
    size_t samples = 0;
    size_t over_99 = 0;       ///< samples whose NEES is above limit_99 (1 % if consistent)
    double nees_sum = 0;      ///< sum of e' C^-1 e
    double error_sq_sum = 0;  ///< sum of |e|^2, m^2
    double sigma_sq_sum = 0;  ///< sum of trace(C) (1 dof: C), m^2
    void add(double nees, double error_sq, double sigma_sq);
    double overShare() const;  ///< over_99 / samples (NaN without samples)
    double neesMean() const;
    double errorRms() const;
    double sigmaRms() const;
};
/// One band over every distance, for samples of dimension `dof`.
ConsistencyBin wholeRange(int dof);
/// The distance bands of the consistency figures for samples of dimension `dof`: below 1.5 m,
/// 1.5-2.5, 2.5-3.5, beyond 3.5.
std::vector<ConsistencyBin> distanceBins(int dof);

/// Per move (row of gt_moves.csv), frames after it in which the change could be seen.
struct MoveVisibility
{
    size_t old_place_frames = 0;  ///< old box centre projected inside the image and depth range
    size_t new_place_frames = 0;  ///< object's label on >= rgbd_min_label_share of the pixels
    /// Landmarks of the object mapped before the move that are re-observable at the new place
    /// in >= rgbd_min_visible_frames frames: in the image and depth range, not occluded, and
    /// seen within rgbd_reidentify_angle_deg of the mean direction they were mapped from.
    size_t reobservable_landmarks = 0;
    /// The landmarks counted in `reobservable_landmarks` that were alive in the backend's map
    /// just before the move (when recorded: RgbdEvaluator::noteAlive), for per-object ingoing.
    std::vector<core::LandmarkId> new_place_landmarks;
    /// Landmarks of the object mapped before the change (move or removal), alive in the
    /// backend's map just before it (when recorded), that would have been
    /// re-observed at the old place had the object stayed: their old true position is in the
    /// image and depth range, seen within rgbd_reidentify_angle_deg of the directions they were
    /// mapped from, and not occluded (the true ray hits nothing nearer than it) in
    /// >= rgbd_min_visible_frames frames before the object's next change (per-object outgoing).
    std::vector<core::LandmarkId> old_place_landmarks;
};

/// Change-detection figures of an RGB-D run.
struct RgbdDetection
{
    DetectionCounts ingoing, outgoing;
    size_t moved_objects = 0;    ///< moves/removals of objects with a landmark mapped before
    size_t moved_landmarks = 0;  ///< landmarks on an object first observed before its change
    size_t moved_landmarks_outgoing = 0;  ///< ... of them with a correct outgoing event
    size_t moved_landmarks_ingoing = 0;   ///< ... of them with a correct ingoing event
    /// Moves seen at the new place but with too few re-observable landmarks (no ingoing
    /// expected; MoveVisibility::reobservable_landmarks).
    size_t ingoing_not_reobservable = 0;
    /// Per object (docs/apps.md): a change is found when most of its eligible landmarks got a
    /// correct event.
    ObjectDetectionCounts ingoing_objects, outgoing_objects;
    /// Per change (same order as the moves): eligible landmarks and how many of them got a
    /// correct event in its window (summary.json rgbd_evaluation.changes).
    struct Change
    {
        size_t outgoing_eligible = 0, outgoing_with_event = 0;
        size_t ingoing_eligible = 0, ingoing_with_event = 0;
    };
    std::vector<Change> changes;
    /// Surfaces that never move or disappear (walls, floor, ceiling, objects without a move or
    /// removal) declared ingoing or outgoing (each counted once).
    size_t false_dynamic_objects = 0;
};

/// Change detection from the landmark tracks, the moves, their visibility (same order as
/// `moves`) and the backend's events; `step_frame[s]` is the ground-truth frame of step s
/// (SIZE_MAX when unmatched). Definitions in docs/apps.md:
///  - an outgoing event on L at step s is correct iff L's object was moved or removed at a
///    frame F <= frame(s) and L was first observed before F; ingoing likewise with "moved";
///  - precision = correct / events of that kind (every event counts);
///  - outgoing expected for a move/removal whose object had a landmark first observed before
///    F and whose old place was in view for >= min_visible_frames frames after F; found if one
///    of those landmarks got a correct outgoing event at a frame in [F, next change of the
///    object); ingoing likewise for moves with the object seen at its new place and at least
///    `min_reobservable` of its mapped landmarks re-observable there;
///  - with `ingoing_at_new_place` (landmark, move index), an ingoing event is correct only when
///    it also says the landmark's estimate lies at the object's new place (a wrong descriptor
///    match with a landmark of the moved object is not a detection);
///  - per object: a change is found when more than half of its eligible landmarks
///    (MoveVisibility::old_place_landmarks / new_place_landmarks) got a correct event of the
///    kind in its window; a surface label is falsely declared when more than half of its
///    re-observed landmarks (LandmarkTruthTrack::n_total >= 2, plus `reobserved_untracked` of
///    that label: re-observed landmarks whose tracks were dropped) got a wrong event of the kind.
RgbdDetection evaluateRgbdDetections(
    const std::map<core::LandmarkId, LandmarkTruthTrack>& tracks,
    const std::vector<sim::GtMove>& moves, const std::vector<MoveVisibility>& visibility,
    const std::vector<core::StateEvent>& events, const std::vector<size_t>& step_frame,
    int min_visible_frames,
    const std::function<bool(core::LandmarkId, size_t)>& ingoing_at_new_place = {},
    int min_reobservable = 0, const std::map<uint16_t, size_t>& reobserved_untracked = {});

/// A changed object's true volume (at its old or at its new place).
struct ChangedVolume
{
    sim::GtObjectBox box;  ///< pose and size; `present` is ignored
    /// Optional finer test (the object's parts, for tables and shelves): a point inside the
    /// grown box counts only when this returns true. Empty: the box alone.
    std::function<bool(const Eigen::Vector3d&)> refine;
};

struct ContaminationCount
{
    size_t points = 0;
    size_t inside = 0;
    std::vector<size_t> per_volume;  ///< points counted for each volume (the first that holds it)
    double fraction() const;         ///< inside / points, NaN without points
};

/// Share of `points` inside any of `volumes`: inside the box grown by `margin_m`, and not in
/// the floor band z < base_z_m + floor_band_m of that box (the floor under a moved box is
/// static), and accepted by `refine` when set. Each point is counted once.
ContaminationCount countContamination(const std::vector<Eigen::Vector3f>& points,
                                      const std::vector<ChangedVolume>& volumes, double margin_m,
                                      double floor_band_m);

/// Figures of an RGB-D evaluation (summary.json keys of the same names).
struct RgbdEvaluation
{
    bool has_scene = false;  ///< <stem>.gt_scene.ini found: landmark truth by ray casting
    double landmark_error_mean_m = std::numeric_limits<double>::quiet_NaN();
    double landmark_error_median_m = std::numeric_limits<double>::quiet_NaN();
    double landmark_error_unmoved_mean_m = std::numeric_limits<double>::quiet_NaN();
    size_t landmarks_evaluated = 0;
    size_t landmarks_few_observations = 0;  ///< static, located, < min observations on label
    size_t landmarks_on_removed = 0;        ///< static at the end but their object is gone
    double observations_off_label_share = std::numeric_limits<double>::quiet_NaN();
    /// Of the evaluated landmarks: median spread of their true points, and how many have a
    /// spread above 5 cm (their observations were not one surface point).
    double truth_spread_median_m = std::numeric_limits<double>::quiet_NaN();
    size_t landmarks_spread_over_5cm = 0;
    /// Static landmarks: NEES (3 dof) of the final estimates (anchored) of the evaluated
    /// landmarks on surfaces that never change, against their marginal covariance, over all of
    /// them and per band of the mean distance they were seen from. Does the filter's landmark
    /// covariance hold what it knows? (A few mis-associated landmarks dominate a mean: see
    /// over_99.)
    ConsistencyBin landmark_nees;
    std::vector<ConsistencyBin> landmark_nees_by_distance;
    /// Each associated observation's depth against the true depth along its pixel's ray
    /// (1 dof, variance from the observation's covariance), per band of the true depth: is a
    /// single view's depth noise what the frontend says?
    std::vector<ConsistencyBin> observation_depth_by_distance;
    /// Dynamic landmarks (their individual filters), judged right after each step that
    /// updated them (RgbdEvaluator::observeDynamic): NEES (3 dof) against the true point of
    /// the observation of that step, all of them and those whose observation hit an object
    /// that really moves or is removed; `dynamic_landmarks` distinct landmarks.
    ConsistencyBin dynamic_nees, dynamic_nees_on_changed;
    size_t dynamic_landmarks = 0;
    double dynamic_nees_median = std::numeric_limits<double>::quiet_NaN();  ///< over the updates
    RgbdDetection detection;
    ContaminationCount contamination;
    /// Contamination points per changed object and place, e.g. "table_old": 12.
    std::vector<std::pair<std::string, size_t>> contamination_by_place;
    /// Norm of the translation of the first-pose anchor (estimate frame -> world).
    double anchor_offset_m = 0;
};

/// Collects per-step truth during a run and evaluates at the end. One per run (not shared
/// between threads).
class RgbdEvaluator
{
   public:
    /// True when `<stem>.gt_objects.csv` is beside the rawlog (the RGB-D simulator's set).
    static bool present(const std::string& rawlog_path);

    /// Loads the ground truth (throws naming the file) and, when `<stem>.gt_scene.ini` exists,
    /// rebuilds the scene for ray casting.
    RgbdEvaluator(const std::string& rawlog_path, const EvaluationParams& p);
    ~RgbdEvaluator();

    const sim::RgbdGroundTruth& truth() const { return gt_; }
    bool hasScene() const { return scene_ != nullptr; }

    /// Records the truth of the observations of `step` that the backend associated with a
    /// landmark (`associations`: same order as step.observations, kNoId = unused).
    void observe(const core::Step& step, const std::vector<core::LandmarkId>& associations);
    /// True when `step` is the first step at or after a change (row of gt_moves.csv) whose
    /// map is not yet recorded: the caller then gives the backend's landmarks to noteAlive()
    /// before it processes the step.
    bool wantsAlive(const core::Step& step) const;
    /// Records `alive` (the backend's landmarks before `step`) for the changes at or before
    /// the step's frame: the per-object rule only looks at landmarks alive when their object
    /// changed (a landmark pruned or evicted before cannot get an event).
    void noteAlive(const core::Step& step, const std::vector<core::LandmarkEstimate>& alive);
    /// Records the estimates of the dynamic landmarks that `step` updated (class Dynamic,
    /// located, last seen at this step, `accepted` grown since the last call) from `landmarks`
    /// (the backend's, after the step), with
    /// the true point of their observation in `step` (call after observe() of the same step),
    /// for their NEES at finish(). At most kMaxDynamicSamples are kept.
    void observeDynamic(const core::Step& step,
                        const std::vector<core::LandmarkEstimate>& landmarks);
    static constexpr size_t kMaxDynamicSamples = 200000;
    /// Drops the tracks of landmarks not in `alive`, except those on objects that change
    /// (their events and landmark-level counts need them) and those with an ingoing or outgoing
    /// event in `events` (per-object precision needs their surface). Keeps memory bounded on
    /// long runs; the dropped re-observed landmarks are still counted per surface.
    void retain(const std::vector<core::LandmarkEstimate>& alive,
                const std::vector<core::StateEvent>& events = {});

    /// Evaluates the run.
    RgbdEvaluation finish(const std::vector<StepRecord>& steps,
                          const std::vector<core::LandmarkEstimate>& landmarks,
                          const std::vector<core::StateEvent>& events, const core::MapPoints& map);

    const std::map<core::LandmarkId, LandmarkTruthTrack>& tracks() const { return tracks_; }
    /// Writes `path` (CSV): per tracked landmark its surface label, first frame, observation
    /// counts and true position at the end (NaN without the scene or on a removed object).
    void writeTracks(const std::string& path) const;

   private:
    long frameOf(double t_s) const;
    void setSceneAt(double t_s);
    uint16_t labelFromImage(size_t frame, double u, double v);
    std::vector<MoveVisibility> visibility(size_t last_frame);
    /// Whether world point `pw` is in the true camera of `frame`: within the depth range and in
    /// the image shrunk by rgbd_view_margin_px (no occlusion test).
    bool inImage(const Eigen::Vector3d& pw, size_t frame) const;
    /// inImage, and seen from within the re-identification angle (cosine `cos_max`) of the mean
    /// direction `vw` it was mapped from.
    bool reidentifiable(const Eigen::Vector3d& pw, const Eigen::Vector3d& vw, double cos_max,
                        size_t frame) const;
    /// The label PNG of `frame` (cached), or null when there is none.
    const std::vector<uint16_t>* labelImage(size_t frame, int& w, int& h);

    std::string rawlog_;
    std::string dir_;
    EvaluationParams p_;
    sim::RgbdGroundTruth gt_;
    std::unique_ptr<sim::RgbdScene> scene_;
    sim::CameraParams scene_camera_;
    size_t scene_version_ = static_cast<size_t>(-1);
    /// Intrinsics of the observations (from the first step with an RGB-D frame, else the scene).
    sim::PinholeModel cam_;
    bool have_cam_ = false;
    std::vector<size_t> step_frame_;
    std::map<core::LandmarkId, LandmarkTruthTrack> tracks_;
    size_t obs_total_ = 0, obs_off_label_ = 0;
    std::vector<ConsistencyBin> obs_depth_ = distanceBins(1);
    struct DynamicSample
    {
        core::LandmarkId id = core::kNoId;
        bool on_changed_object = false;  ///< its observation hit an object that moves
        Eigen::Vector3d truth = Eigen::Vector3d::Zero();  ///< that observation's true point
        Eigen::Vector3d p = Eigen::Vector3d::Zero();
        Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    };
    std::vector<DynamicSample> dynamic_samples_;
    std::map<core::LandmarkId, size_t> dynamic_accepted_;  ///< LandmarkEstimate::accepted seen
    /// The true point and surface of each landmark's observation in the last observe() step.
    std::map<core::LandmarkId, std::pair<Eigen::Vector3d, uint16_t>> step_truth_;
    size_t step_truth_index_ = static_cast<size_t>(-1);
    std::vector<bool> object_changes_;  ///< per object index: some move/removal in the truth
    /// Per change: the backend's landmarks just before it (noteAlive), when recorded.
    std::vector<std::optional<std::set<core::LandmarkId>>> alive_at_change_;
    /// Per surface label: re-observed landmarks (n_total >= 2) whose tracks retain() dropped.
    std::map<uint16_t, size_t> reobserved_dropped_;
    // Label image cache (one frame).
    long label_frame_ = -1;
    std::vector<uint16_t> label_buf_;
    int label_w_ = 0, label_h_ = 0;
};

}  // namespace dekf::app
