#include <dekf/backend/Se3Models.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace dekf::backend
{
Pose3 retractSe3(const Pose3& x, const Vec6& delta)
{
    Pose3 out = Pose3::Identity();
    out.translation() = x.translation() + delta.head<3>();
    out.linear() = x.linear() * expSO3(delta.tail<3>());
    return out;
}

Vec6 localSe3(const Pose3& a, const Pose3& b)
{
    Vec6 d;
    d.head<3>() = b.translation() - a.translation();
    d.tail<3>() = logSO3(a.linear().transpose() * b.linear());
    return d;
}

Mat6 resetJacobianSe3(const Vec6& delta)
{
    Mat6 G = Mat6::Identity();
    G.bottomRightCorner<3, 3>() -= 0.5 * skew(delta.tail<3>());
    return G;
}

Mat3 rightJacobianSO3(const Vec3& phi)
{
    const double a = phi.norm();
    const Mat3 K = skew(phi);
    if (a < 1e-6) return Mat3::Identity() - 0.5 * K + K * K / 6.0;
    return Mat3::Identity() - (1.0 - std::cos(a)) / (a * a) * K +
           (a - std::sin(a)) / (a * a * a) * K * K;
}

Pose3 poseFromPlanar(const Vec3& x)
{
    Pose3 p = Pose3::Identity();
    p.linear() = Eigen::AngleAxisd(x[2], Vec3::UnitZ()).toRotationMatrix();
    p.translation() = Vec3(x[0], x[1], 0);
    return p;
}

Vec3 planarFromPose(const Pose3& T)
{
    const Mat3& R = T.linear();
    return Vec3(T.translation().x(), T.translation().y(), std::atan2(R(1, 0), R(0, 0)));
}

Pose3 toPose3(const mrpt::poses::CPose3D& p)
{
    Pose3 out = Pose3::Identity();
    out.linear() = p.getRotationMatrix().asEigen();
    out.translation() = Vec3(p.x(), p.y(), p.z());
    return out;
}

Pose3 composeSe3(const Pose3& x, const Vec6& u, Mat6* F_x, Mat6* F_u)
{
    const Mat3& R = x.linear();
    const Vec3 d_t = u.head<3>();
    const Mat3 dR = expSO3(u.tail<3>());
    Pose3 out = Pose3::Identity();
    out.translation() = x.translation() + R * d_t;
    out.linear() = R * dR;
    // t'_true = t' + delta_t - R [d_t]x delta_theta + R e_t;
    // R'_true = R' Exp(dR^T delta_theta + e_phi).
    if (F_x)
    {
        F_x->setIdentity();
        F_x->topRightCorner<3, 3>() = -R * skew(d_t);
        F_x->bottomRightCorner<3, 3>() = dR.transpose();
    }
    if (F_u)
    {
        F_u->setZero();
        F_u->topLeftCorner<3, 3>() = R;
        F_u->bottomRightCorner<3, 3>().setIdentity();
    }
    return out;
}

Vec3 pointInSensorSe3(const Pose3& x, const Vec3& p_world, const mrpt::poses::CPose3D& T_rs,
                      Mat36* H_x, Mat3* H_l)
{
    const Mat3 R_s = T_rs.getRotationMatrix().asEigen();
    const Vec3 t_s(T_rs.x(), T_rs.y(), T_rs.z());
    const Mat3 Rt = x.linear().transpose();
    // Robot frame: p_r = R^T (p_w - t); perturbed: p_r - R^T delta_t + [p_r]x delta_theta.
    const Vec3 p_r = Rt * (p_world - x.translation());
    const Vec3 z = R_s.transpose() * (p_r - t_s);
    if (H_x)
    {
        H_x->leftCols<3>() = -R_s.transpose() * Rt;
        H_x->rightCols<3>() = R_s.transpose() * skew(p_r);
    }
    if (H_l) *H_l = R_s.transpose() * Rt;
    return z;
}

Vec3 pointInSensorSe3Inverse(const Pose3& x, const Vec3& z, const mrpt::poses::CPose3D& T_rs,
                             Mat36* G_x, Mat3* G_z)
{
    const Mat3 R_s = T_rs.getRotationMatrix().asEigen();
    const Vec3 t_s(T_rs.x(), T_rs.y(), T_rs.z());
    // p_w = t + R v with v the point in the robot frame; perturbed:
    // p_w + delta_t - R [v]x delta_theta.
    const Vec3 v = t_s + R_s * z;
    const Vec3 p = x.translation() + x.linear() * v;
    if (G_x)
    {
        G_x->leftCols<3>().setIdentity();
        G_x->rightCols<3>() = -x.linear() * skew(v);
    }
    if (G_z) *G_z = x.linear() * R_s;
    return p;
}

namespace
{
void requirePoints(core::ObservationModel m)
{
    if (m != core::ObservationModel::Point3D)
        throw std::invalid_argument("pose = se3 observes 3-D points only (not range-bearing)");
}
}  // namespace

Eigen::VectorXd predictObservationSe3(core::ObservationModel m, const Pose3& x,
                                      const Eigen::VectorXd& l, const mrpt::poses::CPose3D& T_rs,
                                      Eigen::MatrixXd* H_x, Eigen::MatrixXd* H_l)
{
    requirePoints(m);
    Mat36 Hx;
    Mat3 Hl;
    const Vec3 z = pointInSensorSe3(x, Vec3(l[0], l[1], l[2]), T_rs, &Hx, &Hl);
    if (H_x) *H_x = Hx;
    if (H_l) *H_l = Hl;
    return z;
}

Eigen::VectorXd inverseObservationSe3(core::ObservationModel m, const Pose3& x,
                                      const Eigen::VectorXd& z, const mrpt::poses::CPose3D& T_rs,
                                      Eigen::MatrixXd* G_x, Eigen::MatrixXd* G_z)
{
    requirePoints(m);
    Mat36 Gx;
    Mat3 Gz;
    const Vec3 p = pointInSensorSe3Inverse(x, Vec3(z[0], z[1], z[2]), T_rs, &Gx, &Gz);
    if (G_x) *G_x = Gx;
    if (G_z) *G_z = Gz;
    return p;
}

}  // namespace dekf::backend
