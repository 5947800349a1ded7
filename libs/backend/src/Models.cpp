#include <dekf/backend/Models.h>

#include <cmath>
#include <stdexcept>

namespace dekf::backend
{
double wrapAngle(double a)
{
    a = std::fmod(a + M_PI, 2 * M_PI);
    if (a <= 0) a += 2 * M_PI;
    return a - M_PI;
}

Vec3 composePose(const Vec3& x, const Vec3& u, Mat3* F_x, Mat3* F_u)
{
    const double c = std::cos(x[2]), s = std::sin(x[2]);
    Vec3 out(x[0] + c * u[0] - s * u[1], x[1] + s * u[0] + c * u[1], wrapAngle(x[2] + u[2]));
    if (F_x)
    {
        *F_x << 1, 0, -s * u[0] - c * u[1],  //
            0, 1, c * u[0] - s * u[1],       //
            0, 0, 1;
    }
    if (F_u)
    {
        *F_u << c, -s, 0,  //
            s, c, 0,       //
            0, 0, 1;
    }
    return out;
}

Vec3 wheelMotion(const Vec3& x, double ds_r, double ds_l, double b, Mat3* F_x, Mat32* F_w)
{
    // eq. 8: heading of the chord is theta + dtheta / 2 with dtheta = (ds_r - ds_l) / b.
    const double ds = 0.5 * (ds_r + ds_l);
    const double dth = (ds_r - ds_l) / b;
    const double a = x[2] + 0.5 * dth;
    const double c = std::cos(a), s = std::sin(a);
    Vec3 out(x[0] + ds * c, x[1] + ds * s, wrapAngle(x[2] + dth));
    if (F_x)
    {
        *F_x << 1, 0, -ds * s,  //
            0, 1, ds * c,       //
            0, 0, 1;
    }
    if (F_w)
    {
        // d/d ds_r: ds' = 1/2, a' = 1/(2b); d/d ds_l: ds' = 1/2, a' = -1/(2b).
        const double k = 0.5 / b;
        *F_w << 0.5 * c - ds * s * k, 0.5 * c + ds * s * k,  //
            0.5 * s + ds * c * k, 0.5 * s - ds * c * k,      //
            1.0 / b, -1.0 / b;
    }
    return out;
}

Vec3 wheelIncrement(double ds_r, double ds_l, double b)
{
    return wheelMotion(Vec3::Zero(), ds_r, ds_l, b);
}

Vec3 planarSensorPose(const mrpt::poses::CPose3D& T)
{
    return Vec3(T.x(), T.y(), T.yaw());
}

Vec2 rangeBearing(const Vec3& x, const Vec2& l, const Vec3& s, Mat23* H_x, Mat2* H_l)
{
    const double c = std::cos(x[2]), sn = std::sin(x[2]);
    // Sensor position in the world.
    const double sx = x[0] + c * s[0] - sn * s[1];
    const double sy = x[1] + sn * s[0] + c * s[1];
    const double dx = l[0] - sx, dy = l[1] - sy;
    const double q = dx * dx + dy * dy;
    const double r = std::sqrt(q);
    Vec2 z(r, wrapAngle(std::atan2(dy, dx) - x[2] - s[2]));
    if (H_x || H_l)
    {
        if (r < 1e-9) throw std::runtime_error("rangeBearing: landmark at the sensor position");
        // d(sx, sy)/dtheta
        const double dsx = -sn * s[0] - c * s[1];
        const double dsy = c * s[0] - sn * s[1];
        // dr/d(l) = (dx, dy)/r, db/d(l) = (-dy, dx)/q; d/d(sensor pos) is the negative.
        if (H_l) *H_l << dx / r, dy / r, -dy / q, dx / q;
        if (H_x)
        {
            *H_x << -dx / r, -dy / r, -(dx * dsx + dy * dsy) / r,  //
                dy / q, -dx / q, (dy * dsx - dx * dsy) / q - 1.0;
        }
    }
    return z;
}

Vec2 rangeBearingInverse(const Vec3& x, const Vec2& z, const Vec3& s, Mat23* G_x, Mat2* G_z)
{
    const double c = std::cos(x[2]), sn = std::sin(x[2]);
    const double sx = x[0] + c * s[0] - sn * s[1];
    const double sy = x[1] + sn * s[0] + c * s[1];
    const double a = x[2] + s[2] + z[1];
    const double ca = std::cos(a), sa = std::sin(a);
    Vec2 l(sx + z[0] * ca, sy + z[0] * sa);
    if (G_x)
    {
        const double dsx = -sn * s[0] - c * s[1];
        const double dsy = c * s[0] - sn * s[1];
        *G_x << 1, 0, dsx - z[0] * sa,  //
            0, 1, dsy + z[0] * ca;
    }
    if (G_z) *G_z << ca, -z[0] * sa, sa, z[0] * ca;
    return l;
}

namespace
{
/// Rotation of the robot about Z and its derivative w.r.t. theta.
void yawRotation(double th, Mat3& R, Mat3& dR)
{
    const double c = std::cos(th), s = std::sin(th);
    R << c, -s, 0, s, c, 0, 0, 0, 1;
    dR << -s, -c, 0, c, -s, 0, 0, 0, 0;
}

void mountPose(const mrpt::poses::CPose3D& T, Mat3& R_rs, Vec3& t_rs)
{
    const auto Rm = T.getRotationMatrix();
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) R_rs(i, j) = Rm(i, j);
    t_rs = Vec3(T.x(), T.y(), T.z());
}
}  // namespace

