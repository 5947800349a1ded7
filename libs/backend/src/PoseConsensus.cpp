#include <dekf/backend/PoseConsensus.h>
#include <dekf/backend/Se3Models.h>
#include <dekf/core/Trajectory.h>

#include <Eigen/Cholesky>
#include <cmath>
#include <random>

namespace dekf::backend
{
namespace
{
/// A match in the robot frame: q = T_robot_sensor z, and its covariance there.
struct RobotFrameMatch
{
    Eigen::Vector3d q;
    Eigen::Matrix3d Rq;
    const ConsensusMatch* m;
};

Eigen::Matrix3d yawRotation(double th)
{
    return Eigen::AngleAxisd(th, Eigen::Vector3d::UnitZ()).toRotationMatrix();
}

/// Squared Mahalanobis residual of match `r` under robot pose x, and (optionally) the residual,
/// its information and the Jacobian of the predicted world point.
double residual2(const RobotFrameMatch& r, const Eigen::Vector3d& x, Eigen::Vector3d* e = nullptr,
                 Eigen::Matrix3d* W = nullptr, Eigen::Matrix3d* J = nullptr)
{
    const double c = std::cos(x[2]), s = std::sin(x[2]);
    const Eigen::Vector3d w(x[0] + c * r.q.x() - s * r.q.y(), x[1] + s * r.q.x() + c * r.q.y(),
                            r.q.z());
    const Eigen::Matrix3d Rz = yawRotation(x[2]);
    const Eigen::Matrix3d S = Rz * r.Rq * Rz.transpose() + r.m->P_l;
    const Eigen::Vector3d d = r.m->l - w;
    const Eigen::LLT<Eigen::Matrix3d> llt(S);
    const double d2 = d.dot(llt.solve(d));
    if (e) *e = d;
    if (W) *W = llt.solve(Eigen::Matrix3d::Identity());
    if (J)
    {
        *J << 1, 0, -s * r.q.x() - c * r.q.y(),  //
            0, 1, c * r.q.x() - s * r.q.y(),     //
            0, 0, 0;
    }
    return d2;
}

/// Matches whose residual under x (residual2 of the pose kind) is inside gate2.
template <class Pose, class Residual2>
size_t countInliersBy(const std::vector<RobotFrameMatch>& ms, const Pose& x, double gate2,
                      Residual2 residual2_of, std::vector<bool>* inlier)
{
    size_t n = 0;
    if (inlier) inlier->assign(ms.size(), false);
    for (size_t i = 0; i < ms.size(); ++i)
    {
        const bool in = residual2_of(ms[i], x) <= gate2;
        n += in;
        if (inlier) (*inlier)[i] = in;
    }
    return n;
}

size_t countInliers(const std::vector<RobotFrameMatch>& ms, const Eigen::Vector3d& x, double gate2,
                    std::vector<bool>* inlier = nullptr)
{
    return countInliersBy(
        ms, x, gate2,
        [](const RobotFrameMatch& r, const Eigen::Vector3d& p) { return residual2(r, p); }, inlier);
}

/// The consensus' least size for n matches: min_inliers and min_share of them.
size_t neededInliers(size_t n, const ConsensusParams& p)
{
    return std::max<size_t>(static_cast<size_t>(std::max(p.min_inliers, 0)),
                            static_cast<size_t>(std::ceil(p.min_share * n)));
}

/// The matches with their observations in the robot frame.
std::vector<RobotFrameMatch> inRobotFrame(const Eigen::Isometry3d& T_robot_sensor,
                                          const std::vector<ConsensusMatch>& matches)
{
    const Eigen::Matrix3d Rrs = T_robot_sensor.rotation();
    std::vector<RobotFrameMatch> ms;
    ms.reserve(matches.size());
    for (const auto& m : matches)
        ms.push_back({T_robot_sensor * m.z, Rrs * m.R * Rrs.transpose(), &m});
    return ms;
}

/// The planar pose that maps robot-frame points a, b onto world points A, B (x, y only).
bool twoPointPose(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& A,
                  const Eigen::Vector3d& B, double min_dist, Eigen::Vector3d& x)
{
    const Eigen::Vector2d ab = (b - a).head<2>(), AB = (B - A).head<2>();
    if (ab.norm() < min_dist || AB.norm() < min_dist) return false;
    const double th = std::atan2(AB.y(), AB.x()) - std::atan2(ab.y(), ab.x());
    const Eigen::Matrix2d R = Eigen::Rotation2Dd(th).toRotationMatrix();
    const Eigen::Vector2d t =
        0.5 * (A.head<2>() + B.head<2>()) - R * 0.5 * (a.head<2>() + b.head<2>());
    x << t.x(), t.y(), std::atan2(std::sin(th), std::cos(th));
    return true;
}
}  // namespace

PoseConsensus findPoseConsensus(const Eigen::Vector3d& x_pred,
                                const Eigen::Isometry3d& T_robot_sensor,
                                const std::vector<ConsensusMatch>& matches,
                                const ConsensusParams& p, uint64_t seed)
{
    PoseConsensus out;
    out.pose = x_pred;
    out.inlier.assign(matches.size(), false);
    const size_t n = matches.size();
    const size_t need = neededInliers(n, p);
    if (n < 2 || n < need) return out;

    const std::vector<RobotFrameMatch> ms = inRobotFrame(T_robot_sensor, matches);
    const double gate2 = core::chi2Quantile(p.inlier_probability, 3);

    // Hypotheses: the filter's pose, then two-point fits (all pairs when few).
    Eigen::Vector3d best = x_pred;
    size_t best_n = countInliers(ms, x_pred, gate2);
    auto tryPair = [&](size_t i, size_t j)
    {
        Eigen::Vector3d x;
        if (!twoPointPose(ms[i].q, ms[j].q, ms[i].m->l, ms[j].m->l, p.min_pair_distance_m, x))
            return;
        const size_t k = countInliers(ms, x, gate2);
        if (k > best_n)
        {
            best_n = k;
            best = x;
        }
    };
    const size_t pairs = n * (n - 1) / 2;
    if (pairs <= static_cast<size_t>(std::max(p.iterations, 0)))
    {
        for (size_t i = 0; i < n; ++i)
            for (size_t j = i + 1; j < n; ++j) tryPair(i, j);
    }
    else
    {
        std::mt19937_64 rng(seed);
        std::uniform_int_distribution<size_t> pick(0, n - 1);
        for (int it = 0; it < p.iterations; ++it)
        {
            const size_t i = pick(rng), j = pick(rng);
            if (i != j) tryPair(std::min(i, j), std::max(i, j));
        }
    }

    // Refit over the inliers (Gauss-Newton on the planar pose), re-selecting them each step.
    std::vector<bool> in;
    Eigen::Matrix3d info = Eigen::Matrix3d::Zero();
    for (int it = 0; it <= p.refine_iterations; ++it)
    {
        countInliers(ms, best, gate2, &in);
        Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
        Eigen::Vector3d g = Eigen::Vector3d::Zero();
        for (size_t i = 0; i < n; ++i)
        {
            if (!in[i]) continue;
            Eigen::Vector3d e;
            Eigen::Matrix3d W, J;
            residual2(ms[i], best, &e, &W, &J);
            H += J.transpose() * W * J;
            g += J.transpose() * W * e;
        }
        info = H;
        if (it == p.refine_iterations) break;
        const Eigen::LDLT<Eigen::Matrix3d> ldlt(H);
        if (ldlt.info() != Eigen::Success || !(std::abs(H.determinant()) > 1e-12)) break;
        best += ldlt.solve(g);
        best[2] = std::atan2(std::sin(best[2]), std::cos(best[2]));
    }
    out.inliers = countInliers(ms, best, gate2, &out.inlier);
    out.pose = best;
    if (std::abs(info.determinant()) > 1e-12) out.cov = info.inverse();
    out.confirmed = out.inliers >= need;
    return out;
}

namespace
{
/// Squared Mahalanobis residual of a robot-frame match under the 6-DoF pose x, with
/// (optionally) the residual l - x q, its information and the Jacobian of x q over the error.
double residual2Se3(const RobotFrameMatch& r, const Pose3& x, Eigen::Vector3d* e = nullptr,
                    Eigen::Matrix3d* W = nullptr, Mat36* J = nullptr)
{
    const Eigen::Matrix3d& R = x.linear();
    const Eigen::Matrix3d S = R * r.Rq * R.transpose() + r.m->P_l;
    const Eigen::Vector3d d = r.m->l - x * r.q;
    const Eigen::LLT<Eigen::Matrix3d> llt(S);
    if (e) *e = d;
    if (W) *W = llt.solve(Eigen::Matrix3d::Identity());
    if (J)
    {
        J->leftCols<3>().setIdentity();
        J->rightCols<3>() = -R * skew(r.q);
    }
    return d.dot(llt.solve(d));
}

size_t countInliersSe3(const std::vector<RobotFrameMatch>& ms, const Pose3& x, double gate2,
                       std::vector<bool>* inlier = nullptr)
{
    return countInliersBy(
        ms, x, gate2, [](const RobotFrameMatch& r, const Pose3& p) { return residual2Se3(r, p); },
        inlier);
}

/// The rigid pose mapping three robot-frame points onto their landmarks; false when either
/// triangle is too small to fix a rotation (a side under min_dist, or nearly collinear).
bool threePointPose(const RobotFrameMatch& a, const RobotFrameMatch& b, const RobotFrameMatch& c,
                    double min_dist, Pose3& x)
{
    const auto fixes =
        [&](const Eigen::Vector3d& p, const Eigen::Vector3d& q, const Eigen::Vector3d& r)
    {
        const Eigen::Vector3d u = q - p, v = r - p;
        return u.norm() >= min_dist && v.norm() >= min_dist && (r - q).norm() >= min_dist &&
               u.cross(v).norm() >= min_dist * std::max(u.norm(), v.norm());
    };
    if (!fixes(a.q, b.q, c.q) || !fixes(a.m->l, b.m->l, c.m->l)) return false;
    const std::vector<Eigen::Vector3d> src{a.q, b.q, c.q}, dst{a.m->l, b.m->l, c.m->l};
    const core::RigidAlignment al = core::alignRigid(src, dst);
    x = Pose3::Identity();
    x.linear() = al.R;
    x.translation() = al.t;
    return x.matrix().allFinite();
}
}  // namespace

PoseConsensus findPoseConsensusSe3(const Pose3& x_pred, const Eigen::Isometry3d& T_robot_sensor,
                                   const std::vector<ConsensusMatch>& matches,
                                   const ConsensusParams& p, uint64_t seed)
{
    PoseConsensus out;
    out.T = x_pred;
    out.pose = planarFromPose(x_pred);
    out.inlier.assign(matches.size(), false);
    const size_t n = matches.size();
    const size_t need = neededInliers(n, p);
    // Three points fix a 6-DoF pose: one more is needed to test it.
    if (n < 4 || n < need) return out;

    const std::vector<RobotFrameMatch> ms = inRobotFrame(T_robot_sensor, matches);
    const double gate2 = core::chi2Quantile(p.inlier_probability, 3);

    Pose3 best = x_pred;
    size_t best_n = countInliersSe3(ms, x_pred, gate2);
    std::mt19937_64 rng(seed);
    std::uniform_int_distribution<size_t> pick(0, n - 1);
    for (int it = 0; it < p.iterations; ++it)
    {
        const size_t i = pick(rng), j = pick(rng), k = pick(rng);
        if (i == j || j == k || i == k) continue;
        Pose3 x;
        if (!threePointPose(ms[i], ms[j], ms[k], p.min_pair_distance_m, x)) continue;
        const size_t c = countInliersSe3(ms, x, gate2);
        if (c > best_n)
        {
            best_n = c;
            best = x;
        }
    }

    std::vector<bool> in;
    Mat6 info = Mat6::Zero();
    for (int it = 0; it <= p.refine_iterations; ++it)
    {
        countInliersSe3(ms, best, gate2, &in);
        Mat6 H = Mat6::Zero();
        Vec6 g = Vec6::Zero();
        for (size_t i = 0; i < n; ++i)
        {
            if (!in[i]) continue;
            Eigen::Vector3d e;
            Eigen::Matrix3d W;
            Mat36 J;
            residual2Se3(ms[i], best, &e, &W, &J);
            H += J.transpose() * W * J;
            g += J.transpose() * W * e;
        }
        info = H;
        if (it == p.refine_iterations) break;
        const Eigen::LDLT<Mat6> ldlt(H);
        if (ldlt.info() != Eigen::Success || !(std::abs(H.determinant()) > 1e-12)) break;
        best = retractSe3(best, ldlt.solve(g));
    }
    out.inliers = countInliersSe3(ms, best, gate2, &out.inlier);
    out.T = best;
    out.pose = planarFromPose(best);
    if (std::abs(info.determinant()) > 1e-12) out.cov6 = info.inverse();
    out.confirmed = out.inliers >= need;
    return out;
}

}  // namespace dekf::backend
