#include <dekf/backend/EkfSlam.h>

#include <Eigen/Cholesky>
#include <cmath>
#include <string>

namespace dekf::backend
{
EkfSlam::EkfSlam(int landmark_dim) : dim_(landmark_dim)
{
    if (dim_ != 2 && dim_ != 3) throw std::invalid_argument("EkfSlam: landmark_dim must be 2 or 3");
    reset(Vec3::Zero(), Mat3::Zero());
}

void EkfSlam::reset(const Vec3& x0, const Mat3& P0)
{
    x_ = x0;
    P_ = P0;
    keys_.clear();
    slot_.clear();
}

size_t EkfSlam::slotOf(Key k) const
{
    const auto it = slot_.find(k);
    if (it == slot_.end())
        throw std::out_of_range("EkfSlam: no landmark with key " + std::to_string(k));
    return it->second;
}

void EkfSlam::predictRobot(const Vec3& x_new, const Mat3& F_x, const Mat3& Q)
{
    // P_rr <- F P_rr F^T + Q ; P_rl <- F P_rl (landmarks are static: identity motion).
    const Eigen::Index n = x_.size();
    const Mat3 P_rr = P_.topLeftCorner<kPoseDim, kPoseDim>();
    P_.topLeftCorner<kPoseDim, kPoseDim>() = F_x * P_rr * F_x.transpose() + Q;
    if (n > kPoseDim)
    {
        const Eigen::MatrixXd P_rl = F_x * P_.topRightCorner(kPoseDim, n - kPoseDim);
        P_.topRightCorner(kPoseDim, n - kPoseDim) = P_rl;
        P_.bottomLeftCorner(n - kPoseDim, kPoseDim) = P_rl.transpose();
    }
    x_.head<kPoseDim>() = x_new;
}

void EkfSlam::predictIncrement(const Vec3& u, const Mat3& Q_u)
{
    Mat3 F_x, F_u;
    const Vec3 x_new = composePose(robotMean(), u, &F_x, &F_u);
    predictRobot(x_new, F_x, F_u * Q_u * F_u.transpose());
}

void EkfSlam::predictWheels(double ds_r, double ds_l, double b, const Mat2& Q_w)
{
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
    // one at a time gives, with one reallocation of P instead of one per landmark.
    const Eigen::Index n = x_.size();
    const Eigen::Index k = static_cast<Eigen::Index>(lms.size()) * dim_;
    Eigen::MatrixXd G_x_all(k, kPoseDim);
    Eigen::VectorXd l_all(k);
    Eigen::MatrixXd noise = Eigen::MatrixXd::Zero(k, k);
    for (size_t a = 0; a < lms.size(); ++a)
    {
        Eigen::MatrixXd G_x, G_z;
        const Eigen::Index o = static_cast<Eigen::Index>(a) * dim_;
        l_all.segment(o, dim_) = inverseObservation(model, robotMean(), lms[a].z, T_rs, &G_x, &G_z);
        G_x_all.middleRows(o, dim_) = G_x;
        noise.block(o, o, dim_, dim_) = G_z * lms[a].R * G_z.transpose();
    }
    const Eigen::MatrixXd P_lx = G_x_all * P_.topRows(kPoseDim);  // k x n
    Eigen::MatrixXd P_new(n + k, n + k);
    P_new.topLeftCorner(n, n) = P_;
    P_new.bottomLeftCorner(k, n) = P_lx;
    P_new.topRightCorner(n, k) = P_lx.transpose();
    P_new.bottomRightCorner(k, k) =
        G_x_all * P_.topLeftCorner<kPoseDim, kPoseDim>() * G_x_all.transpose() + noise;
    P_.swap(P_new);
    x_.conservativeResize(n + k);
    x_.tail(k) = l_all;
    for (const auto& lm : lms)
    {
        slot_[lm.key] = keys_.size();
        keys_.push_back(lm.key);
    }
}

void EkfSlam::removeLandmark(Key k)
{
    const size_t s = slotOf(k);
    const Eigen::Index off = landmarkOffset(s);
    const Eigen::Index n = x_.size();
    const Eigen::Index tail = n - off - dim_;
    // Shift the rows/columns after the landmark up and left (marginalisation).
    if (tail > 0)
    {
        x_.segment(off, tail) = x_.tail(tail).eval();
        P_.block(off, 0, tail, n) = P_.bottomRows(tail).eval();
        P_.block(0, off, n, tail) = P_.rightCols(tail).eval();
    }
    x_.conservativeResize(n - dim_);
    P_.conservativeResize(n - dim_, n - dim_);
    keys_.erase(keys_.begin() + static_cast<std::ptrdiff_t>(s));
    slot_.erase(k);
    for (size_t i = s; i < keys_.size(); ++i) slot_[keys_[i]] = i;
}

void EkfSlam::removeLandmarks(const std::vector<Key>& keys)
{
    if (keys.empty()) return;
    if (keys.size() == 1) return removeLandmark(keys.front());
    std::vector<bool> drop(keys_.size(), false);
    for (Key k : keys) drop[slotOf(k)] = true;
    std::vector<Eigen::Index> idx;  // state indices kept, in order
    for (Eigen::Index i = 0; i < kPoseDim; ++i) idx.push_back(i);
    std::vector<Key> kept;
    for (size_t s = 0; s < keys_.size(); ++s)
    {
        if (drop[s]) continue;
        kept.push_back(keys_[s]);
        const Eigen::Index off = landmarkOffset(s);
        for (Eigen::Index d = 0; d < dim_; ++d) idx.push_back(off + d);
    }
    const Eigen::Index m = static_cast<Eigen::Index>(idx.size());
    Eigen::VectorXd x(m);
    Eigen::MatrixXd P(m, m);
    for (Eigen::Index c = 0; c < m; ++c)
    {
        x[c] = x_[idx[c]];
        for (Eigen::Index r = 0; r < m; ++r) P(r, c) = P_(idx[r], idx[c]);
    }
    x_.swap(x);
    P_.swap(P);
    keys_.swap(kept);
    slot_.clear();
    for (size_t i = 0; i < keys_.size(); ++i) slot_[keys_[i]] = i;
}

EkfSlam::Prediction EkfSlam::predict(Key k, core::ObservationModel model,
                                     const mrpt::poses::CPose3D& T_rs,
                                     const Eigen::MatrixXd& R) const
{
    Prediction p;
    p.key = k;
    const Eigen::Index off = landmarkOffset(slotOf(k));
    p.z_hat = predictObservation(model, robotMean(), x_.segment(off, dim_), T_rs, &p.H_x, &p.H_l);
    const auto P_rr = P_.topLeftCorner<kPoseDim, kPoseDim>();
    const auto P_rl = P_.block(0, off, kPoseDim, dim_);
    const auto P_ll = P_.block(off, off, dim_, dim_);
    const Eigen::MatrixXd cross = p.H_x * P_rl * p.H_l.transpose();
    p.S = p.H_x * P_rr * p.H_x.transpose() + cross + cross.transpose() +
          p.H_l * P_ll * p.H_l.transpose() + R;
    return p;
}

void EkfSlam::update(const std::vector<Measurement>& ms)
{
    if (ms.empty()) return;
    const Eigen::Index n = x_.size();
    Eigen::Index m = 0;
    for (const auto& me : ms) m += me.nu.size();
    // PHt = P H^T using the sparsity of H: only robot and landmark columns are non-zero.
    Eigen::MatrixXd PHt(n, m);
    Eigen::VectorXd nu(m);
    Eigen::MatrixXd R = Eigen::MatrixXd::Zero(m, m);
    std::vector<Eigen::Index> offs;
    Eigen::Index row = 0;
    for (const auto& me : ms)
    {
        const Eigen::Index d = me.nu.size();
        const Eigen::Index off = landmarkOffset(slotOf(me.pred.key));
        offs.push_back(off);
        PHt.middleCols(row, d).noalias() = P_.leftCols(kPoseDim) * me.pred.H_x.transpose();
        PHt.middleCols(row, d).noalias() += P_.middleCols(off, dim_) * me.pred.H_l.transpose();
        nu.segment(row, d) = me.nu;
        R.block(row, row, d, d) = me.R;
        row += d;
    }
    // S = H P H^T + R, rows of H again sparse.
    Eigen::MatrixXd S(m, m);
    row = 0;
    for (size_t i = 0; i < ms.size(); ++i)
    {
        const Eigen::Index d = ms[i].nu.size();
        S.middleRows(row, d).noalias() = ms[i].pred.H_x * PHt.topRows(kPoseDim);
        S.middleRows(row, d).noalias() += ms[i].pred.H_l * PHt.middleRows(offs[i], dim_);
        row += d;
    }
    S += R;
    S = 0.5 * (S + S.transpose()).eval();
    const Eigen::LLT<Eigen::MatrixXd> llt(S);
    if (llt.info() != Eigen::Success)
        throw NumericalError("EkfSlam::update: innovation covariance S is not positive definite");
    // With S = L L^T and W = P H^T L^-T: x += W L^-1 nu, P -= W W^T. The rank-m update touches
    // the lower triangle only (half the work of P -= K S K^T); the upper one is mirrored after,
    // so P stays exactly symmetric.
    const Eigen::MatrixXd Wt = llt.matrixL().solve(PHt.transpose());  // m x n
    const Eigen::VectorXd Linv_nu = llt.matrixL().solve(nu);
    x_.noalias() += Wt.transpose() * Linv_nu;
    x_[2] = wrapAngle(x_[2]);
    P_.selfadjointView<Eigen::Lower>().rankUpdate(Wt.transpose(), -1.0);
    P_.triangularView<Eigen::StrictlyUpper>() = P_.transpose();
}

Eigen::VectorXd EkfSlam::landmarkMean(Key k) const
{
    return x_.segment(landmarkOffset(slotOf(k)), dim_);
}

Eigen::MatrixXd EkfSlam::landmarkCov(Key k) const
{
    const Eigen::Index off = landmarkOffset(slotOf(k));
    return P_.block(off, off, dim_, dim_);
}

void EkfSlam::checkHealth(const char* where) const
{
    for (Eigen::Index i = 0; i < x_.size(); ++i)
    {
        if (!std::isfinite(x_[i]))
            throw NumericalError(std::string(where) + ": state x[" + std::to_string(i) +
                                 "] is not finite");
        if (!(P_(i, i) >= 0) || !std::isfinite(P_(i, i)))
            throw NumericalError(std::string(where) + ": covariance P(" + std::to_string(i) + "," +
                                 std::to_string(i) + ") = " + std::to_string(P_(i, i)) +
                                 " is negative or not finite");
    }
}

}  // namespace dekf::backend
