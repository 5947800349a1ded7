#include <dekf/backend/EkfSlam.h>

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <string>

#include "simd/RankUpdate.h"

namespace dekf::backend
{
EkfSlam::EkfSlam(int landmark_dim, PoseKind pose)
    : pose_kind_(pose), pd_(backend::poseDim(pose)), dim_(landmark_dim)
{
    if (dim_ != 2 && dim_ != 3) throw std::invalid_argument("EkfSlam: landmark_dim must be 2 or 3");
    if (pose == PoseKind::Se3 && dim_ != 3)
        throw std::invalid_argument("EkfSlam: a 6-DoF pose needs 3-D point landmarks");
    if (pose == PoseKind::Planar)
        reset(Vec3::Zero(), Mat3::Zero());
    else
        resetSe3(Pose3::Identity(), Mat6::Zero());
}

namespace
{
/// Initial buffer: the robot and 64 landmarks.
constexpr Eigen::Index kInitialLandmarkCapacity = 64;

/// Upper triangle <- lower triangle, in square tiles so that the transposed reads stay in
/// cache (a plain column-by-column copy reads a row per column: one cache line per element).
void mirrorLower(Eigen::Block<Eigen::MatrixXd> P)
{
    constexpr Eigen::Index kTile = 32;
    const Eigen::Index n = P.rows();
    for (Eigen::Index j0 = 0; j0 < n; j0 += kTile)
    {
        const Eigen::Index nj = std::min(kTile, n - j0);
        for (Eigen::Index i0 = 0; i0 < j0; i0 += kTile)  // tiles strictly above the diagonal
        {
            const Eigen::Index ni = std::min(kTile, n - i0);
            P.block(i0, j0, ni, nj) = P.block(j0, i0, nj, ni).transpose();
        }
        for (Eigen::Index j = j0 + 1; j < j0 + nj; ++j)  // diagonal tile
            for (Eigen::Index i = j0; i < j; ++i) P(i, j) = P(j, i);
    }
}
}  // namespace

void EkfSlam::reset(const Vec3& x0, const Mat3& P0)
{
    requirePlanar("reset");
    x_ = x0;
    const Eigen::Index cap = kPoseDim + kInitialLandmarkCapacity * dim_;
    if (Pbuf_.rows() < cap) Pbuf_.resize(cap, cap);
    Pw() = P0;
    upper_valid_ = true;
    keys_.clear();
    slot_.clear();
    consider_.clear();
    oc_robot_ = x0.head<2>();
    oc_anchor_.clear();
    oc_reanchors_ = 0;
}

void EkfSlam::setObservabilityConstrained(bool on)
{
    if (on) requirePlanar("setObservabilityConstrained");
    oc_ = on;
    oc_anchor_.clear();
    if (on) takeObservabilityPoints();
}

void EkfSlam::takeObservabilityPoints()
{
    oc_robot_ = x_.head<2>();
    for (size_t s = 0; s < keys_.size(); ++s)
        oc_anchor_[keys_[s]] = x_.segment<2>(landmarkOffset(s));
}

bool EkfSlam::outsideRobotPrior(const Vec3& dx_robot) const
{
    constexpr double kChi2_3dof_999 = 16.266;
    const Eigen::LLT<Mat3> llt(robotCov());
    return llt.info() != Eigen::Success || dx_robot.dot(llt.solve(dx_robot)) > kChi2_3dof_999;
}

void EkfSlam::constrainJacobians(Key k, Eigen::MatrixXd& H_x, Eigen::MatrixXd& H_l) const
{
    // The unobservable directions over (robot, landmark): x and y translation and the rotation
    // about z through the world origin, at the prior robot position and the anchor.
    const auto it = oc_anchor_.find(k);
    if (it == oc_anchor_.end())
        throw std::logic_error("EkfSlam: no observability anchor for landmark " +
                               std::to_string(k));
    const Vec2& a = it->second;
    Eigen::MatrixXd U = Eigen::MatrixXd::Zero(kPoseDim + dim_, 3);
    U.block<2, 2>(0, 0).setIdentity();
    U.block<2, 1>(0, 2) << -oc_robot_[1], oc_robot_[0];
    U(2, 2) = 1;
    U.block<2, 2>(kPoseDim, 0).setIdentity();
    U.block<2, 1>(kPoseDim, 2) << -a[1], a[0];
    Eigen::MatrixXd H(H_x.rows(), kPoseDim + dim_);
    H << H_x, H_l;
    // Closest H* to H with H* U = 0: H (I - U (U^T U)^-1 U^T).
    const Eigen::Matrix3d UtU = U.transpose() * U;
    H -= (H * U) * UtU.ldlt().solve(U.transpose());
    H_x = H.leftCols(kPoseDim);
    H_l = H.rightCols(dim_);
}

void EkfSlam::resetSe3(const Pose3& x0, const Mat6& P0)
{
    if (pose_kind_ != PoseKind::Se3) throw std::logic_error("EkfSlam::resetSe3: se3 pose only");
    pose_ = x0;
    x_ = Vec6::Zero();
    const Eigen::Index cap = kPoseDimSe3 + kInitialLandmarkCapacity * dim_;
    if (Pbuf_.rows() < cap) Pbuf_.resize(cap, cap);
    Pw() = P0;
    upper_valid_ = true;
    keys_.clear();
    slot_.clear();
    consider_.clear();
}

Pose3 EkfSlam::robotPose() const
{
    return pose_kind_ == PoseKind::Planar ? poseFromPlanar(x_.head<kPoseDim>()) : pose_;
}

void EkfSlam::reserveState(Eigen::Index n)
{
    const Eigen::Index cap = Pbuf_.rows();
    if (n <= cap) return;
    const Eigen::Index m = x_.size();
    Eigen::MatrixXd grown(std::max(n, cap + cap / 2), std::max(n, cap + cap / 2));
    grown.topLeftCorner(m, m) = Pbuf_.topLeftCorner(m, m);
    Pbuf_.swap(grown);
}

size_t EkfSlam::slotOf(Key k) const
{
    const auto it = slot_.find(k);
    if (it == slot_.end())
        throw std::out_of_range("EkfSlam: no landmark with key " + std::to_string(k));
    return it->second;
}

EkfSlam::CovView EkfSlam::P() const
{
    if (!upper_valid_)
    {
        mirrorLower(Pbuf_.topLeftCorner(x_.size(), x_.size()));
        upper_valid_ = true;
    }
    return static_cast<const Eigen::MatrixXd&>(Pbuf_).topLeftCorner(x_.size(), x_.size());
}

Eigen::MatrixXd EkfSlam::robotColumns() const
{
    Eigen::MatrixXd C = Pbuf_.topLeftCorner(x_.size(), pd_);
    C.topRows(pd_) = robotCovariance();
    return C;
}

void EkfSlam::landmarkColumnsTimes(Eigen::Index off, const Eigen::MatrixXd& A,
                                   Eigen::Ref<Eigen::MatrixXd> out) const
{
    // Column block of P: above the landmark's rows it is the transposed row block (lower
    // triangle), then the symmetric diagonal block, then the column block below it.
    const Eigen::Index n = x_.size();
    const Eigen::Index below = n - off - dim_;
    out.topRows(off).noalias() = Pbuf_.block(off, 0, dim_, off).transpose() * A.transpose();
    const Eigen::MatrixXd P_ll = Pbuf_.block(off, off, dim_, dim_).selfadjointView<Eigen::Lower>();
    out.middleRows(off, dim_).noalias() = P_ll * A.transpose();
    if (below > 0)
        out.bottomRows(below).noalias() = Pbuf_.block(off + dim_, off, below, dim_) * A.transpose();
}

template <int N>
void EkfSlam::propagateRobot(const Eigen::Matrix<double, N, N>& F_x,
                             const Eigen::Matrix<double, N, N>& Q)
{
    // P_rr <- F P_rr F^T + Q ; P_lr <- P_lr F^T (landmarks are static: identity motion).
    const Eigen::Index n = x_.size();
    auto P = Pw();
    const Eigen::Matrix<double, N, N> P_rr =
        Pbuf_.topLeftCorner<N, N>().template selfadjointView<Eigen::Lower>();
    P.template topLeftCorner<N, N>() = F_x * P_rr * F_x.transpose() + Q;
    if (n > N)
    {
        const Eigen::MatrixXd P_lr = P.bottomLeftCorner(n - N, N) * F_x.transpose();
        P.bottomLeftCorner(n - N, N) = P_lr;
        upper_valid_ = false;
    }
}

void EkfSlam::predictRobot(const Vec3& x_new, Mat3 F_x, const Mat3& Q)
{
    if (oc_)
    {
        // Both motion models move the position by a rotated increment, so the heading column
        // is J (p_new - p); OC-EKF takes p at the prior, which makes F map the unobservable
        // directions at the prior onto those at the new one.
        F_x(0, 2) = -(x_new[1] - oc_robot_[1]);
        F_x(1, 2) = x_new[0] - oc_robot_[0];
        oc_robot_ = x_new.head<2>();
    }
    propagateRobot<kPoseDim>(F_x, Q);
    x_.head<kPoseDim>() = x_new;
}

void EkfSlam::predictIncrementSe3(const Vec6& u, const Mat6& Q_u)
{
    if (pose_kind_ != PoseKind::Se3)
        throw std::logic_error("EkfSlam::predictIncrementSe3: se3 pose only");
    Mat6 F_x, F_u;
    const Pose3 next = composeSe3(pose_, u, &F_x, &F_u);
    propagateRobot<kPoseDimSe3>(F_x, F_u * Q_u * F_u.transpose());
    pose_ = next;
}

void EkfSlam::foldSe3()
{
    const Vec6 delta = x_.head<kPoseDimSe3>();
    pose_ = retractSe3(pose_, delta);
    x_.head<kPoseDimSe3>().setZero();
    // The error is now about the corrected pose: e' = G e (no added noise).
    propagateRobot<kPoseDimSe3>(resetJacobianSe3(delta), Mat6::Zero());
}

void EkfSlam::predictIncrement(const Vec3& u, const Mat3& Q_u)
{
    requirePlanar("predictIncrement");
    Mat3 F_x, F_u;
    const Vec3 x_new = composePose(robotMean(), u, &F_x, &F_u);
    predictRobot(x_new, F_x, F_u * Q_u * F_u.transpose());
}

void EkfSlam::predictWheels(double ds_r, double ds_l, double b, const Mat2& Q_w)
{
    requirePlanar("predictWheels");
    Mat3 F_x;
    Mat32 F_w;
    const Vec3 x_new = wheelMotion(robotMean(), ds_r, ds_l, b, &F_x, &F_w);
    predictRobot(x_new, F_x, F_w * Q_w * F_w.transpose());
}

void EkfSlam::addLandmark(Key k, core::ObservationModel model, const Eigen::VectorXd& z,
                          const Eigen::MatrixXd& R, const mrpt::poses::CPose3D& T_rs)
{
    addLandmarks({NewLandmark{k, z, R}}, model, T_rs);
}

void EkfSlam::addLandmarks(const std::vector<NewLandmark>& lms, core::ObservationModel model,
                           const mrpt::poses::CPose3D& T_rs)
{
    if (lms.empty()) return;
    if (backend::landmarkDim(model) != dim_)
        throw std::invalid_argument("EkfSlam: observation model does not match landmark dim");
    for (size_t a = 0; a < lms.size(); ++a)
    {
        if (has(lms[a].key))
            throw std::logic_error("EkfSlam: landmark key added twice: " +
                                   std::to_string(lms[a].key));
        for (size_t b = a + 1; b < lms.size(); ++b)
            if (lms[a].key == lms[b].key)
                throw std::logic_error("EkfSlam: landmark key added twice: " +
                                       std::to_string(lms[a].key));
    }
    // All new landmarks hang off the same robot pose: P_li* = G_x,i P_r*, and between two new
    // ones P_li,lj = G_x,i P_rr G_x,j^T (+ G_z R G_z^T on the diagonal), exactly what adding them
    // one at a time gives, in one pass.
    const Eigen::Index n = x_.size();
    const Eigen::Index k = static_cast<Eigen::Index>(lms.size()) * dim_;
    Eigen::MatrixXd G_x_all(k, pd_);
    Eigen::VectorXd l_all(k);
    Eigen::MatrixXd noise = Eigen::MatrixXd::Zero(k, k);
    for (size_t a = 0; a < lms.size(); ++a)
    {
        Eigen::MatrixXd G_x, G_z;
        const Eigen::Index o = static_cast<Eigen::Index>(a) * dim_;
        if (pose_kind_ == PoseKind::Planar)
            l_all.segment(o, dim_) =
                inverseObservation(model, robotMean(), lms[a].z, T_rs, &G_x, &G_z);
        else
            l_all.segment(o, dim_) =
                inverseObservationSe3(model, pose_, lms[a].z, T_rs, &G_x, &G_z);
        G_x_all.middleRows(o, dim_) = G_x;
        noise.block(o, o, dim_, dim_) = G_z * lms[a].R * G_z.transpose();
    }
    // Only the new rows (lower triangle) are written; the old n x n block stays where it is.
    reserveState(n + k);
    const Eigen::MatrixXd P_lx = G_x_all * robotColumns().transpose();  // k x n
    Pbuf_.block(n, 0, k, n) = P_lx;
    if (pose_kind_ == PoseKind::Planar)
        Pbuf_.block(n, n, k, k) = G_x_all * robotCov() * G_x_all.transpose() + noise;
    else
        Pbuf_.block(n, n, k, k) = G_x_all * robotCovariance() * G_x_all.transpose() + noise;
    upper_valid_ = false;
    x_.conservativeResize(n + k);
    x_.tail(k) = l_all;
    for (size_t a = 0; a < lms.size(); ++a)
    {
        slot_[lms[a].key] = keys_.size();
        keys_.push_back(lms[a].key);
        // OC-EKF: the anchor that G_x maps the robot's unobservable directions onto.
        if (oc_)
            oc_anchor_[lms[a].key] =
                l_all.segment<2>(static_cast<Eigen::Index>(a) * dim_) - x_.head<2>() + oc_robot_;
    }
}

void EkfSlam::removeLandmark(Key k)
{
    std::vector<bool> drop(keys_.size(), false);
    drop[slotOf(k)] = true;
    compact(drop);
    consider_.erase(k);
    oc_anchor_.erase(k);
}

void EkfSlam::removeLandmarks(const std::vector<Key>& keys)
{
    if (keys.empty()) return;
    std::vector<bool> drop(keys_.size(), false);
    for (Key k : keys) drop[slotOf(k)] = true;
    compact(drop);
    for (Key k : keys)
    {
        consider_.erase(k);
        oc_anchor_.erase(k);
    }
}

void EkfSlam::compact(const std::vector<bool>& drop)
{
    // Runs of kept state indices: [src, src + len) moves to [dst, dst + len), dst <= src.
    struct Run
    {
        Eigen::Index src, dst, len;
    };
    std::vector<Run> runs{{0, 0, pd_}};
    std::vector<Key> kept;
    Eigen::Index m = pd_;
    for (size_t s = 0; s < keys_.size(); ++s)
    {
        if (drop[s]) continue;
        kept.push_back(keys_[s]);
        const Eigen::Index off = landmarkOffset(s);
        Run& last = runs.back();
        if (last.src + last.len == off)
            last.len += dim_;
        else
            runs.push_back({off, m, dim_});
        m += dim_;
    }
    // Marginalisation = deleting rows and columns, here of the lower triangle. In place:
    // destination column j is filled from source column c >= j, and every column's kept rows
    // (those from j down) move up; a source is never overwritten before it is read (columns go
    // left to right, rows move towards the top).
    double* const base = Pbuf_.data();
    const Eigen::Index ld = Pbuf_.rows();
    auto moveRows = [&](Eigen::Index dst_col, Eigen::Index src_col)
    {
        for (const Run& r : runs)
        {
            const Eigen::Index skip = std::max<Eigen::Index>(0, dst_col - r.dst);
            if (skip >= r.len || (r.src == r.dst && dst_col == src_col)) continue;
            std::memmove(base + dst_col * ld + r.dst + skip, base + src_col * ld + r.src + skip,
                         static_cast<size_t>(r.len - skip) * sizeof(double));
        }
    };
    for (const Run& cr : runs)
        for (Eigen::Index c = 0; c < cr.len; ++c) moveRows(cr.dst + c, cr.src + c);
    for (const Run& r : runs)
        if (r.src != r.dst) x_.segment(r.dst, r.len) = x_.segment(r.src, r.len).eval();
    x_.conservativeResize(m);
    upper_valid_ = false;
    keys_.swap(kept);
    slot_.clear();
    for (size_t i = 0; i < keys_.size(); ++i) slot_[keys_[i]] = i;
}

template <int N>
void EkfSlam::innovationCovariance(Prediction& p, Eigen::Index off, const Eigen::MatrixXd& R) const
{
    const Eigen::Matrix<double, N, N> P_rr =
        Pbuf_.topLeftCorner<N, N>().template selfadjointView<Eigen::Lower>();
    const auto P_rl = Pbuf_.block(off, 0, dim_, N).transpose();
    const Eigen::MatrixXd P_ll = Pbuf_.block(off, off, dim_, dim_).selfadjointView<Eigen::Lower>();
    const Eigen::MatrixXd cross = p.H_x * P_rl * p.H_l.transpose();
    p.S = p.H_x * P_rr * p.H_x.transpose() + cross + cross.transpose() +
          p.H_l * P_ll * p.H_l.transpose() + R;
}

EkfSlam::Prediction EkfSlam::predict(Key k, core::ObservationModel model,
                                     const mrpt::poses::CPose3D& T_rs,
                                     const Eigen::MatrixXd& R) const
{
    Prediction p;
    p.key = k;
    const Eigen::Index off = landmarkOffset(slotOf(k));
    p.z_hat = observe(model, x_.segment(off, dim_), T_rs, &p.H_x, &p.H_l);
    if (oc_) constrainJacobians(k, p.H_x, p.H_l);
    if (pose_kind_ == PoseKind::Planar)
        innovationCovariance<kPoseDim>(p, off, R);
    else
        innovationCovariance<kPoseDimSe3>(p, off, R);
    return p;
}

Eigen::VectorXd EkfSlam::observe(core::ObservationModel model, const Eigen::VectorXd& l,
                                 const mrpt::poses::CPose3D& T_rs, Eigen::MatrixXd* H_x,
                                 Eigen::MatrixXd* H_l) const
{
    if (pose_kind_ == PoseKind::Planar)
        return predictObservation(model, x_.head<kPoseDim>(), l, T_rs, H_x, H_l);
    return predictObservationSe3(model, pose_, l, T_rs, H_x, H_l);
}

Eigen::VectorXd EkfSlam::observeInverse(core::ObservationModel model, const Eigen::VectorXd& z,
                                        const mrpt::poses::CPose3D& T_rs, Eigen::MatrixXd* G_x,
                                        Eigen::MatrixXd* G_z) const
{
    if (pose_kind_ == PoseKind::Planar)
        return inverseObservation(model, x_.head<kPoseDim>(), z, T_rs, G_x, G_z);
    return inverseObservationSe3(model, pose_, z, T_rs, G_x, G_z);
}

void EkfSlam::stackMeasurements(const std::vector<Measurement>& ms, Eigen::MatrixXd& PHt,
                                Eigen::VectorXd& nu, Eigen::MatrixXd& S,
                                std::vector<Eigen::Index>& offs) const
{
    const Eigen::Index n = x_.size();
    Eigen::Index m = 0;
    for (const auto& me : ms) m += me.nu.size();
    // PHt = P H^T using the sparsity of H: only robot and landmark columns are non-zero.
    PHt.resize(n, m);
    nu.resize(m);
    Eigen::MatrixXd R = Eigen::MatrixXd::Zero(m, m);
    offs.clear();
    Eigen::Index row = 0;
    const Eigen::MatrixXd P_xr = robotColumns();
    Eigen::MatrixXd PHt_l(n, dim_);
    for (const auto& me : ms)
    {
        const Eigen::Index d = me.nu.size();
        const Eigen::Index off = landmarkOffset(slotOf(me.pred.key));
        offs.push_back(off);
        PHt.middleCols(row, d).noalias() = P_xr * me.pred.H_x.transpose();
        auto PHt_l_d = PHt_l.leftCols(d);
        landmarkColumnsTimes(off, me.pred.H_l, PHt_l_d);
        PHt.middleCols(row, d) += PHt_l_d;
        nu.segment(row, d) = me.nu;
        R.block(row, row, d, d) = me.R;
        row += d;
    }
    // S = H P H^T + R, rows of H again sparse.
    S.resize(m, m);
    row = 0;
    for (size_t i = 0; i < ms.size(); ++i)
    {
        const Eigen::Index d = ms[i].nu.size();
        S.middleRows(row, d).noalias() = ms[i].pred.H_x * PHt.topRows(pd_);
        S.middleRows(row, d).noalias() += ms[i].pred.H_l * PHt.middleRows(offs[i], dim_);
        row += d;
    }
    S += R;
    S = 0.5 * (S + S.transpose()).eval();
}

void EkfSlam::update(const std::vector<Measurement>& ms)
{
    if (ms.empty()) return;
    Eigen::MatrixXd PHt, S;
    Eigen::VectorXd nu;
    std::vector<Eigen::Index> offs;
    stackMeasurements(ms, PHt, nu, S, offs);
    const Eigen::LLT<Eigen::MatrixXd> llt(S);
    if (llt.info() != Eigen::Success)
        throw NumericalError("EkfSlam::update: innovation covariance S is not positive definite");
    // With S = L L^T and W = P H^T L^-T: x += W L^-1 nu, P -= W W^T. The rank-m update touches
    // the lower triangle only (half the work of P -= K S K^T); P() mirrors it when asked, so P
    // stays exactly symmetric.
    const Eigen::MatrixXd Wt = llt.matrixL().solve(PHt.transpose());  // m x n
    const Eigen::VectorXd Linv_nu = llt.matrixL().solve(nu);
    if (oc_)
    {
        // OC-EKF: the next motion Jacobian's heading column carries this correction
        // (p_new - p_prior), and the covariance grows with its square, so a correction far
        // outside the prior (a moved landmark taken in) would feed itself. Beyond the prior's
        // 99.9 % chi-square(3) bound (P is still the prior here) the unobservable directions
        // are taken again at the corrected estimate.
        const Eigen::VectorXd dx = Wt.transpose() * Linv_nu;
        const bool outlying = outsideRobotPrior(dx.head<kPoseDim>());
        x_ += dx;
        if (outlying)
        {
            ++oc_reanchors_;
            takeObservabilityPoints();
        }
    }
    else
        x_.noalias() += Wt.transpose() * Linv_nu;
    if (pose_kind_ == PoseKind::Planar) x_[2] = wrapAngle(x_[2]);
    simd::lowerRankUpdate(Pw(), Wt, -1.0);  // AVX2 + FMA where the CPU has them
    upper_valid_ = false;
    if (pose_kind_ == PoseKind::Se3) foldSe3();
}

void EkfSlam::updateIterated(const std::vector<Measurement>& ms0, core::ObservationModel model,
                             const mrpt::poses::CPose3D& T_rs, int iterations)
{
    if (iterations < 1)
        throw std::invalid_argument("EkfSlam::updateIterated: iterations " +
                                    std::to_string(iterations) + " (at least 1)");
    if (iterations == 1 || ms0.empty())
    {
        update(ms0);
        return;
    }
    std::vector<Measurement> ms = ms0;  // relinearised below
    // Each measurement's z, from its innovation at the prior.
    std::vector<Eigen::VectorXd> z;
    z.reserve(ms.size());
    for (const auto& me : ms) z.push_back(me.pred.z_hat + me.nu);
    // The iterate is x0 + dx (se3: the pose retracted by the robot rows of dx). Linearised at
    // it, h(x) ~ h(x_i) + H_i (x - x_i), so the measurement about x0 is
    // z - h(x_i) + H_i dx with Jacobian H_i: update() applied to that at x0 is the next iterate.
    Eigen::VectorXd dx = Eigen::VectorXd::Zero(x_.size());
    Eigen::MatrixXd PHt, S, H_x, H_l;
    Eigen::VectorXd nu;
    std::vector<Eigen::Index> offs;
    double last_change = 0;
    for (int it = 1; it < iterations; ++it)
    {
        stackMeasurements(ms, PHt, nu, S, offs);
        // An S that is not positive definite at an iterate, or Gauss-Newton that does not
        // contract (an observation far from the model, such as a moved landmark taken in):
        // the one-linearisation update, as with iterations = 1.
        const Eigen::LLT<Eigen::MatrixXd> llt(S);
        if (llt.info() != Eigen::Success)
        {
            if (it == 1)
                throw NumericalError(
                    "EkfSlam::updateIterated: innovation covariance S is not positive definite");
            update(ms0);
            return;
        }
        const Eigen::VectorXd dx_next = PHt * llt.solve(nu);
        const double change = (dx_next - dx).lpNorm<Eigen::Infinity>();
        if (it > 1 && change > last_change)
        {
            update(ms0);
            return;
        }
        last_change = change;
        dx = dx_next;
        Pose3 pose_i;
        Vec3 planar_i;
        Mat6 J = Mat6::Identity();  // d(perturbation at the iterate) / d(robot rows of dx)
        if (pose_kind_ == PoseKind::Planar)
            planar_i = x_.head<kPoseDim>() + dx.head<kPoseDim>();
        else
        {
            pose_i = retractSe3(pose_, dx.head<kPoseDimSe3>());
            J.bottomRightCorner<3, 3>() = rightJacobianSO3(dx.segment<3>(3));
        }
        for (size_t k = 0; k < ms.size(); ++k)
        {
            auto& me = ms[k];
            const Eigen::VectorXd l = x_.segment(offs[k], dim_) + dx.segment(offs[k], dim_);
            Eigen::VectorXd h;
            if (pose_kind_ == PoseKind::Planar)
            {
                h = predictObservation(model, planar_i, l, T_rs, &H_x, &H_l);
                if (oc_) constrainJacobians(me.pred.key, H_x, H_l);
            }
            else
            {
                h = predictObservationSe3(model, pose_i, l, T_rs, &H_x, &H_l);
                H_x = (H_x * J).eval();
            }
            me.nu =
                innovation(model, z[k], h) + H_x * dx.head(pd_) + H_l * dx.segment(offs[k], dim_);
            me.pred.H_x = H_x;
            me.pred.H_l = H_l;
        }
        if (change < kIterationTolerance) break;
    }
    update(ms);
}

void EkfSlam::setConsider(Key k, bool consider)
{
    slotOf(k);  // throws for an unknown key
    if (consider)
        consider_.insert(k);
    else
        consider_.erase(k);
}

void EkfSlam::considerUpdate(Key k, const Prediction& p, const Eigen::VectorXd& nu)
{
    if (!isConsider(k))
        throw std::logic_error("EkfSlam::considerUpdate: landmark " + std::to_string(k) +
                               " is not a consider landmark");
    const Eigen::Index n = x_.size();
    const Eigen::Index off = landmarkOffset(slotOf(k));
    // PHt = P H^T (n x d) from the robot and landmark columns; S as predict() gave it.
    Eigen::MatrixXd PHt = robotColumns() * p.H_x.transpose();
    Eigen::MatrixXd PHt_l(n, p.H_l.rows());
    landmarkColumnsTimes(off, p.H_l, PHt_l);
    PHt += PHt_l;
    const Eigen::LLT<Eigen::MatrixXd> llt(p.S);
    if (llt.info() != Eigen::Success)
        throw NumericalError("EkfSlam::considerUpdate: landmark " + std::to_string(k) +
                             ": S is not positive definite");
    // K_l = (P H^T)_l S^-1 (dim x d); D = K_l (H P) = K_l PHt^T (dim x n).
    const Eigen::MatrixXd K_l = llt.solve(PHt.middleRows(off, dim_).transpose()).transpose();
    const Eigen::MatrixXd D = K_l * PHt.transpose();
    x_.segment(off, dim_) += K_l * nu;
    // Rows off..off+dim of P (lower triangle: left of the block as rows, below it as columns);
    // the block itself loses K_l S K_l^T (= D restricted to it).
    Pbuf_.block(off, 0, dim_, off) -= D.leftCols(off);
    const Eigen::Index below = n - off - dim_;
    if (below > 0) Pbuf_.block(off + dim_, off, below, dim_) -= D.rightCols(below).transpose();
    const Eigen::MatrixXd D_ll =
        0.5 * (D.middleCols(off, dim_) + D.middleCols(off, dim_).transpose());
    Pbuf_.block(off, off, dim_, dim_) -= D_ll;
    upper_valid_ = false;
}

Eigen::MatrixXd EkfSlam::robotLandmarkCov(Key k) const
{
    const Eigen::Index off = landmarkOffset(slotOf(k));
    return Pbuf_.block(off, 0, dim_, pd_).transpose();
}

Eigen::VectorXd EkfSlam::landmarkMean(Key k) const
{
    return x_.segment(landmarkOffset(slotOf(k)), dim_);
}

Eigen::MatrixXd EkfSlam::landmarkCov(Key k) const
{
    const Eigen::Index off = landmarkOffset(slotOf(k));
    return Pbuf_.block(off, off, dim_, dim_).selfadjointView<Eigen::Lower>();
}

void EkfSlam::addLandmarkVariance(Key k, double variance)
{
    if (!(variance >= 0) || !std::isfinite(variance))
        throw std::invalid_argument("EkfSlam::addLandmarkVariance: variance " +
                                    std::to_string(variance) + " of landmark " + std::to_string(k));
    const Eigen::Index off = landmarkOffset(slotOf(k));
    for (int i = 0; i < dim_; ++i) Pbuf_(off + i, off + i) += variance;
}

Eigen::MatrixXd EkfSlam::covarianceOf(const std::vector<Eigen::Index>& idx) const
{
    for (const Eigen::Index i : idx)
        if (i < 0 || i >= x_.size())
            throw std::out_of_range("EkfSlam::covarianceOf: index " + std::to_string(i) +
                                    " outside the state of size " + std::to_string(x_.size()));
    const auto m = static_cast<Eigen::Index>(idx.size());
    Eigen::MatrixXd C(m, m);
    for (Eigen::Index b = 0; b < m; ++b)
    {
        const Eigen::Index j = idx[static_cast<size_t>(b)];
        for (Eigen::Index a = 0; a < m; ++a)
        {
            const Eigen::Index i = idx[static_cast<size_t>(a)];
            C(a, b) = i >= j ? Pbuf_(i, j) : Pbuf_(j, i);
        }
    }
    return C;
}

void EkfSlam::checkHealth(const char* where) const
{
    for (Eigen::Index i = 0; i < x_.size(); ++i)
    {
        if (!std::isfinite(x_[i]))
            throw NumericalError(std::string(where) + ": state x[" + std::to_string(i) +
                                 "] is not finite");
        if (!(Pbuf_(i, i) >= 0) || !std::isfinite(Pbuf_(i, i)))
            throw NumericalError(std::string(where) + ": covariance P(" + std::to_string(i) + "," +
                                 std::to_string(i) + ") = " + std::to_string(Pbuf_(i, i)) +
                                 " is negative or not finite");
    }
}

}  // namespace dekf::backend
