/// \file VisualOdometry.cpp
/// Frame-to-frame RGB-D motion from feature matches (see VisualOdometry.h).

#include <dekf/core/SO3.h>
#include <dekf/core/Trajectory.h>
#include <dekf/frontend/rgbd/VisualOdometry.h>

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <opencv2/features2d.hpp>

#include <algorithm>
#include <cmath>
#include <random>

namespace dekf::frontend
{
VisualOdometryParams VisualOdometryParams::load(const core::Config& cfg, const std::string& s)
{
    VisualOdometryParams p;
    DEKF_LOAD(cfg, s, p, match_ratio);
    DEKF_LOAD(cfg, s, p, ransac_iterations);
    DEKF_LOAD(cfg, s, p, inlier_probability);
    DEKF_LOAD(cfg, s, p, min_inliers);
    DEKF_LOAD(cfg, s, p, min_inlier_ratio);
    DEKF_LOAD(cfg, s, p, refine_iterations);
    DEKF_LOAD(cfg, s, p, max_translation_m);
    DEKF_LOAD(cfg, s, p, max_rotation_deg);
    core::checkRange(cfg, s, "match_ratio", p.match_ratio, 1e-3, 1.0);
    core::checkRange(cfg, s, "ransac_iterations", p.ransac_iterations, 1, 100000);
    if (!(p.inlier_probability > 0 && p.inlier_probability < 1))
        cfg.fail(s, "inlier_probability", "violates 0 < inlier_probability < 1");
    core::checkRange(cfg, s, "min_inliers", p.min_inliers, 3, 100000);
    core::checkRange(cfg, s, "min_inlier_ratio", p.min_inlier_ratio, 0.0, 1.0);
    core::checkRange(cfg, s, "refine_iterations", p.refine_iterations, 0, 100);
    core::checkPositive(cfg, s, "max_translation_m", p.max_translation_m);
    core::checkRange(cfg, s, "max_rotation_deg", p.max_rotation_deg, 1e-3, 180.0);
    return p;
}

namespace
{
using core::expSO3;
using core::skew;

/// Rigid transform (no scale) taking `src` onto `dst` in the least-squares sense.
Eigen::Isometry3d fitRigid(const Eigen::Matrix3Xd& src, const Eigen::Matrix3Xd& dst)
{
    const core::RigidAlignment a = core::alignRigid(src, dst);
    Eigen::Isometry3d out = Eigen::Isometry3d::Identity();
    out.linear() = a.R;
    out.translation() = a.t;
    return out;
}

struct Match
{
    int prev = -1, cur = -1;
    float distance = 0;
};

/// One-to-one ratio-test matches of the current frame's descriptors to the previous frame's.
std::vector<Match> matchFrames(const VoFrame& prev, const VoFrame& cur, double ratio)
{
    std::vector<Match> out;
    if (prev.size() < 2 || cur.size() < 1) return out;
    cv::BFMatcher matcher(cur.norm, false);
    std::vector<std::vector<cv::DMatch>> knn;
    matcher.knnMatch(cur.descriptors, prev.descriptors, knn, 2);
    // Best current feature per previous feature (one-to-one).
    std::vector<int> best(prev.size(), -1);
    std::vector<float> best_d(prev.size(), 0.0f);
    for (const auto& k : knn)
    {
        if (k.size() < 2) continue;
        if (!(k[0].distance < ratio * k[1].distance)) continue;
        const int j = k[0].trainIdx;
        if (best[static_cast<size_t>(j)] < 0 || k[0].distance < best_d[static_cast<size_t>(j)])
        {
            best[static_cast<size_t>(j)] = k[0].queryIdx;
            best_d[static_cast<size_t>(j)] = k[0].distance;
        }
    }
    for (size_t j = 0; j < best.size(); ++j)
        if (best[j] >= 0) out.push_back({static_cast<int>(j), best[j], best_d[j]});
    return out;
}
}  // namespace

VoEstimate VisualOdometry::estimate(const VoFrame& prev, const VoFrame& cur, uint64_t seed) const
{
    VoEstimate e;
    const std::vector<Match> m = matchFrames(prev, cur, p_.match_ratio);
    e.matches = m.size();
    const size_t n = m.size();
    if (n < static_cast<size_t>(std::max(3, p_.min_inliers)))
    {
        e.why = std::to_string(n) + " matches between the frames (need " +
                std::to_string(p_.min_inliers) + ")";
        return e;
    }
    const double gate = core::chi2Quantile(p_.inlier_probability, 3);

    // Per match: points and the inverse of the summed covariances (the rotation between
    // consecutive frames is small enough for RANSAC's test; the refinement uses the exact one).
    std::vector<Eigen::Vector3d> a(n), b(n);  // a: previous frame, b: current frame
    std::vector<Eigen::Matrix3d> Sinv(n);
    for (size_t i = 0; i < n; ++i)
    {
        a[i] = prev.p[static_cast<size_t>(m[i].prev)];
        b[i] = cur.p[static_cast<size_t>(m[i].cur)];
        Sinv[i] =
            (prev.cov[static_cast<size_t>(m[i].prev)] + cur.cov[static_cast<size_t>(m[i].cur)])
                .inverse();
    }
    auto inliersOf = [&](const Eigen::Isometry3d& T, std::vector<int>& idx)
    {
        idx.clear();
        for (size_t i = 0; i < n; ++i)
        {
            const Eigen::Vector3d r = a[i] - T * b[i];
            if (r.dot(Sinv[i] * r) < gate) idx.push_back(static_cast<int>(i));
        }
    };

    // RANSAC over three-point hypotheses.
    std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ull + 1);
    std::uniform_int_distribution<size_t> pick(0, n - 1);
    std::vector<int> best, cand;
    Eigen::Isometry3d T_best = Eigen::Isometry3d::Identity();
    Eigen::Matrix3Xd src(3, 3), dst(3, 3);
    for (int it = 0; it < p_.ransac_iterations; ++it)
    {
        const size_t i0 = pick(rng), i1 = pick(rng), i2 = pick(rng);
        if (i0 == i1 || i0 == i2 || i1 == i2) continue;
        // Degenerate (nearly collinear or coincident) samples give no rotation.
        const double area = (b[i1] - b[i0]).cross(b[i2] - b[i0]).norm();
        if (area < 1e-4) continue;
        src << b[i0], b[i1], b[i2];
        dst << a[i0], a[i1], a[i2];
        const Eigen::Isometry3d T = fitRigid(src, dst);
        inliersOf(T, cand);
        if (cand.size() > best.size())
        {
            best.swap(cand);
            T_best = T;
        }
    }
    if (best.size() < 3)
    {
        e.why = "no consistent rigid motion among " + std::to_string(n) + " matches";
        return e;
    }
    // Closed-form refit on the RANSAC inliers.
    {
        Eigen::Matrix3Xd s(3, best.size()), d(3, best.size());
        for (size_t k = 0; k < best.size(); ++k)
        {
            s.col(static_cast<Eigen::Index>(k)) = b[static_cast<size_t>(best[k])];
            d.col(static_cast<Eigen::Index>(k)) = a[static_cast<size_t>(best[k])];
        }
        T_best = fitRigid(s, d);
        inliersOf(T_best, best);
    }

