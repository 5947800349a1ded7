#pragma once
/// \file DynamicEkfBackend.h
/// Dynamic EKF SLAM (method.md sections 2 and 3): the main EKF over the robot and the static
/// landmarks, landmark state analysis (new / existing / ingoing / outgoing) and one individual
/// EKF per dynamic landmark. The paper's baselines are policies of the same code path.
///
/// Approximations (also in docs/backend.md):
///  - An individual filter's robot part is overwritten each step with the main filter's robot
///    mean and covariance, and its robot-landmark cross covariance is reset to zero. Its update
///    therefore only refines the landmark; the robot part of that update is discarded, so a
///    dynamic landmark never informs the robot pose or the static map.
///  - Removing a landmark from the main filter (when it turns dynamic) is marginalisation:
///    what its earlier observations told about the robot and the other landmarks is kept.
///  - The state analysis needs `evidence_steps` consecutive steps of the same evidence (a gate
///    failure for ingoing, an expected but missing observation for outgoing) before it acts.
///  - EKF SLAM is overconfident after long drift (Bailey et al. 2006): at a loop closure every
///    old landmark fails its individual gate. The relative-consistency core (pairwise landmark
///    distances, independent of the robot pose) keeps that from being read as landmarks moving.

#include <dekf/backend/EkfSlam.h>
#include <dekf/backend/Visibility.h>
#include <dekf/core/Stages.h>

#include <map>
#include <optional>
#include <set>
#include <string>
#include <vector>

namespace dekf::backend
{
/// What happens to a landmark found to have moved.
enum class Policy
{
    Dynamic,  ///< case 3: individual EKF per dynamic landmark (the proposed method)
    AsNew,    ///< case 1: the moved landmark is re-added to the main filter as a new landmark
    Ignore,   ///< case 2: dynamic landmarks are dropped
    Naive,    ///< plain EKF SLAM: no gate on known IDs, no change detection (the paper's 2-D case)
    Gated     ///< EKF SLAM as practitioners run it: the same association and chi-square gate on
              ///< every observation, map management, no landmark state analysis
};
const char* toString(Policy p);
Policy policyFromString(const std::string& s);

/// Data association for observations without landmark IDs.
enum class Association
{
    NearestNeighbour,
    Jcbb,
    Descriptor  ///< appearance descriptors, then the position gate (RGB-D, docs/backend.md)
};

struct BackendParams
{
    /// dynamic | as_new | ignore | naive | gated
    std::string policy = "dynamic";
    /// Association for observations without IDs: nn | jcbb | descriptor (IDs, when present,
    /// are used). Observations without ID that carry a descriptor are always associated by
    /// descriptor, whatever this key says.
    std::string association = "jcbb";
    /// Probability of the chi-square innovation gate (position test of a known landmark).
    double gate_probability = 0.999;
    /// Chi-square probability under which an unassociated observation is a new landmark.
    double new_landmark_probability = 0.9999;
    /// Consecutive steps of evidence before a landmark changes class.
    int evidence_steps = 3;
    /// Consecutive steps a landmark must be expected and missing before it is outgoing.
    int outgoing_evidence_steps = 5;
    /// Tell a drifted robot from a moved landmark by the landmarks' mutual consistency: the
    /// largest set of observations whose pairwise distances agree with the map (a test that does
    /// not depend on the robot pose) updates the filter; the others are evidence of a move.
    /// Without such a set, a gate failure counts only when another landmark confirms the pose,
    /// and misses (outgoing) count only at steps with an accepted observation.
    bool relative_consistency = true;
    /// With relative_consistency: a miss counts only when an observation updated the main
    /// filter at most this many steps ago (0: at the same step), so that a pose that drifted
    /// without landmark support does not declare landmarks outgoing.
    int pose_confirmation_steps = 100;
    /// Steps without observation after which a dynamic landmark's filter is retired (0: never).
    int dynamic_retire_steps = 0;
    /// Robot prior.
    double initial_x_m = 0, initial_y_m = 0, initial_theta_deg = 0;
    double initial_std_xy_m = 0, initial_std_theta_deg = 0;
    /// Expected-set visibility margins.
    VisibilityParams visibility;

