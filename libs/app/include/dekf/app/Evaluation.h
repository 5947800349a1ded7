#pragma once
/// \file Evaluation.h
/// Accuracy, consistency and change-detection metrics of a run against ground truth
/// (method.md section 8).

#include <dekf/core/Config.h>
#include <dekf/core/GroundTruth.h>
#include <dekf/core/Stages.h>

#include <Eigen/Cholesky>

#include <limits>
#include <optional>
#include <set>
#include <vector>

namespace dekf::app
{
/// NEES e' C^-1 e of a point's error against its covariance, or nullopt when C is not positive
/// definite (an LDLT pivot <= 0): such a point cannot be judged.
template <class Vec, class Mat>
std::optional<double> pointNees(const Vec& e, const Mat& C)
{
    const Eigen::LDLT<typename Mat::PlainObject> ldlt(C);
    if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().array() > 0).all()) return std::nullopt;
    return e.dot(ldlt.solve(e));
}

/// What the evaluator keeps of each processed step.
struct StepRecord
{
    double t = 0;
    size_t index = 0;
    bool sensed = true;
    std::vector<core::LandmarkId> observed;  ///< IDs carried by the observations
    core::ObservationModel model = core::ObservationModel::RangeBearing2D;
    core::SensorFieldOfView fov;
    mrpt::poses::CPose3D T_robot_sensor;
    core::RobotEstimate robot;  ///< estimate after the step
};

/// What the evaluator keeps of `step`, with the estimate after it.
StepRecord makeStepRecord(const core::Step& step, const core::RobotEstimate& robot);

struct EvaluationParams
{
    /// Outgoing recall counts a moved landmark when its old place was in the true view for at
    /// least this many consecutive steps before the landmark was seen again.
    int outgoing_min_visible_steps = 5;
    /// Margins inside the sensor limits for that ground-truth visibility.
    double visible_range_margin_m = 1.0;
    double visible_angle_margin_deg = 2.0;
    /// Maximum time difference when matching estimate and ground-truth poses.
    double max_time_difference_s = 1e-3;

    // RGB-D ground truth (dekf::app::RgbdEvaluator; definitions in docs/apps.md).
    /// A change is expected to be detected when it could be seen in at least this many frames
    /// after it (outgoing: old place in view; ingoing: object seen at its new place).
    int rgbd_min_visible_frames = 5;
    /// Old place "in view": its box centre projects inside the image shrunk by this margin...
    double rgbd_view_margin_px = 10.0;
    /// ... at a depth (optical z) within [rgbd_min_view_depth_m, rgbd_max_view_depth_m].
    double rgbd_min_view_depth_m = 0.4;
    double rgbd_max_view_depth_m = 4.0;
    /// Object "seen at its new place": its label covers at least this share of the label image.
    double rgbd_min_label_share = 0.01;
    /// Ingoing is expected only for a moved object with at least rgbd_min_reobservable_landmarks
    /// of its mapped landmarks re-observable at the new place (MoveVisibility): a landmark
    /// seen from the far side, or only at grazing angles, cannot be recognised by appearance.
    int rgbd_min_reobservable_landmarks = 3;
    double rgbd_reidentify_angle_deg = 35.0;
    /// Static landmarks with fewer observations on their surface are not evaluated.
    int rgbd_landmark_min_observations = 2;
    /// Map contamination: a moved object's volume is grown by this margin...
    double contamination_margin_m = 0.01;
    /// ... and its bottom band z < base_z + this is ignored (the floor under a moved box), as
    /// are (with the scene) points this near a wall, the floor or the ceiling.
    double contamination_floor_band_m = 0.02;
    /// RGB-D: an ingoing event is correct only when the landmark's final estimate lies within
    /// this margin of its object's true box at the new place.
    double ingoing_place_margin_m = 0.10;

    void load(const core::Config& cfg, const std::string& section);
};

struct DetectionCounts
{
    size_t correct = 0, wrong = 0, expected = 0, found = 0;
    double precision() const;  ///< NaN without detections
    double recall() const;     ///< NaN without expected detections
};

/// Change detection per object, one kind (ingoing or outgoing); definitions in docs/apps.md.
struct ObjectDetectionCounts
{
    /// Changes (rows of gt_moves.csv; moves and removals for outgoing, moves for ingoing) with at
    /// least max(1, rgbd_min_reobservable_landmarks) eligible landmarks (RGB-D evaluation,
    /// MoveVisibility in RgbdEvaluation.h).
    size_t expected = 0;
    /// ... of them found: more than half of the eligible landmarks got a correct event of the
    /// kind in the change's window [change frame, the object's next change).
    size_t found = 0;
    /// Declared groups: changes found by the rule above (expected or not), plus surfaces
    /// (objects, walls, floor, ceiling) on which more than half of the re-observed landmarks
    /// got a wrong event of the kind.
    size_t declared = 0;
    size_t declared_wrong = 0;  ///< ... of them by wrong events
    double precision() const;   ///< (declared - declared_wrong) / declared; NaN when none
    double recall() const;      ///< found / expected; NaN when none expected
};

struct Evaluation
{
    size_t matched_steps = 0;
    double robot_error_mean_m = 0;  ///< unaligned, mean over steps
    double robot_error_max_m = 0;
    double ate_rmse_m = 0;
    double rpe_trans_m = 0;
    double nees_mean = 0;  ///< robot pose NEES (pose dimension), mean over steps with P > 0
    size_t nees_steps = 0;
    /// The NEES of the pose's position block alone (2 dof planar, 3 dof se3) and of its
    /// rotation block alone (1 dof planar heading, 3 dof se3 rotation vector), each against its
    /// own marginal covariance, mean over the same steps: which part is overconfident.
    double nees_position_mean = std::numeric_limits<double>::quiet_NaN();
    double nees_rotation_mean = std::numeric_limits<double>::quiet_NaN();
    double landmark_error_mean_m = 0;  ///< estimated static landmarks vs truth at the end
    size_t landmarks_evaluated = 0;
    double landmark_error_unmoved_mean_m = 0;  ///< static landmarks that never moved
    size_t moved_landmarks = 0;
    /// Dynamic landmarks located at the end (individual filters), against their true place
    /// then: mean error, and NEES over the landmark's dimension (its sum and count, for means
    /// over runs; NaN mean when none).
    size_t dynamic_evaluated = 0;
    double dynamic_error_mean_m = std::numeric_limits<double>::quiet_NaN();
    double dynamic_nees_sum = 0;
    double dynamic_nees_mean = std::numeric_limits<double>::quiet_NaN();
    DetectionCounts ingoing, outgoing;
    std::vector<double> robot_error_per_step;    ///< NaN where unmatched
    std::vector<double> nees_per_step;           ///< NaN where P not positive definite or unmatched
    std::vector<double> nees_position_per_step;  ///< as nees_per_step, position block only
    std::vector<double> nees_rotation_per_step;  ///< as nees_per_step, rotation block only
};

Evaluation evaluate(const std::vector<StepRecord>& steps,
                    const std::vector<core::LandmarkEstimate>& landmarks,
                    const std::vector<core::StateEvent>& events, const core::GroundTruth& gt,
                    const EvaluationParams& p);

}  // namespace dekf::app
