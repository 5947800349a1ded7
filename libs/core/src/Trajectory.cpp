#include <dekf/core/Json.h>
#include <dekf/core/Trajectory.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <boost/math/distributions/chi_squared.hpp>
#include <boost/math/distributions/students_t.hpp>
#include <cmath>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace dekf::core
{
double StampedPose::yaw() const
{
    const Eigen::Matrix3d R = q.toRotationMatrix();
    return std::atan2(R(1, 0), R(0, 0));
}

StampedPose stampedPose(double t, const Eigen::Isometry3d& T)
{
    StampedPose p;
    p.t = t;
    p.p = T.translation();
    p.q = Eigen::Quaterniond(T.linear()).normalized();
    return p;
}

Eigen::Isometry3d isometryOf(const StampedPose& p)
{
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = p.q.normalized().toRotationMatrix();
    T.translation() = p.p;
    return T;
}

StampedPose planarPose(double t, double x, double y, double theta)
{
    StampedPose s;
    s.t = t;
    s.p = Eigen::Vector3d(x, y, 0);
    s.q = Eigen::Quaterniond(Eigen::AngleAxisd(theta, Eigen::Vector3d::UnitZ()));
    return s;
}

Trajectory readTum(const std::string& path)
{
    std::ifstream f(path);
    if (!f) throw std::runtime_error("cannot read trajectory '" + path + "'");
    Trajectory out;
    std::string line;
    size_t n = 0;
    while (std::getline(f, line))
    {
        ++n;
        if (line.empty() || line[0] == '#') continue;
        std::istringstream in(line);
        double v[8];
        for (double& x : v)
            if (!(in >> x))
                throw std::runtime_error(path + ":" + std::to_string(n) +
                                         ": expected 8 numbers (TUM format)");
        for (double x : v)
            if (!std::isfinite(x))
                throw std::runtime_error(path + ":" + std::to_string(n) + ": non-finite value");
        StampedPose s;
        s.t = v[0];
        s.p = Eigen::Vector3d(v[1], v[2], v[3]);
        s.q = Eigen::Quaterniond(v[7], v[4], v[5], v[6]);
        if (std::abs(s.q.norm() - 1.0) > 1e-3)
            throw std::runtime_error(path + ":" + std::to_string(n) + ": quaternion not unit");
        s.q.normalize();
        out.push_back(s);
    }
    return out;
}

std::string formatTumLine(const StampedPose& p)
{
    char b[256];
    std::snprintf(b, sizeof(b), "%.9f %.6f %.6f %.6f %.9f %.9f %.9f %.9f", p.t, p.p.x(), p.p.y(),
                  p.p.z(), p.q.x(), p.q.y(), p.q.z(), p.q.w());
    return b;
}

void writeTum(const std::string& path, const Trajectory& traj)
{
    std::ostringstream f;
    f << "# timestamp tx ty tz qx qy qz qw\n";
    for (const auto& p : traj) f << formatTumLine(p) << "\n";
    writeFileAtomic(path, f.str());
}

std::vector<std::pair<size_t, size_t>> associateByTime(const Trajectory& est, const Trajectory& ref,
                                                       double max_dt_s)
{
    std::vector<std::pair<size_t, size_t>> pairs;
    size_t j = 0;
    for (size_t i = 0; i < est.size(); ++i)
    {
        while (j + 1 < ref.size() &&
               std::abs(ref[j + 1].t - est[i].t) <= std::abs(ref[j].t - est[i].t))
            ++j;
        if (!ref.empty() && std::abs(ref[j].t - est[i].t) <= max_dt_s) pairs.emplace_back(i, j);
    }
    return pairs;
}

std::vector<std::pair<size_t, size_t>> associateOneToOne(const std::vector<double>& a,
                                                         const std::vector<double>& b,
                                                         double max_dt_s)
{
    std::vector<size_t> b_order(b.size());
    for (size_t j = 0; j < b.size(); ++j) b_order[j] = j;
    std::stable_sort(b_order.begin(), b_order.end(),
                     [&](size_t x, size_t y) { return b[x] < b[y]; });
    struct Candidate
    {
        double dt;
        size_t i, j;
    };
    std::vector<Candidate> cand;
    for (size_t i = 0; i < a.size(); ++i)
    {
        auto it = std::lower_bound(b_order.begin(), b_order.end(), a[i] - max_dt_s,
                                   [&](size_t j, double t) { return b[j] < t; });
        for (; it != b_order.end() && b[*it] <= a[i] + max_dt_s; ++it)
        {
            const double dt = std::abs(a[i] - b[*it]);
            if (dt <= max_dt_s) cand.push_back({dt, i, *it});
        }
    }
    std::sort(cand.begin(), cand.end(),
              [](const Candidate& x, const Candidate& y)
              {
                  if (x.dt != y.dt) return x.dt < y.dt;
                  if (x.i != y.i) return x.i < y.i;
                  return x.j < y.j;
              });
    std::vector<char> used_a(a.size(), 0), used_b(b.size(), 0);
    std::vector<std::pair<size_t, size_t>> out;
    for (const auto& c : cand)
    {
        if (used_a[c.i] || used_b[c.j]) continue;
        used_a[c.i] = used_b[c.j] = 1;
        out.emplace_back(c.i, c.j);
    }
    std::sort(out.begin(), out.end());
    return out;
}

std::optional<StampedPose> interpolatePose(const Trajectory& traj, double t)
{
    if (traj.empty() || t < traj.front().t || t > traj.back().t) return std::nullopt;
    const auto it = std::lower_bound(traj.begin(), traj.end(), t,
                                     [](const StampedPose& p, double x) { return p.t < x; });
    if (it->t == t) return *it;
    const StampedPose& b = *it;
    const StampedPose& a = *(it - 1);
    const double s = (t - a.t) / (b.t - a.t);
    StampedPose out;
    out.t = t;
    out.p = (1 - s) * a.p + s * b.p;
    out.q = a.q.slerp(s, b.q).normalized();
    return out;
}

RigidAlignment alignRigid(const std::vector<Eigen::Vector3d>& est,
                          const std::vector<Eigen::Vector3d>& ref)
{
    if (est.size() < 3) return {};
    Eigen::Matrix3Xd A(3, est.size()), B(3, ref.size());
    for (size_t i = 0; i < est.size(); ++i)
    {
        A.col(static_cast<Eigen::Index>(i)) = est[i];
        B.col(static_cast<Eigen::Index>(i)) = ref[i];
    }
    return alignRigid(A, B);
}

RigidAlignment alignRigid(const Eigen::Matrix3Xd& est, const Eigen::Matrix3Xd& ref)
{
    RigidAlignment a;
    if (est.cols() < 3) return a;
    const Eigen::Matrix4d T = Eigen::umeyama(est, ref, false);
    a.R = T.topLeftCorner<3, 3>();
    a.t = T.topRightCorner<3, 1>();
    return a;
}

TrajectoryErrors evaluateTrajectory(const Trajectory& est, const Trajectory& ref, double max_dt_s,
                                    size_t rpe_delta)
{
    TrajectoryErrors e;
    const auto pairs = associateByTime(est, ref, max_dt_s);
    e.matched = pairs.size();
    if (pairs.empty()) return e;
    std::vector<Eigen::Vector3d> a, b;
    for (const auto& [i, j] : pairs)
    {
        a.push_back(est[i].p);
        b.push_back(ref[j].p);
    }
    const RigidAlignment al = alignRigid(a, b);
    double ate = 0, un = 0, un2 = 0;
    for (size_t k = 0; k < a.size(); ++k)
    {
        ate += (al.R * a[k] + al.t - b[k]).squaredNorm();
        const double d = (a[k] - b[k]).norm();
        un += d;
        un2 += d * d;
    }
    e.ate_rmse_m = std::sqrt(ate / a.size());
    e.unaligned_mean_m = un / a.size();
    e.unaligned_rmse_m = std::sqrt(un2 / a.size());
    double rpe = 0;
    size_t nr = 0;
    for (size_t k = 0; k + rpe_delta < pairs.size(); ++k)
    {
        const auto& e0 = est[pairs[k].first];
        const auto& e1 = est[pairs[k + rpe_delta].first];
        const auto& r0 = ref[pairs[k].second];
        const auto& r1 = ref[pairs[k + rpe_delta].second];
        const Eigen::Vector3d de = e0.q.conjugate() * (e1.p - e0.p);
        const Eigen::Vector3d dr = r0.q.conjugate() * (r1.p - r0.p);
        rpe += (de - dr).squaredNorm();
        ++nr;
    }
    e.rpe_trans_m = nr ? std::sqrt(rpe / nr) : 0.0;
    return e;
}

namespace
{
Eigen::Isometry3d isometry(const StampedPose& p)
{
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = p.q.normalized().toRotationMatrix();
    T.translation() = p.p;
    return T;
}
}  // namespace

CameraTrajectoryErrors evaluateCameraTrajectory(const Trajectory& est, const Trajectory& ref,
                                                double max_dt_s, double rpe_window_s)
{
    CameraTrajectoryErrors e;
    std::vector<double> te, tr;
    for (const auto& p : est) te.push_back(p.t);
    for (const auto& p : ref) tr.push_back(p.t);
    const auto pairs = associateOneToOne(te, tr, max_dt_s);
    e.pairs = pairs.size();
    if (pairs.size() >= 3)
    {
        std::vector<Eigen::Vector3d> a, b;
        for (const auto& [i, j] : pairs)
        {
            a.push_back(est[i].p);
            b.push_back(ref[j].p);
        }
        const RigidAlignment al = alignRigid(a, b);
        double s = 0;
        for (size_t k = 0; k < a.size(); ++k) s += (al.R * a[k] + al.t - b[k]).squaredNorm();
        e.ate_rmse_m = std::sqrt(s / static_cast<double>(a.size()));
    }
    // RPE: pairs in estimate time order (associateOneToOne sorts by the estimate's index; the
    // estimate may not be time-sorted, so sort by time here).
    std::vector<std::pair<size_t, size_t>> by_time = pairs;
    std::stable_sort(by_time.begin(), by_time.end(),
                     [&](const auto& x, const auto& y) { return est[x.first].t < est[y.first].t; });
    const double tol = 0.1 * rpe_window_s;
    double st = 0, sr = 0;
    size_t l = 0;
    for (size_t k = 0; k < by_time.size(); ++k)
    {
        const double target = est[by_time[k].first].t + rpe_window_s;
        if (l < k) l = k;
        while (l + 1 < by_time.size() && std::abs(est[by_time[l + 1].first].t - target) <=
                                             std::abs(est[by_time[l].first].t - target))
            ++l;
        const double dt = est[by_time[l].first].t - est[by_time[k].first].t;
        if (l == k || !(dt > 0) || std::abs(dt - rpe_window_s) > tol) continue;
        const Eigen::Isometry3d P_ij =
            isometry(est[by_time[k].first]).inverse() * isometry(est[by_time[l].first]);
        const Eigen::Isometry3d Q_ij =
            isometry(ref[by_time[k].second]).inverse() * isometry(ref[by_time[l].second]);
        const Eigen::Isometry3d E = Q_ij.inverse() * P_ij;
        const Eigen::Quaterniond qE(E.rotation());
        const double angle = 2.0 * std::atan2(qE.vec().norm(), std::abs(qE.w()));
        st += std::pow(E.translation().norm() / dt, 2);
        sr += std::pow(angle * 180.0 / M_PI / dt, 2);
        ++e.rpe_windows;
    }
    if (e.rpe_windows > 0)
    {
        e.rpe_trans_m_per_s = std::sqrt(st / static_cast<double>(e.rpe_windows));
        e.rpe_rot_deg_per_s = std::sqrt(sr / static_cast<double>(e.rpe_windows));
    }
    return e;
}

SampleStats sampleStats(const std::vector<double>& v)
{
    SampleStats s;
    s.n = v.size();
    if (v.empty()) return s;
    double sum = 0;
    for (double x : v) sum += x;
    s.mean = sum / v.size();
    if (v.size() < 2) return s;
    double ss = 0;
    for (double x : v) ss += (x - s.mean) * (x - s.mean);
    s.stddev = std::sqrt(ss / (v.size() - 1));
    const boost::math::students_t t(static_cast<double>(v.size() - 1));
    s.ci95 = boost::math::quantile(boost::math::complement(t, 0.025)) * s.stddev /
             std::sqrt(static_cast<double>(v.size()));
    return s;
}

double chi2Quantile(double p, double dof)
{
    const boost::math::chi_squared d(dof);
    return boost::math::quantile(d, p);
}

}  // namespace dekf::core