    // --- Descriptor association and landmark management (RGB-D; all inactive at defaults for
    // observations without descriptors, so the 2-D behaviour is unchanged).
    /// Nearest landmark descriptor distance d1 must be < descriptor_ratio x d2 (second nearest
    /// distinct landmark).
    double descriptor_ratio = 0.8;
    /// Largest descriptor distance (L2) of a match; above it the observation is a new landmark.
    double descriptor_max_distance = 0.3;
    /// Descriptors kept per landmark (views); matching takes the minimum over them.
    int descriptors_per_landmark = 3;
    /// A matched descriptor farther than this from all kept ones is stored as a new view.
    double descriptor_new_view_distance = 0.1;
    /// Ingoing / re-found evidence counts only while the gate-failing observations agree with
    /// each other: world positions within this distance of the running mean, metres.
    double ingoing_agreement_m = 0.15;
    /// Descriptor association, guided stage: an observation whose world point lies within this
    /// distance of a located landmark (static or dynamic) whose descriptor is within
    /// descriptor_max_distance is that landmark's (the closest descriptor among those near);
    /// only the remaining observations are matched globally (ratio test), and only those can be
    /// evidence that a landmark moved. 0: global matching only.
    double guided_radius_m = 0.0;
    /// Descriptor mode: a landmark is declared moved (ingoing) only together with at least
    /// ingoing_min_group - 1 other moved landmarks of the same rigid body: their old places
    /// within ingoing_group_extent_m of each other and their mutual distance kept within
    /// ingoing_group_tolerance_m at the new places (evidence of the last
    /// ingoing_group_window_steps steps). 1: each landmark on its own.
    int ingoing_min_group = 1;
    /// Steps with an RGB-D frame: a gate failure is no move evidence while the landmark's old
    /// place is in view and its depth still shows the landmark's surface (a look-alike was
    /// matched, the landmark did not move).
    bool ingoing_old_place_check = false;
    /// Descriptor mode, landmarks already declared outgoing (their old place was seen empty):
    /// found again elsewhere after this many agreeing matched observations (0: evidence_steps)
    /// and with refound_min_group - 1 rigid partners (0: ingoing_min_group). The outgoing
    /// verdict is evidence of its own, so the bar may be lower than for a static landmark.
    int refound_evidence_steps = 0;
    int refound_min_group = 0;
    double ingoing_group_extent_m = 1.5;
    double ingoing_group_tolerance_m = 0.05;
    int ingoing_group_window_steps = 10;
    /// Landmarks whose height above the floor (world z = 0, the robot's ground plane) is below
    /// this are room structure: never declared moved. 0: off.
    double static_floor_band_m = 0.0;
    /// Cap on the observations used in the main-filter update per step (0: no cap); chosen
    /// spread over the image (grid cells) and by detector response.
    int max_updates_per_step = 0;
    /// Cap on the landmarks added per step (0: no cap); spread and response as above.
    int max_new_per_step = 0;
    /// Bound on the landmarks with a filter (main filter plus individual ones); when full, no
    /// new landmarks unless evict_when_full (0: no bound).
    int max_landmarks = 0;
    /// Descriptor mode: new landmarks are created only while fewer than this many observations
    /// of the step match a known landmark (and pass the gate), and only as many as are missing
    /// (within max_new_per_step): the map grows where the robot needs landmarks, not at the
    /// detector's rate. 0: off (every unmatched observation is a candidate).
    int target_matched_per_step = 0;
    /// With max_landmarks reached and landmarks needed: the static landmarks with the fewest
    /// accepted observations (then unseen for the longest; at least prune_window_steps) leave
    /// the main filter to make room. They stay in the map as parked points (position and
    /// covariance frozen): found again within the gate they re-enter the filter, and their
    /// places are still checked for outgoing evidence; forget_lost_steps forgets them.
    /// false: no new landmarks when full.
    bool evict_when_full = false;
    /// Steps with an RGB-D frame: a static landmark found (matched within the gate) in fewer
    /// than quality_min_ratio of the steps in which its place was in view with its surface
    /// still there, after quality_min_attempts such steps, is unreliable (an occlusion corner,
    /// a texture seen at a grazing angle) and leaves the main filter. 0: off.
    double quality_min_ratio = 0.0;
    /// Occlusion-aware expected set: a depth window with fewer valid pixels than this share
    /// gives no evidence (grazing surfaces lose their depth; the rest is background). 0: any.
    double depth_min_valid_fraction = 0.0;
    int quality_min_attempts = 10;
    /// Pruning: a static landmark accepted by the gate fewer than prune_min_observations times
    /// within prune_window_steps steps after its creation is removed (marginalised). 0: off.
    /// With descriptors, a landmark also needs that many accepted observations before a gate
    /// failure counts as ingoing evidence (a landmark created from a wrong match cannot move).
    int prune_min_observations = 0;
    int prune_window_steps = 20;
    /// Outgoing or retired landmarks without position are forgotten (descriptors dropped)
    /// after this many steps without observation (0: kept for ever).
    int forget_lost_steps = 0;
    /// Occlusion-aware expected set (steps with an RGB-D frame): pixel margin at the border.
    double image_margin_px = 10.0;
    /// Half size of the depth window around the landmark's pixel, pixels.
    int depth_window_px = 2;
    /// Depth agreement margin = depth_margin_sigma x sigma_depth (predicted) + depth_margin_m.
    double depth_margin_sigma = 3.0;
    double depth_margin_m = 0.05;
    /// Consecutive misses with the surface still there (depth agrees) that make a landmark
    /// outgoing (0: such weak misses never do; outgoing then needs the depth to be farther
    /// for outgoing_evidence_steps steps).
    int outgoing_weak_steps = 0;
    /// Weak misses count only for a landmark that was reliably found before the streak: at
    /// least quality_min_attempts steps that showed its place, found in at least this share of
    /// them (a poster taken off a wall leaves the wall's depth: only appearance tells). 0: any.
    double outgoing_weak_min_hit_ratio = 0.0;
    /// Weak misses count only from a camera position within this distance of one from which
    /// the landmark was found before (the same view: a miss there is not a viewpoint effect),
    /// metres. 0: from anywhere.
    double outgoing_weak_view_distance_m = 0.0;
    /// Weak misses count only when the image at the landmark's pixel no longer looks like it:
    /// the frontend's descriptor there (at the landmark's scale) is farther than
    /// descriptor_max_distance from all its views (a detector that did not fire is no
    /// evidence). Needs a frontend that describes points (RgbdFrame::describe: our SURF).
    bool outgoing_weak_appearance = false;

