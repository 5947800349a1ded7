#pragma once
/// \file EkfSlam.h
/// The main EKF over the robot pose and the landmarks it holds (method.md section 2, first
/// factor). The state layout is written once here:
///
///     x = [ x_robot (poseDim) | l_0 (dim) | l_1 (dim) | ... ]
///
/// The robot is the paper's planar pose (x, y, theta), or under PoseKind::Se3 the error state
/// of a 6-DoF pose (Se3Models.h): its rows of x are zero between calls, the pose itself is
/// robotPose(), and every update folds its correction into that pose (error-state reset).
///
/// Landmarks are addressed by a caller-chosen Key; landmarkOffset(slot) gives their rows.
/// Covariance updates are symmetrised after each step and checked for negative diagonals.
///
/// P lives in the top-left corner of a larger buffer (spare capacity, grown by half when full
/// and never shrunk), so adding landmarks writes only their new rows and columns and removing
/// them compacts in place: no n x n reallocation or copy per step. Internally only the lower
/// triangle is kept up to date (the update is a rank-m update of the lower triangle); P()
/// mirrors it into the upper one when asked and returns a view into the buffer, valid until
/// the next call that changes the filter.

#include <dekf/backend/Models.h>
#include <dekf/backend/Se3Models.h>
#include <dekf/core/Types.h>

#include <Eigen/Core>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <unordered_map>
#include <unordered_set>
#include <vector>

namespace dekf::backend
{
class NumericalError : public std::runtime_error
{
   public:
    using std::runtime_error::runtime_error;
};

class EkfSlam
{
   public:
    using Key = int64_t;

    /// Se3 needs 3-D point landmarks (landmark_dim 3).
    explicit EkfSlam(int landmark_dim = 2, PoseKind pose = PoseKind::Planar);

    /// Clears the map and sets the robot prior (planar).
    void reset(const Vec3& x0, const Mat3& P0);
    /// Clears the map and sets the robot prior (se3: P0 over the error state).
    void resetSe3(const Pose3& x0, const Mat6& P0);

    PoseKind poseKind() const { return pose_kind_; }

    /// Observability-constrained Jacobians (OC-EKF; Huang, Mourikis and Roumeliotis 2010),
    /// planar pose only. A planar SLAM problem cannot observe a translation of the world in x
    /// and y nor a rotation about z; the standard EKF, taking each Jacobian at the newest
    /// estimate, gains spurious information along those directions (most of all in heading)
    /// and becomes overconfident. On: the robot's motion Jacobian takes its heading column at
    /// the prior position (the one before the last update), each landmark keeps the point it
    /// defined the unobservable directions with when it was added, and an observation's
    /// Jacobian is the one closest (Frobenius) to the standard one that has those directions in
    /// its null space. Set before the first landmark (reset() keeps it).
    void setObservabilityConstrained(bool on);
    bool observabilityConstrained() const { return oc_; }
    /// OC-EKF: updates whose robot correction fell outside the prior's 99.9 % bound, after
    /// which the unobservable directions were taken again at the corrected estimate.
    size_t observabilityReanchors() const { return oc_reanchors_; }
    int poseDim() const { return pd_; }
    int landmarkDim() const { return dim_; }
    size_t numLandmarks() const { return keys_.size(); }
    Eigen::Index landmarkOffset(size_t slot) const
    {
        return pd_ + static_cast<Eigen::Index>(slot) * dim_;
    }
    Eigen::Index stateSize() const { return x_.size(); }

    /// Prediction with an odometry increment u and its covariance Q_u (robot frame; planar).
    void predictIncrement(const Vec3& u, const Mat3& Q_u);
    /// Prediction with a 6-DoF increment u = (d_t, d_phi) and the covariance of its error
    /// (Se3Models.h; se3).
    void predictIncrementSe3(const Vec6& u, const Mat6& Q_u);
    /// Prediction with wheel travel (eq. 8) and its covariance Q_w over (ds_r, ds_l).
    void predictWheels(double ds_r, double ds_l, double wheel_base_m, const Mat2& Q_w);

    bool has(Key k) const { return slot_.count(k) > 0; }
    size_t slotOf(Key k) const;
    const std::vector<Key>& keys() const { return keys_; }

    /// Adds a landmark through the inverse observation model, with its full cross covariance.
    void addLandmark(Key k, core::ObservationModel model, const Eigen::VectorXd& z,
                     const Eigen::MatrixXd& R, const mrpt::poses::CPose3D& T_robot_sensor);
    /// Several landmarks observed from the same pose, added at once (one reallocation of P).
    struct NewLandmark
    {
        Key key;
        Eigen::VectorXd z;
        Eigen::MatrixXd R;
    };
    void addLandmarks(const std::vector<NewLandmark>& lms, core::ObservationModel model,
                      const mrpt::poses::CPose3D& T_robot_sensor);
    /// Removes a landmark by marginalisation (its rows and columns are deleted).
    void removeLandmark(Key k);
    /// Removes several landmarks with one copy of the covariance (same result as removing
    /// them one at a time).
    void removeLandmarks(const std::vector<Key>& keys);

