#pragma once
/// \file LandmarkMap.h
/// The backend's map: the main filter, the landmark records and the state events, with the
/// transitions that move a landmark between the main filter, an individual filter and the
/// lost / parked places (method.md section 3; what a moved landmark becomes is the policy's).
/// Every phase of DynamicEkfBackend::process works on this map.

#include <dekf/backend/BackendParams.h>
#include <dekf/backend/EkfSlam.h>
#include <dekf/backend/GroundPlane.h>
#include <dekf/backend/LandmarkRecord.h>
#include <dekf/core/Stages.h>

#include <map>
#include <vector>

namespace dekf::backend
{
/// Association result of an observation that is neither used nor a new landmark (an
/// observation compatible with several landmarks, or one that lost its landmark to a closer
/// observation).
constexpr core::LandmarkId kAmbiguous = -2;

class LandmarkMap
{
   public:
    using Records = std::map<core::LandmarkId, LandmarkRecord>;
    /// First ID given to landmarks created from observations without one: far above the IDs
    /// simulators and datasets use, so that both kinds never collide.
    static constexpr core::LandmarkId kFirstInternalId = 1000000000;

    /// An empty map (main filter with landmarks of `model`) and the robot prior.
    void reset(core::ObservationModel model, const Vec3& x0, const Mat3& P0);
    /// The same with a 6-DoF pose (pose = se3; 3-D points only).
    void resetSe3(core::ObservationModel model, const Pose3& x0, const Mat6& P0);
    void setPolicy(Policy p) { policy_ = p; }

    core::ObservationModel model() const { return model_; }
    int dim() const { return dim_; }
    Policy policy() const { return policy_; }
    EkfSlam& filter() { return main_; }
    const EkfSlam& filter() const { return main_; }
    /// On the floor (ChangeDetection.h, onFloor), for a 3-D landmark at l with covariance P
    /// (empty: exact): planar, by its world z; se3, by its height above the estimated ground
    /// plane (never while none is known). 2-D landmarks never are.
    bool onFloor(const Eigen::VectorXd& l, const Eigen::MatrixXd& P, const BackendParams& p) const;
    /// se3: re-estimates the ground plane from the main filter's landmarks (GroundPlane.h).
    void updateGround(double gate2_1dof, uint64_t seed)
    {
        ground_.estimate(main_, gate2_1dof, seed);
    }
    const GroundPlane& ground() const { return ground_; }
    Records& records() { return records_; }
    const Records& records() const { return records_; }
    LandmarkRecord& at(core::LandmarkId id) { return records_.at(id); }
    const LandmarkRecord& at(core::LandmarkId id) const { return records_.at(id); }
    EkfSlam::Key newKey() { return next_key_++; }
    core::LandmarkId newInternalId() { return next_internal_id_++; }
    /// Landmarks with a filter (main filter, static and individual ones).
    size_t filterLandmarks() const;

    /// Records a state change (an event); a repeated Ingoing is an event too (moved again).
    void setState(LandmarkRecord& r, core::LandmarkState s, const core::Step& step);
    /// The event of a landmark created at this step (New -> New).
    void announceNew(LandmarkRecord& r, const core::Step& step);
    std::vector<core::StateEvent> takeEvents();

    /// Adds the landmark to the main filter from observation z, as a static landmark.
    void addToMain(LandmarkRecord& r, const core::LandmarkObservation& z, const core::Step& step);
    /// Marginalises it out of the main filter, keeping its last estimate (and, for a static
    /// landmark, its old place).
    void removeFromMain(LandmarkRecord& r);
    /// Starts (or restarts) r's individual filter at observation z: a consider landmark in the
    /// main filter (IndividualFilters.h).
    void startIndividual(LandmarkRecord& r, const core::LandmarkObservation& z,
                         const core::Step& step);
    /// r's individual filter becomes a static landmark of the main filter where it is now
    /// (dynamic_rejoin_observations): the consider mark is dropped, nothing else changes.
    void rejoin(LandmarkRecord& r, const core::Step& step);
    /// Ends r's individual filter, keeping its last estimate (last_p, last_P).
    void endIndividual(LandmarkRecord& r);
    /// A static landmark found moved (at z): what it becomes is the policy's.
    void declareIngoing(LandmarkRecord& r, const core::LandmarkObservation& z,
                        const core::Step& step);
    /// A landmark found missing from its place.
    void declareOutgoing(LandmarkRecord& r, const core::Step& step);
    /// A lost landmark observed again (at z): at its old place (within the gate `gate2` of its
    /// last estimate) it was missed, not moved, and is static again; elsewhere it moved.
    void declareRefound(LandmarkRecord& r, const core::LandmarkObservation& z,
                        const core::Step& step, double gate2);

    /// A fixed world point l (covariance P_l) seen from the current robot estimate through
    /// T_robot_sensor: the predicted sensor-frame point, and in S its covariance (robot, point,
    /// and R when R is 3 x 3).
    Vec3 pointPrediction(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                         const Eigen::MatrixXd& R, const mrpt::poses::CPose3D& T_robot_sensor,
                         Mat3& S) const;
    /// Point3D: observation `z` within the chi-square gate `gate2` of a frozen place (mean `l`,
    /// covariance `P_l`; robot and observation covariance added).
    bool withinFrozenGate(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                          const core::LandmarkObservation& z,
                          const mrpt::poses::CPose3D& T_robot_sensor, double gate2) const;

   private:
    Policy policy_ = Policy::Dynamic;
    core::ObservationModel model_ = core::ObservationModel::RangeBearing2D;
    int dim_ = 2;
    GroundPlane ground_;
    EkfSlam main_;
    Records records_;
    EkfSlam::Key next_key_ = 0;
    core::LandmarkId next_internal_id_ = kFirstInternalId;
    std::vector<core::StateEvent> events_;
};

}  // namespace dekf::backend