    void load(const core::Config& cfg, const std::string& section);
};

class DynamicEkfBackend : public core::Backend
{
   public:
    DynamicEkfBackend();

    void configure(const core::Config& cfg, const std::string& section) override;
    void setParams(const BackendParams& p);
    const BackendParams& params() const { return params_; }

    void process(const core::Step& step) override;
    core::RobotEstimate robot() const override;
    std::vector<core::LandmarkEstimate> landmarks() const override;
    std::vector<core::StateEvent> takeEvents() override;
    core::BackendStats stats() const override;
    std::string policy() const override { return toString(policy_); }
    std::vector<core::LandmarkId> associations() const override { return assoc_; }
    core::StageSeconds stageSeconds() const override;

    const EkfSlam& mainFilter() const { return main_; }
    /// Landmarks removed by pruning so far.
    size_t prunedLandmarks() const { return pruned_; }
    /// Landmarks removed to make room under max_landmarks (evict_when_full).
    size_t evictedLandmarks() const { return evicted_; }
    /// Individual filters (dynamic landmarks currently tracked).
    size_t individualFilters() const
    {
        size_t n = 0;
        for (const auto& [id, r] : records_) n += r.has_filter;
        return n;
    }

   private:
    /// Everything known about one landmark (by the observation's landmark ID).
    struct Record
    {
        core::LandmarkId id = core::kNoId;
        EkfSlam::Key key = -1;  ///< key in the main filter, -1 when not in it
        core::LandmarkClass cls = core::LandmarkClass::Static;
        core::LandmarkState state = core::LandmarkState::New;
        int mismatch = 0;  ///< consecutive steps observed outside the gate
        int miss = 0;      ///< consecutive steps expected but not observed
        size_t n_obs = 0;
        size_t last_seen = 0;
        bool ignored = false;  ///< policy ignore: no longer used
        bool lost = false;     ///< outgoing and not found again yet (no position)
        /// Individual filter (policy dynamic): state (robot | landmark) and covariance.
        bool has_filter = false;
        Eigen::VectorXd xf;
        Eigen::MatrixXd Pf;
        Eigen::VectorXd last_p;  ///< last known position
        Eigen::MatrixXd last_P;
        Eigen::MatrixXd last_R;  ///< last observation noise (for the expected-set test)
        size_t first_step = 0;
        bool has_old_place = false;  ///< position while static, when it turned dynamic
        Eigen::VectorXd p_old;
        /// Descriptor association: kept views (rows) and how often each one was the nearest.
        std::vector<std::vector<float>> desc;
        std::vector<int> desc_uses;
        int weak_miss = 0;           ///< consecutive misses with the depth agreeing (RGB-D)
        bool weak_reliable = false;  ///< reliably found when the weak-miss streak began
        /// Camera positions (world) it was found from, at least outgoing_weak_view_distance_m
        /// apart, the latest kWeakViews (outgoing_weak_view_distance_m > 0 only).
        std::vector<Eigen::Vector3d> hit_views;
        /// Keypoint size x depth of its last accepted observation (pixels x metres): its
        /// keypoint size at another depth, for the appearance test.
        double size_depth = 0;
        size_t n_acc = 0;  ///< observations accepted by a gate (pruning, confirmation)
        /// Match quality (RGB-D): steps in which it was expected with its surface in view
        /// (matched or not), and those in which an observation matched it within the gate.
        size_t attempts = 0, hits = 0;
        /// Evicted from the main filter by the map bound but kept as a fixed map point
        /// (last_p, last_P): re-enters the filter when found again within the gate, and its
        /// place is still checked for outgoing evidence.
        bool parked = false;
        Eigen::VectorXd ev_p;  ///< running mean of the gate-failing observations (world)
    };