    /// Predicted observation of landmark k with Jacobians and innovation covariance S.
    struct Prediction
    {
        Key key = 0;
        Eigen::VectorXd z_hat;
        Eigen::MatrixXd H_x;  ///< d x poseDim()
        Eigen::MatrixXd H_l;  ///< d x dim
        Eigen::MatrixXd S;    ///< d x d, H P H^T + R
    };
    Prediction predict(Key k, core::ObservationModel model,
                       const mrpt::poses::CPose3D& T_robot_sensor, const Eigen::MatrixXd& R) const;

    /// Observation model from the current robot pose, in either kind: a landmark at l (in the
    /// filter or not) as the sensor sees it, H_x over the robot rows (d x poseDim()).
    Eigen::VectorXd observe(core::ObservationModel model, const Eigen::VectorXd& l,
                            const mrpt::poses::CPose3D& T_robot_sensor, Eigen::MatrixXd* H_x,
                            Eigen::MatrixXd* H_l) const;
    /// Inverse observation model from the current robot pose: the world point of z, G_x over
    /// the robot rows.
    Eigen::VectorXd observeInverse(core::ObservationModel model, const Eigen::VectorXd& z,
                                   const mrpt::poses::CPose3D& T_robot_sensor, Eigen::MatrixXd* G_x,
                                   Eigen::MatrixXd* G_z) const;

    /// One accepted observation for the joint update.
    struct Measurement
    {
        Prediction pred;
        Eigen::VectorXd nu;  ///< innovation z - z_hat
        Eigen::MatrixXd R;
    };
    /// Joint EKF update with all measurements of a step. Consider landmarks (below) are
    /// updated through their correlations like any other state.
    void update(const std::vector<Measurement>& ms);
    /// The same joint update, iterated (Gauss-Newton IEKF): the observations are linearised
    /// again at the updated state, up to `iterations` times in all, until the state changes
    /// by less than kIterationTolerance (m, rad) between two linearisations; the last
    /// linearisation gives the gain and the covariance. iterations = 1 is update(ms) (no copy
    /// of ms). Iterations that stop contracting (a step larger than the one before) fall
    /// back to update(ms). All measurements are of `model`, seen by the sensor at T_robot_sensor.
    void updateIterated(const std::vector<Measurement>& ms, core::ObservationModel model,
                        const mrpt::poses::CPose3D& T_robot_sensor, int iterations);
    static constexpr double kIterationTolerance = 1e-7;

    /// Consider landmarks (Schmidt): landmarks held in the state, with their full cross
    /// covariance, whose own observations update them alone (considerUpdate). The robot and
    /// the other landmarks carry their uncertainty into the update but never learn from it,
    /// so the rest of the filter is what it would be without them. The individual filters of
    /// dynamic landmarks are these (IndividualFilters.h).
    void setConsider(Key k, bool consider);
    bool isConsider(Key k) const { return consider_.count(k) > 0; }
    size_t numConsider() const { return consider_.size(); }
    /// Schmidt update of consider landmark k with its prediction p (from predict()) and
    /// innovation nu: x_l += K_l nu, P_l. -= K_l (H P), K_l the landmark rows of P H^T S^-1;
    /// every other row of x and P unchanged.
    void considerUpdate(Key k, const Prediction& p, const Eigen::VectorXd& nu);
    /// Cross covariance of the robot rows and landmark k, poseDim() x dim.
    Eigen::MatrixXd robotLandmarkCov(Key k) const;

    /// Planar pose (x, y, theta) and its covariance (planar only: std::logic_error under se3,
    /// whose pose is robotPose()).
    Vec3 robotMean() const
    {
        requirePlanar("robotMean");
        return x_.head<kPoseDim>();
    }
    Mat3 robotCov() const
    {
        requirePlanar("robotCov");
        return Pbuf_.topLeftCorner<kPoseDim, kPoseDim>().selfadjointView<Eigen::Lower>();
    }
    /// The robot pose in the world, in either kind (planar: z = 0, level).
    Pose3 robotPose() const;
    /// Covariance of the robot rows of x, poseDim() x poseDim() (se3: of the error state).
    Eigen::MatrixXd robotCovariance() const
    {
        return Pbuf_.topLeftCorner(pd_, pd_).selfadjointView<Eigen::Lower>();
    }
    /// Robot rows that are its position: 2 (planar x, y) or 3 (se3: the translation rows).
    int positionDim() const { return pose_kind_ == PoseKind::Planar ? 2 : 3; }
    /// Covariance of the robot's position, 3 x 3 (planar: x and y, the z row and column zero).
    Eigen::Matrix3d robotPositionCov() const
    {
        Eigen::Matrix3d P = Eigen::Matrix3d::Zero();
        const int n = positionDim();
        P.topLeftCorner(n, n) = Pbuf_.topLeftCorner(n, n).selfadjointView<Eigen::Lower>();
        return P;
    }
    Eigen::VectorXd landmarkMean(Key k) const;
    Eigen::MatrixXd landmarkCov(Key k) const;
    /// Landmark k's own covariance block grows by `variance` on its diagonal (process noise on
    /// the landmark alone: its cross covariances stay).
    void addLandmarkVariance(Key k, double variance);
    /// P(idx, idx) for state indices `idx` (any order, repeats allowed), read from the lower
    /// triangle. For a few landmarks' blocks in a large map: P() mirrors the whole n x n
    /// triangle after every update (at 2000 landmarks, 16 M entries per step).
    Eigen::MatrixXd covarianceOf(const std::vector<Eigen::Index>& idx) const;
    const Eigen::VectorXd& x() const { return x_; }
    using CovView = Eigen::Block<const Eigen::MatrixXd>;
    /// stateSize() x stateSize() covariance, exactly symmetric (a view, see the file comment).
    CovView P() const;
    /// Rows and columns held by the covariance buffer (>= stateSize()).
    Eigen::Index capacity() const { return Pbuf_.rows(); }