    // Gauss-Newton on the Mahalanobis residuals r = a - (R b + t), Sigma = Ca + R Cb R^T, left
    // perturbation R <- exp(phi) R, t <- t + rho (the prediction R b + t moves by
    // -[R b]x phi + rho).
    Eigen::Matrix3d R = T_best.linear();
    Eigen::Vector3d t = T_best.translation();
    Eigen::Matrix<double, 6, 6> H = Eigen::Matrix<double, 6, 6>::Zero();
    double chi2 = 0;
    std::vector<int> in = best;
    for (int iter = 0; iter <= p_.refine_iterations; ++iter)
    {
        H.setZero();
        Eigen::Matrix<double, 6, 1> g = Eigen::Matrix<double, 6, 1>::Zero();
        chi2 = 0;
        std::vector<int> next;
        next.reserve(n);
        for (size_t i = 0; i < n; ++i)
        {
            const Eigen::Vector3d Rb = R * b[i];
            const Eigen::Vector3d r = a[i] - (Rb + t);
            const Eigen::Matrix3d S = prev.cov[static_cast<size_t>(m[i].prev)] +
                                      R * cur.cov[static_cast<size_t>(m[i].cur)] * R.transpose();
            const Eigen::Matrix3d W = S.inverse();
            const double d2 = r.dot(W * r);
            if (!(d2 < gate)) continue;
            next.push_back(static_cast<int>(i));
            Eigen::Matrix<double, 3, 6> J;  // d r / d (phi, rho)
            J.leftCols<3>() = skew(Rb);
            J.rightCols<3>() = -Eigen::Matrix3d::Identity();
            H.noalias() += J.transpose() * W * J;
            g.noalias() += J.transpose() * W * r;
            chi2 += d2;
        }
        in.swap(next);
        if (in.size() < 3) break;
        if (iter == p_.refine_iterations) break;  // H, chi2 and inliers at the final estimate
        const Eigen::Matrix<double, 6, 1> dx = H.ldlt().solve(-g);
        if (!dx.allFinite()) break;
        R = expSO3(dx.head<3>()) * R;
        t = t + dx.tail<3>();
    }
    e.inliers = in.size();
    const double ratio = static_cast<double>(in.size()) / static_cast<double>(n);
    if (in.size() < static_cast<size_t>(p_.min_inliers) || ratio < p_.min_inlier_ratio)
    {
        e.why = std::to_string(in.size()) + " inliers of " + std::to_string(n) + " matches (need " +
                std::to_string(p_.min_inliers) + " and " +
                std::to_string(static_cast<int>(100 * p_.min_inlier_ratio)) + " %)";
        return e;
    }
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    // Re-orthonormalise the rotation after the Gauss-Newton steps.
    T.linear() = Eigen::Quaterniond(R).normalized().toRotationMatrix();
    T.translation() = t;
    const double rot_deg = Eigen::AngleAxisd(T.linear()).angle() * 180.0 / M_PI;
    if (!(t.norm() <= p_.max_translation_m) || !(rot_deg <= p_.max_rotation_deg))
    {
        e.why = "implausible motion (" + std::to_string(t.norm()) + " m, " +
                std::to_string(rot_deg) + " deg in one frame)";
        return e;
    }
    const double dof = std::max(1.0, 3.0 * static_cast<double>(in.size()) - 6.0);
    e.chi2_per_dof = chi2 / dof;
    // H is the information of (phi, rho) with R <- exp(phi) R, t <- t + rho; the SE(3) left
    // perturbation exp(xi) T has rho_se3 = rho + [t]x phi.
    Eigen::Matrix<double, 6, 6> M = Eigen::Matrix<double, 6, 6>::Identity();
    M.bottomLeftCorner<3, 3>() = skew(t);
    Eigen::Matrix<double, 6, 6> C =
        M * H.ldlt().solve(Eigen::Matrix<double, 6, 6>::Identity()) * M.transpose();
    // The point covariances may be optimistic: never report less than the residuals show.
    C *= std::max(1.0, e.chi2_per_dof);
    C = 0.5 * (C + C.transpose());
    if (!C.allFinite() || !T.matrix().allFinite())
    {
        e.why = "degenerate geometry (information matrix not invertible)";
        return e;
    }
    e.T_prev_cur = T;
    e.cov = C;
    e.ok = true;
    return e;
}

