#include <dekf/backend/ChangeDetection.h>
#include <dekf/backend/IndividualFilters.h>
#include <dekf/backend/LandmarkMap.h>
#include <dekf/backend/MainUpdate.h>

#include <Eigen/Cholesky>
#include <cmath>
#include <stdexcept>

namespace dekf::backend
{
using core::LandmarkClass;
using core::LandmarkState;

void LandmarkMap::reset(core::ObservationModel model, const Vec3& x0, const Mat3& P0)
{
    model_ = model;
    dim_ = landmarkDim(model_);
    main_ = EkfSlam(dim_);
    main_.reset(x0, P0);
}

void LandmarkMap::resetSe3(core::ObservationModel model, const Pose3& x0, const Mat6& P0)
{
    model_ = model;
    dim_ = landmarkDim(model_);
    if (model_ != core::ObservationModel::Point3D)
        throw std::invalid_argument("[backend] pose = se3 needs 3-D point observations (RGB-D)");
    main_ = EkfSlam(dim_, PoseKind::Se3);
    main_.resetSe3(x0, P0);
    ground_.reset();
}

bool LandmarkMap::onFloor(const Eigen::VectorXd& l, const Eigen::MatrixXd& P,
                          const BackendParams& p) const
{
    if (dim_ != 3 || l.size() != 3) return false;
    const bool has_P = P.rows() == 3 && P.cols() == 3;
    if (main_.poseKind() == PoseKind::Planar)
        return backend::onFloor(l[2], has_P ? P(2, 2) : 0.0, p);
    const auto [h, var] =
        ground_.height(l.head<3>(), has_P ? Eigen::Matrix3d(P) : Eigen::Matrix3d::Zero());
    return std::isfinite(h) && backend::onFloor(h, var, p);
}

size_t LandmarkMap::filterLandmarks() const
{
    return main_.numLandmarks();
}

void LandmarkMap::setState(LandmarkRecord& r, LandmarkState s, const core::Step& step)
{
    if (r.state == s && s != LandmarkState::Ingoing) return;
    core::StateEvent e;
    e.stamp = step.stamp;
    e.step = step.index;
    e.id = r.id;
    e.from = r.state;
    e.to = s;
    events_.push_back(e);
    r.state = s;
}

void LandmarkMap::announceNew(LandmarkRecord& r, const core::Step& step)
{
    core::StateEvent e;
    e.stamp = step.stamp;
    e.step = step.index;
    e.id = r.id;
    e.from = LandmarkState::New;
    e.to = LandmarkState::New;
    events_.push_back(e);
    r.state = LandmarkState::New;
}

std::vector<core::StateEvent> LandmarkMap::takeEvents()
{
    std::vector<core::StateEvent> e;
    e.swap(events_);
    return e;
}

void LandmarkMap::startIndividual(LandmarkRecord& r, const core::LandmarkObservation& z,
                                  const core::Step& step)
{
    if (r.fkey >= 0) main_.removeLandmark(r.fkey);
    r.fkey = next_key_++;
    main_.addLandmark(r.fkey, model_, z.z, z.R, step.T_robot_sensor);
    main_.setConsider(r.fkey, true);
    setUpdatePoint(r, *this, step, z.z);
    r.has_filter = true;
    r.lost = false;
}

void LandmarkMap::rejoin(LandmarkRecord& r, const core::Step& step)
{
    if (r.fkey < 0) throw std::logic_error("LandmarkMap::rejoin: no individual filter");
    // Its Schmidt updates never taught the robot or the map anything, and its cross
    // covariances are those of one joint filter: as a static landmark it is counted once.
    main_.setConsider(r.fkey, false);
    r.key = r.fkey;
    r.fkey = -1;
    r.has_filter = false;
    r.lost = false;
    r.cls = LandmarkClass::Static;
    r.has_old_place = false;
    r.mismatch = 0;
    r.miss = 0;
    r.settle = 0;
    setState(r, LandmarkState::Existing, step);
}

void LandmarkMap::endIndividual(LandmarkRecord& r)
{
    if (r.fkey >= 0)
    {
        r.last_p = main_.landmarkMean(r.fkey);
        r.last_P = main_.landmarkCov(r.fkey);
        main_.removeLandmark(r.fkey);
        r.fkey = -1;
    }
    r.has_filter = false;
}

void LandmarkMap::addToMain(LandmarkRecord& r, const core::LandmarkObservation& z,
                            const core::Step& step)
{
    endIndividual(r);
    r.key = next_key_++;
    main_.addLandmark(r.key, model_, z.z, z.R, step.T_robot_sensor);
    setUpdatePoint(r, *this, step, z.z);
    r.cls = LandmarkClass::Static;
    r.lost = false;
}

void LandmarkMap::removeFromMain(LandmarkRecord& r)
{
    if (r.key < 0) return;
    r.last_p = main_.landmarkMean(r.key);
    r.last_P = main_.landmarkCov(r.key);
    if (r.cls == LandmarkClass::Static)
    {
        r.has_old_place = true;
        r.p_old = r.last_p;
    }
    main_.removeLandmark(r.key);
    r.key = -1;
}

void LandmarkMap::declareIngoing(LandmarkRecord& r, const core::LandmarkObservation& z,
                                 const core::Step& step)
{
    removeFromMain(r);
    if (r.parked)
    {
        // Evicted into a fixed map point, found moved: its place is the old one.
        r.parked = false;
        r.has_old_place = true;
        r.p_old = r.last_p;
    }
    r.mismatch = 0;
    r.miss = 0;
    switch (policy_)
    {
        case Policy::Dynamic:
            r.cls = LandmarkClass::Dynamic;
            initIndividual(r, *this, z, step);
            break;
        case Policy::AsNew:
            addToMain(r, z, step);
            break;
        case Policy::Ignore:
            r.cls = LandmarkClass::Dynamic;
            r.ignored = true;
            break;
        case Policy::Naive:
        case Policy::Gated:
            throw std::logic_error("declareIngoing without landmark state analysis");
    }
    setState(r, LandmarkState::Ingoing, step);
}

void LandmarkMap::declareOutgoing(LandmarkRecord& r, const core::Step& step)
{
    if (r.key >= 0)
        removeFromMain(r);
    else if (r.parked)
    {
        r.parked = false;
        r.has_old_place = true;
        r.p_old = r.last_p;
    }
    else if (r.has_filter)
        endIndividual(r);
    r.mismatch = 0;
    r.miss = 0;
    r.has_filter = false;
    r.lost = true;
    if (policy_ == Policy::Ignore) r.ignored = true;
    // as_new keeps the class static: on re-observation it re-enters the main filter as new.
    if (policy_ != Policy::AsNew) r.cls = LandmarkClass::Dynamic;
    setState(r, LandmarkState::Outgoing, step);
}

void LandmarkMap::declareRefound(LandmarkRecord& r, const core::LandmarkObservation& z,
                                 const core::Step& step, double gate2)
{
    if (!z.descriptor.empty() && r.last_P.rows() == 3 &&
        withinFrozenGate(r.last_p, r.last_P, z, step.T_robot_sensor, gate2))
    {
        // Found again at its old place (within the gate of its last estimate): it was
        // missed, not moved. Back into the main filter as a static landmark.
        r.has_old_place = false;
        addToMain(r, z, step);
        setState(r, LandmarkState::Existing, step);
        return;
    }
    if (policy_ == Policy::Dynamic)
    {
        r.cls = LandmarkClass::Dynamic;
        initIndividual(r, *this, z, step);
    }
    else  // as_new: back into the main filter as a new landmark
        addToMain(r, z, step);
    setState(r, LandmarkState::Ingoing, step);
}

Vec3 LandmarkMap::pointPrediction(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                                  const Eigen::MatrixXd& R,
                                  const mrpt::poses::CPose3D& T_robot_sensor, Mat3& S) const
{
    Vec3 p;
    if (main_.poseKind() == PoseKind::Planar)
    {
        Mat3 H_x, H_l;
        p = pointInSensor(main_.robotMean(), Vec3(l[0], l[1], l[2]), T_robot_sensor, &H_x, &H_l);
        S = H_x * main_.robotCov() * H_x.transpose() + H_l * P_l * H_l.transpose();
    }
    else
    {
        Mat36 H_x;
        Mat3 H_l;
        p = pointInSensorSe3(main_.robotPose(), Vec3(l[0], l[1], l[2]), T_robot_sensor, &H_x, &H_l);
        S = H_x * main_.robotCovariance() * H_x.transpose() + H_l * P_l * H_l.transpose();
    }
    if (R.rows() == 3 && R.cols() == 3) S += R;
    return p;
}

bool LandmarkMap::withinFrozenGate(const Eigen::VectorXd& l, const Eigen::MatrixXd& P_l,
                                   const core::LandmarkObservation& z,
                                   const mrpt::poses::CPose3D& T_robot_sensor, double gate2) const
{
    if (model_ != core::ObservationModel::Point3D) return false;
    Mat3 S;
    const Vec3 zp = pointPrediction(l, P_l, z.R, T_robot_sensor, S);
    const Vec3 nu = Vec3(z.z[0], z.z[1], z.z[2]) - zp;
    return nu.dot(S.llt().solve(nu)) <= gate2;
}

}  // namespace dekf::backend