    /// An observation of a landmark of the main filter, with its prediction.
    struct StaticObs
    {
        core::LandmarkId id;
        size_t obs;
        EkfSlam::Prediction pred;
        Eigen::VectorXd nu;
    };
    /// Indices (into `obs`) of the largest set of pairwise-consistent observations.
    std::vector<size_t> consistentCore(const core::Step& step,
                                       const std::vector<StaticObs>& obs) const;

    void initialise(const core::Step& step);
    void predict(const core::Motion& m);
    std::vector<core::LandmarkId> associateWithoutIds(const core::Step& step);
    void setState(Record& r, core::LandmarkState s, const core::Step& step);
    void declareIngoing(Record& r, const core::LandmarkObservation& z, const core::Step& step);
    void declareOutgoing(Record& r, const core::Step& step);
    /// Group test of ingoing evidence (ingoing_min_group): true when landmark `id`, seen at
    /// `p_new` with its old place `p_old`, has enough rigid partners among recent evidence.
    bool ingoingGroupConfirms(core::LandmarkId id, const Eigen::VectorXd& p_old,
                              const Eigen::VectorXd& p_new, size_t step, int min_group);
    struct PendingMove
    {
        Eigen::VectorXd p_old, p_new;
        size_t step = 0;
    };
    std::map<core::LandmarkId, PendingMove> pending_moves_;
    void addToMain(Record& r, const core::LandmarkObservation& z, const core::Step& step);
    void removeFromMain(Record& r);
    void initIndividual(Record& r, const core::LandmarkObservation& z, const core::Step& step);
    void syncIndividual(Record& r) const;
    /// Individual-filter prediction of the observation: z_hat, H = [H_x H_l], S.
    void predictIndividual(const Record& r, const core::Step& step, const Eigen::MatrixXd& R,
                           Eigen::VectorXd& z_hat, Eigen::MatrixXd& H, Eigen::MatrixXd& S) const;
    bool updateIndividual(Record& r, const core::LandmarkObservation& z, const core::Step& step);