PlanarMotion planarRobotMotion(const Eigen::Isometry3d& T_rc, const Eigen::Isometry3d& T_c,
                               const Eigen::Matrix<double, 6, 6>& cov_c)
{
    PlanarMotion out;
    out.T_robot = T_rc * T_c * T_rc.inverse();
    // Left perturbation in the camera frame maps to the robot frame through the adjoint of
    // T_rc: xi_r = Ad(T_rc) xi_c, Ad = [R 0; [t]x R  R] for xi = (phi, rho).
    Eigen::Matrix<double, 6, 6> Ad = Eigen::Matrix<double, 6, 6>::Zero();
    const Eigen::Matrix3d Rr = T_rc.linear();
    Ad.topLeftCorner<3, 3>() = Rr;
    Ad.bottomRightCorner<3, 3>() = Rr;
    Ad.bottomLeftCorner<3, 3>() = skew(T_rc.translation()) * Rr;
    const Eigen::Matrix<double, 6, 6> Cr = Ad * cov_c * Ad.transpose();
    // (x, y, yaw) of exp(xi) T: translation moves by phi x t + rho, yaw by phi_z.
    const Eigen::Vector3d tr = out.T_robot.translation();
    Eigen::Matrix<double, 3, 6> J = Eigen::Matrix<double, 3, 6>::Zero();
    const Eigen::Matrix3d St = -skew(tr);
    J.block<2, 3>(0, 0) = St.topRows<2>();
    J(0, 3) = 1;
    J(1, 4) = 1;
    J(2, 2) = 1;
    out.cov = J * Cr * J.transpose();
    out.cov = 0.5 * (out.cov + out.cov.transpose());
    const Eigen::Matrix3d Rm = out.T_robot.linear();
    out.delta = Eigen::Vector3d(tr.x(), tr.y(), std::atan2(Rm(1, 0), Rm(0, 0)));
    // The same error as (e_t, e_phi): exp(xi) T has R Exp(R^T phi) and t + rho - [t]x phi.
    Eigen::Matrix<double, 6, 6> J6 = Eigen::Matrix<double, 6, 6>::Zero();
    J6.topLeftCorner<3, 3>() = St;
    J6.topRightCorner<3, 3>().setIdentity();
    J6.bottomLeftCorner<3, 3>() = Rm.transpose();
    out.cov6 = J6 * Cr * J6.transpose();
    out.cov6 = 0.5 * (out.cov6 + out.cov6.transpose());
    out.delta6 << tr, core::logSO3(Rm);
    return out;
}

}  // namespace dekf::frontend
