#pragma once
/// \file LandmarkRecord.h
/// Everything the backend knows about one landmark: where it is held (main filter, individual
/// filter, parked, lost), its class and state, the evidence counters of the state analysis, and
/// its appearance (descriptor views).

#include <dekf/backend/BackendParams.h>
#include <dekf/backend/EkfSlam.h>
#include <dekf/core/Stages.h>
#include <dekf/core/Types.h>

#include <Eigen/Core>
#include <cstddef>
#include <vector>

namespace dekf::backend
{
/// Camera positions kept per landmark for the weak outgoing test (the views it was found
/// from): a bound on memory and on the linear search at each acceptance; the latest ones are
/// kept, those a pass through the same place repeats.
constexpr size_t kWeakViews = 16;

/// One landmark, by the observation's landmark ID.
struct LandmarkRecord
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
    /// Individual filter (policy dynamic): its landmark's key among the main filter's consider
    /// landmarks (IndividualFilters.h), -1 without one; the filter's state and covariance are
    /// the main filter's rows for that key.
    bool has_filter = false;
    EkfSlam::Key fkey = -1;
    int settle = 0;          ///< consecutive observations its individual filter accepted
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
    /// Sensor-to-landmark vector in world axes at its last accepted update
    /// (observation_decorrelation_m; MainUpdate.h).
    bool has_update_point = false;
    Eigen::Vector3d update_point = Eigen::Vector3d::Zero();
};

/// L2 distance of descriptor `d` to the nearest of the landmark's kept views (infinity when
/// none has its size); `index` receives that view's index.
double nearestViewDistance(const LandmarkRecord& r, const std::vector<float>& d,
                           size_t* index = nullptr);
/// Whether camera position `cam_w` is within `dist` of one the landmark was found from.
bool nearHitView(const LandmarkRecord& r, const Eigen::Vector3d& cam_w, double dist);
/// Learns descriptor `d` of an accepted observation: the nearest view's use count grows; a
/// descriptor farther than descriptor_new_view_distance from every view becomes a new view
/// (replacing the least used one but the creation view when descriptors_per_landmark are kept).
void learnDescriptor(LandmarkRecord& r, const std::vector<float>& d, const BackendParams& p);

}  // namespace dekf::backend