Vec3 pointInSensor(const Vec3& x, const Vec3& p, const mrpt::poses::CPose3D& T_rs, Mat3* H_x,
                   Mat3* H_l)
{
    Mat3 R_wr, dR_wr, R_rs;
    Vec3 t_rs;
    yawRotation(x[2], R_wr, dR_wr);
    mountPose(T_rs, R_rs, t_rs);
    const Vec3 t_wr(x[0], x[1], 0.0);
    // p_robot = R_wr^T (p - t_wr); p_sensor = R_rs^T (p_robot - t_rs)
    const Vec3 d = p - t_wr;
    const Vec3 p_robot = R_wr.transpose() * d;
    const Vec3 z = R_rs.transpose() * (p_robot - t_rs);
    if (H_l) *H_l = R_rs.transpose() * R_wr.transpose();
    if (H_x)
    {
        const Mat3 A = R_rs.transpose() * R_wr.transpose();
        H_x->col(0) = -A.col(0);
        H_x->col(1) = -A.col(1);
        H_x->col(2) = R_rs.transpose() * (dR_wr.transpose() * d);
    }
    return z;
}

Vec3 pointInSensorInverse(const Vec3& x, const Vec3& z, const mrpt::poses::CPose3D& T_rs, Mat3* G_x,
                          Mat3* G_z)
{
    Mat3 R_wr, dR_wr, R_rs;
    Vec3 t_rs;
    yawRotation(x[2], R_wr, dR_wr);
    mountPose(T_rs, R_rs, t_rs);
    const Vec3 p_robot = t_rs + R_rs * z;
    const Vec3 p = Vec3(x[0], x[1], 0.0) + R_wr * p_robot;
    if (G_z) *G_z = R_wr * R_rs;
    if (G_x)
    {
        G_x->setZero();
        (*G_x)(0, 0) = 1;
        (*G_x)(1, 1) = 1;
        G_x->col(2) = dR_wr * p_robot;
    }
    return p;
}

int landmarkDim(core::ObservationModel m)
{
    return m == core::ObservationModel::RangeBearing2D ? 2 : 3;
}

Eigen::VectorXd predictObservation(core::ObservationModel m, const Vec3& x,
                                   const Eigen::VectorXd& l, const mrpt::poses::CPose3D& T_rs,
                                   Eigen::MatrixXd* H_x, Eigen::MatrixXd* H_l)
{
    if (m == core::ObservationModel::RangeBearing2D)
    {
        Mat23 hx;
        Mat2 hl;
        const Vec2 z = rangeBearing(x, l.head<2>(), planarSensorPose(T_rs), H_x ? &hx : nullptr,
                                    H_l ? &hl : nullptr);
        if (H_x) *H_x = hx;
        if (H_l) *H_l = hl;
        return z;
    }
    Mat3 hx, hl;
    const Vec3 z = pointInSensor(x, l.head<3>(), T_rs, H_x ? &hx : nullptr, H_l ? &hl : nullptr);
    if (H_x) *H_x = hx;
    if (H_l) *H_l = hl;
    return z;
}

Eigen::VectorXd inverseObservation(core::ObservationModel m, const Vec3& x,
                                   const Eigen::VectorXd& z, const mrpt::poses::CPose3D& T_rs,
                                   Eigen::MatrixXd* G_x, Eigen::MatrixXd* G_z)
{
    if (m == core::ObservationModel::RangeBearing2D)
    {
        Mat23 gx;
        Mat2 gz;
        const Vec2 l = rangeBearingInverse(x, z.head<2>(), planarSensorPose(T_rs),
                                           G_x ? &gx : nullptr, G_z ? &gz : nullptr);
        if (G_x) *G_x = gx;
        if (G_z) *G_z = gz;
        return l;
    }
    Mat3 gx, gz;
    const Vec3 l =
        pointInSensorInverse(x, z.head<3>(), T_rs, G_x ? &gx : nullptr, G_z ? &gz : nullptr);
    if (G_x) *G_x = gx;
    if (G_z) *G_z = gz;
    return l;
}

Eigen::VectorXd innovation(core::ObservationModel m, const Eigen::VectorXd& z,
                           const Eigen::VectorXd& z_hat)
{
    Eigen::VectorXd nu = z - z_hat;
    if (m == core::ObservationModel::RangeBearing2D) nu[1] = wrapAngle(nu[1]);
    return nu;
}

}  // namespace dekf::backend