    /// Throws NumericalError naming the index and value on a non-finite state or a negative
    /// covariance diagonal.
    void checkHealth(const char* where) const;

   private:
    void requirePlanar(const char* what) const
    {
        if (pose_kind_ != PoseKind::Planar)
            throw std::logic_error(std::string("EkfSlam::") + what + ": planar pose only");
    }
    /// P H^T (n x m), the stacked innovations and S = H P H^T + R of the measurements ms
    /// (H sparse: robot and landmark columns); offs gets each measurement's landmark row.
    void stackMeasurements(const std::vector<Measurement>& ms, Eigen::MatrixXd& PHt,
                           Eigen::VectorXd& nu, Eigen::MatrixXd& S,
                           std::vector<Eigen::Index>& offs) const;
    /// p.S = H P H^T + R from the robot (N rows) and landmark blocks at `off`.
    template <int N>
    void innovationCovariance(Prediction& p, Eigen::Index off, const Eigen::MatrixXd& R) const;
    /// P_rr <- F P_rr F^T + Q and P_lr <- P_lr F^T for a robot block of N rows.
    template <int N>
    void propagateRobot(const Eigen::Matrix<double, N, N>& F_x,
                        const Eigen::Matrix<double, N, N>& Q);
    void predictRobot(const Vec3& x_new, Mat3 F_x, const Mat3& Q);
    /// OC-EKF: [H_x H_l] projected so that the unobservable directions at the robot's prior
    /// position and the landmark's anchor are in its null space.
    void constrainJacobians(Key k, Eigen::MatrixXd& H_x, Eigen::MatrixXd& H_l) const;
    /// OC-EKF: the unobservable directions taken at the current robot position and landmarks.
    void takeObservabilityPoints();
    /// A robot correction outside the 99.9 % bound of the robot's covariance as it is.
    bool outsideRobotPrior(const Vec3& dx_robot) const;
    /// Se3: folds the robot rows of x into pose_ and zeroes them (error-state reset).
    void foldSe3();
    Eigen::Block<Eigen::MatrixXd> Pw() { return Pbuf_.topLeftCorner(x_.size(), x_.size()); }
    /// Robot block and robot-landmark cross covariance, P(0:n, 0:poseDim), from the lower
    /// triangle.
    Eigen::MatrixXd robotColumns() const;
    /// P(0:n, off:off+dim) * A^T (A: d x dim) from the lower triangle.
    void landmarkColumnsTimes(Eigen::Index off, const Eigen::MatrixXd& A,
                              Eigen::Ref<Eigen::MatrixXd> out) const;
    /// Grows the buffer (keeping P) so that it holds n rows and columns.
    void reserveState(Eigen::Index n);
    /// Keeps the landmarks whose slot is not marked in `drop`, in order (in place).
    void compact(const std::vector<bool>& drop);

    PoseKind pose_kind_;
    int pd_;  ///< robot rows of the state
    int dim_;
    Pose3 pose_ = Pose3::Identity();  ///< se3: the pose the error state is about
    Eigen::VectorXd x_;
    /// capacity x capacity; P is its top-left stateSize() corner, lower triangle valid (the
    /// strict upper one too while upper_valid_).
    mutable Eigen::MatrixXd Pbuf_;
    mutable bool upper_valid_ = true;
    std::vector<Key> keys_;
    std::unordered_map<Key, size_t> slot_;
    std::unordered_set<Key> consider_;
    bool oc_ = false;
    /// OC-EKF: the robot position the unobservable directions are taken at (the prior), and
    /// each landmark's anchor point.
    Vec2 oc_robot_ = Vec2::Zero();
    std::unordered_map<Key, Vec2> oc_anchor_;
    size_t oc_reanchors_ = 0;
};

}  // namespace dekf::backend