    /// Descriptor association (docs/backend.md): landmark per observation, kNoId for a new
    /// one, -2 for an ambiguous one; `dist` gets the match distance.
    std::vector<core::LandmarkId> associateByDescriptor(const core::Step& step,
                                                        std::vector<double>& dist);
    /// Counts gate-failing evidence that agrees in world position with the earlier evidence;
    /// returns the count (restarts at 1 when the position disagrees).
    int agreeingEvidence(Record& r, const core::LandmarkObservation& z, const core::Step& step);
    void learnDescriptor(Record& r, const std::vector<float>& d, double dist);
    /// Indices (into `cand`, observation indices) chosen by response, spread over the image.
    std::vector<size_t> spreadSelect(const core::Step& step, const std::vector<size_t>& cand,
                                     size_t cap) const;
    /// A fixed world point l (covariance P_l) seen from the current robot estimate through
    /// T_robot_sensor: the predicted sensor-frame point, and in S its covariance (robot, point,
    /// and R when R is 3 x 3).
    Vec3 pointPrediction(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                         const Eigen::MatrixXd& R, const mrpt::poses::CPose3D& T_robot_sensor,
                         Mat3& S) const;
    /// Occlusion-aware expected-set test for RGB-D: -1 outside the view or the reliable range,
    /// 0 occluded or no depth (no evidence), 1 expected and the surface is still there (weak
    /// evidence), 2 expected and the depth around its pixel is farther (strong evidence).
    /// Point3D: observation `z` within the chi-square gate of a frozen place (mean `l`,
    /// covariance `P_l`; robot and observation covariance added).
    bool withinFrozenGate(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                          const core::LandmarkObservation& z,
                          const mrpt::poses::CPose3D& T_robot_sensor) const;
    /// L2 distance of descriptor `d` to the nearest of the landmark's kept views (infinity when
    /// none has its size); `index` receives that view's index.
    static double nearestViewDistance(const Record& r, const std::vector<float>& d,
                                      size_t* index = nullptr);
    /// Whether camera position `cam_w` is within `dist` of one the landmark was found from.
    static bool nearHitView(const Record& r, const Eigen::Vector3d& cam_w, double dist);
    /// Depth evidence at a landmark's predicted pixel: -1 not in view, 0 occluded or no depth,
    /// 1 its surface is there, 2 the surface around it is farther (gone), 3 farther but a
    /// quarter or more of the window still at its depth (an edge: gone or not, the depth cannot
    /// tell). `uvz`, when given, receives the predicted pixel and depth (evidence 0 to 3).
    int rgbdEvidence(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l, const Eigen::MatrixXd& R,
                     const core::Step& step, Vec3* uvz = nullptr) const;
    size_t filterLandmarks() const;
    /// Removes up to `count` static landmarks unseen for the longest time (evict_when_full);
    /// returns how many were removed.
    size_t evictForRoom(size_t count, const std::set<core::LandmarkId>& seen,
                        const core::Step& step);

    BackendParams params_;
    Policy policy_ = Policy::Dynamic;
    Association association_ = Association::Jcbb;
    double gate2_[4] = {0, 0, 0, 0};  ///< chi-square gate by dimension
    EkfSlam main_;
    bool initialised_ = false;
    core::ObservationModel model_ = core::ObservationModel::RangeBearing2D;
    int dim_ = 2;
    std::map<core::LandmarkId, Record> records_;
    EkfSlam::Key next_key_ = 0;
    core::LandmarkId next_internal_id_ = 1000000000;
    std::vector<core::StateEvent> events_;
    size_t last_confirmed_step_ = 0;
    bool has_confirmed_ = false;
    core::BackendStats stats_;
    std::vector<core::LandmarkId> assoc_;
    double t_assoc_s_ = 0, t_filter_s_ = 0;
    size_t pruned_ = 0;
    size_t evicted_ = 0;
};

}  // namespace dekf::backend
