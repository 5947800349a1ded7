#pragma once
/// \file VisibilityEvidence.h
/// The expected set Z^e_t and the evidence of absence (method.md section 3), one strategy per
/// kind of sensor data:
///  - FieldOfViewEvidence: a landmark predicted inside the sensor's range and field of view
///    (Visibility.h) and not observed is missed (range-bearing, and Point3D steps without a
///    depth image);
///  - DepthImageEvidence: occlusion-aware (docs/backend.md): the depth image at the landmark's
///    predicted pixel tells a missed detection (its surface is still there) from an absence (a
///    farther surface), with the appearance test of the weak misses.
/// DynamicEkfBackend picks the strategy from what the step carries (DepthImageEvidence::usable).

#include <dekf/backend/BackendParams.h>
#include <dekf/backend/LandmarkMap.h>

#include <set>
#include <vector>

namespace dekf::backend
{
class VisibilityEvidence
{
   public:
    virtual ~VisibilityEvidence() = default;
    void configure(const BackendParams& p) { p_ = p; }

    /// Called once a step, after the association and before the main-filter update (the robot
    /// estimate of the prediction).
    virtual void beginStep(const core::Step& step, const LandmarkMap& map) = 0;
    /// Landmark r (main filter) observed within its gate: confirmed (pruning, match quality).
    virtual void confirmed(LandmarkRecord& r) const = 0;
    /// Whether a place (mean `l`, covariance `P_l`, observation noise `R`) is in view and the
    /// step's data still shows a surface there (false when the step cannot tell): a landmark
    /// failing its gate whose old place does is still there (ingoing_old_place_check).
    virtual bool placeStillThere(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                                 const Eigen::MatrixXd& R, const core::Step& step,
                                 const LandmarkMap& map) const = 0;
    /// Outgoing analysis (after the update): the landmarks not observed at this step that were
    /// expected count a miss; enough of them declare the landmark outgoing. `analyse` false
    /// (gated): only the map-management bookkeeping.
    void outgoing(const core::Step& step, LandmarkMap& map, const std::set<core::LandmarkId>& seen,
                  bool analyse);

   protected:
    /// Parked landmarks (evicted by the map bound) are checked too.
    virtual bool checksParked() const = 0;
    /// The outgoing test of one landmark.
    virtual void judgeMissing(core::LandmarkId id, LandmarkRecord& r, const core::Step& step,
                              LandmarkMap& map, bool analyse) = 0;
    /// After all landmarks were judged.
    virtual void endOutgoing(const core::Step& /*step*/, LandmarkMap& /*map*/) {}

    BackendParams p_;
};

class FieldOfViewEvidence final : public VisibilityEvidence
{
   public:
    void beginStep(const core::Step&, const LandmarkMap&) override {}
    void confirmed(LandmarkRecord& r) const override { ++r.n_acc; }
    bool placeStillThere(const Eigen::VectorXd&, const Eigen::MatrixXd&, const Eigen::MatrixXd&,
                         const core::Step&, const LandmarkMap&) const override
    {
        return false;
    }

   protected:
    bool checksParked() const override { return false; }
    void judgeMissing(core::LandmarkId id, LandmarkRecord& r, const core::Step& step,
                      LandmarkMap& map, bool analyse) override;
};

class DepthImageEvidence final : public VisibilityEvidence
{
   public:
    /// The step has a depth image this strategy can read (Point3D observations).
    static bool usable(const core::Step& step, core::ObservationModel model);

    void beginStep(const core::Step& step, const LandmarkMap& map) override;
    void confirmed(LandmarkRecord& r) const override;
    bool placeStillThere(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                         const Eigen::MatrixXd& R, const core::Step& step,
                         const LandmarkMap& map) const override;
    /// Depth evidence at a landmark's predicted pixel: -1 not in view, 0 occluded or no depth,
    /// 1 its surface is there, 2 the surface around it is farther (gone), 3 farther but a
    /// quarter or more of the window still at its depth (an edge: gone or not, the depth cannot
    /// tell). `uvz`, when given, receives the predicted pixel and depth (evidence 0 to 3).
    int evidence(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l, const Eigen::MatrixXd& R,
                 const core::Step& step, const LandmarkMap& map, Vec3* uvz = nullptr) const;

   protected:
    bool checksParked() const override { return true; }
    void judgeMissing(core::LandmarkId id, LandmarkRecord& r, const core::Step& step,
                      LandmarkMap& map, bool analyse) override;
    void endOutgoing(const core::Step& step, LandmarkMap& map) override;

   private:
    /// A landmark whose miss the appearance test decides; `strong`: depth evidence 3 (farther
    /// but ambiguous), a strong miss when the image changed.
    struct Look
    {
        core::LandmarkId id;
        core::RgbdFrame::ImagePoint pt;
        bool strong;
    };
    /// Weak-miss view distance in effect (0: from anywhere) and the camera position (world) at
    /// the step's start.
    double view_d_ = 0;
    Eigen::Vector3d cam_w_ = Eigen::Vector3d::Zero();
    bool want_look_ = false, can_look_ = false;
    std::vector<Look> looks_;
};

}  // namespace dekf::backend
