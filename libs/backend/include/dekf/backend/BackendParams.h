#pragma once
/// \file BackendParams.h
/// The `[backend]` keys (BackendParams), the policies and the association kinds of the Dynamic
/// EKF backend. The keys are a user contract: each member is read under its own name.

#include <dekf/backend/Visibility.h>
#include <dekf/core/Config.h>

#include <string>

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
    /// planar: the paper's robot (x, y, theta) on the floor; se3: a full 6-DoF pose for a
    /// hand-held or tilting camera (3-D point landmarks only; Se3Models.h).
    std::string pose = "planar";
    /// Linearisation of the main filter: current (the standard EKF: every Jacobian at the
    /// newest estimate) | observability_constrained (OC-EKF, planar pose only; see
    /// EkfSlam::setObservabilityConstrained): no information is gained along the world's
    /// unobservable translation and rotation, which keeps the heading from becoming
    /// overconfident (docs/backend.md, "Session 23").
    std::string jacobians = "current";
    /// se3, steps without a 6-DoF motion (visual odometry failed, or planar odometry only):
    /// constant velocity (the last 6-DoF motion per second), and a change of it with this
    /// standard deviation per second of the gap, on each translation and rotation axis. Planar
    /// odometry under se3 keeps its own covariance in the plane and takes these on z, roll and
    /// pitch. The defaults are a hand-held camera's: it can speed up by 0.5 m/s and turn by
    /// 30 deg/s within a second.
    double se3_prior_std_m_per_s = 0.5;
    double se3_prior_std_deg_per_s = 30;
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
    /// With relative_consistency, planar range-bearing: two observations are consistent only
    /// if, besides their distance, their direction agrees with the map's given the robot's
    /// heading and its variance (a drifted but consistent heading passes; a moved landmark
    /// whose distance agrees by chance seldom does).
    bool core_bearing_test = false;
    /// With relative_consistency: a miss counts only when an observation updated the main
    /// filter at most this many steps ago (0: at the same step), so that a pose that drifted
    /// without landmark support does not declare landmarks outgoing.
    int pose_confirmation_steps = 100;
    /// Steps without observation after which a dynamic landmark's filter is retired (0: never).
    int dynamic_retire_steps = 0;
    /// A dynamic landmark whose individual filter accepted this many consecutive observations
    /// (it stayed where it was put) rejoins the main filter as a static landmark at its new
    /// place, with the cross covariances its filter kept (IndividualFilters.h); 0: never (the
    /// paper).
    int dynamic_rejoin_observations = 0;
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
    /// Correlated re-observations: the error of a landmark's observation (the keypoint's
    /// position on its texture, the depth quantisation) stays nearly the same while the view of
    /// it barely changes, so two observations from almost the same place are not two
    /// independent ones. An accepted observation's noise is inflated by
    /// observation_decorrelation_m / d (at most kMaxDecorrelationInflation, never below 1),
    /// where d is how far the sensor has moved relative to the landmark since the landmark's
    /// last accepted update: the change of the sensor-to-landmark vector in world axes (metres;
    /// range-bearing in Cartesian form). A turn on the spot does not change it: the same point
    /// seen along the same ray brings the same error. The information per metre of viewpoint
    /// change is then bounded and does not grow with the frame rate.
    /// 0: off (each observation independent).
    double observation_decorrelation_m = 0.0;
    /// A keypoint's surface point wanders with the view: seen from elsewhere, the same
    /// landmark's keypoint sits on a slightly different point of its texture (scale, perspective
    /// on a slanted surface), so a landmark is a point only to within this standard deviation
    /// (metres). Before an accepted update, a landmark's covariance grows by
    /// landmark_view_wander_m^2 x min(1, d / observation_decorrelation_m), d the view change of
    /// observation_decorrelation_m since its last update (the whole amount when that is 0): an
    /// old, well-known landmark seen again from a new place does not pull the robot by more
    /// than its point can be trusted. The gate judges the observation against the grown
    /// covariance too (an observation the update would accept is not evidence of a move).
    /// 0: off.
    double landmark_view_wander_m = 0.0;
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
    /// Descriptor mode, experimental (off: docs/backend.md, "Moved-object search", measured):
    /// search the candidate pairs of the last ingoing_group_window_steps frames for an upright
    /// rigid move that carries at least ingoing_min_group map landmarks onto observations of
    /// similar appearance (MovedObjectSearch.h); a move explaining candidates of evidence_steps
    /// frames makes the landmarks it explains ingoing, whatever the association matched them to.
    bool moved_object_search = false;
    /// Descriptor mode, landmarks already declared outgoing (their old place was seen empty):
    /// found again elsewhere after this many agreeing matched observations (0: evidence_steps)
    /// and with refound_min_group - 1 rigid partners (0: ingoing_min_group). The outgoing
    /// verdict is evidence of its own, so the bar may be lower than for a static landmark.
    int refound_evidence_steps = 0;
    int refound_min_group = 0;
    double ingoing_group_extent_m = 1.5;
    double ingoing_group_tolerance_m = 0.05;
    int ingoing_group_window_steps = 10;
    /// Landmarks on the floor (world z = 0, the robot's ground plane) are room structure: never
    /// declared moved. On the floor: the height within its own chi-square gate (onFloor,
    /// ChangeDetection.h) and below this bound, which keeps a landmark of poorly known height
    /// from counting as floor far above it. 0: no floor test.
    double static_floor_band_m = 0.0;
    /// Linearisations of the main filter's joint update per step (iterated EKF, Gauss-Newton):
    /// 1 is the plain EKF update; more relinearise the observations at the updated robot pose
    /// and landmarks, which matters when one step corrects the pose by much more than its
    /// prior spread (a loop closure), where the first linearisation is far from the answer.
    /// The iterations stop early once the state changes by less than
    /// EkfSlam::kIterationTolerance.
    int update_iterations = 1;
    /// Lone closures (0: off). An anchor is a static landmark whose position is known better
    /// than the robot's: the trace of its position covariance below anchor_sigma_ratio^2 times
    /// the robot's. Seen again from a new view (a view change of at least
    /// observation_decorrelation_m since its last update), an anchor re-anchors the pose; an
    /// anchor whose point depends on the view (a keypoint that lands elsewhere on the surface
    /// from afar) then pulls the pose by its whole bias, and its gate, scaled by the robot's
    /// spread, lets that pass. Such an observation enters the update only in a step where at
    /// least this many anchors are accepted; otherwise it is held: the landmark counts as
    /// seen, not as updated, and its next view is still a new one (summary
    /// observations_held).
    int anchor_quorum = 0;
    double anchor_sigma_ratio = 0.5;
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

/// Chi-square thresholds of the innovation gate by observation dimension (1 to 3).
class InnovationGates
{
   public:
    void set(double probability);
    /// Squared Mahalanobis distance under which a `dim`-dimensional innovation passes.
    double operator[](int dim) const { return d2_[dim]; }

   private:
    double d2_[4] = {0, 0, 0, 0};
};

}  // namespace dekf::backend
