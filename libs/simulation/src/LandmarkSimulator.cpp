#include <dekf/simulation/LandmarkSimulator.h>
#include <mrpt/io/CFileGZOutputStream.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservationBearingRange.h>
#include <mrpt/obs/CObservationOdometry.h>
#include <mrpt/obs/CSensoryFrame.h>
#include <mrpt/poses/CPosePDFGaussian.h>
#include <mrpt/serialization/CArchive.h>

#include <cmath>
#include <fstream>
#include <random>
#include <set>
#include <sstream>
#include <stdexcept>

namespace dekf::sim
{
namespace
{
double wrap(double a)
{
    a = std::fmod(a + M_PI, 2 * M_PI);
    if (a <= 0) a += 2 * M_PI;
    return a - M_PI;
}
constexpr double kDeg = M_PI / 180.0;
using Vec2 = Eigen::Vector2d;
using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

std::vector<Vec2> pairs(const core::Config& cfg, const std::string& s, const std::string& k,
                        const std::vector<double>& v)
{
    if (v.size() % 2 != 0) cfg.fail(s, k, "needs an even number of values (x y pairs)");
    std::vector<Vec2> out;
    for (size_t i = 0; i + 1 < v.size(); i += 2) out.emplace_back(v[i], v[i + 1]);
    return out;
}
}  // namespace

LandmarkWorld loadWebmap(const std::string& path)
{
    std::ifstream f(path);
    if (!f) throw std::runtime_error("cannot read map file '" + path + "'");
    LandmarkWorld w;
    std::string line;
    std::vector<Vec2>* target = nullptr;
    size_t expected = 0, n = 0;
    while (std::getline(f, line))
    {
        ++n;
        std::istringstream in(line);
        std::string first;
        if (!(in >> first) || first[0] == '#') continue;
        if (first == "lm" || first == "wp")
        {
            size_t rows = 0, cols = 0;
            in >> cols >> rows;
            if (cols != 2)
                throw std::runtime_error(path + ":" + std::to_string(n) + ": expected 2 columns");
            target = first == "lm" ? &w.landmarks : &w.waypoints;
            expected = rows;
            continue;
        }
        if (!target || target->size() >= expected)
            throw std::runtime_error(path + ":" + std::to_string(n) + ": unexpected row '" + line +
                                     "'");
        std::istringstream row(line);
        double x, y;
        if (!(row >> x >> y) || !std::isfinite(x) || !std::isfinite(y))
            throw std::runtime_error(path + ":" + std::to_string(n) + ": expected 'x y'");
        target->emplace_back(x, y);
    }
    if (w.landmarks.empty() || w.waypoints.empty())
        throw std::runtime_error(path + ": needs both an 'lm' and a 'wp' block");
    return w;
}

void LandmarkSimParams::load(const core::Config& cfg)
{
    DEKF_LOAD(cfg, "world", *this, map_file);
    landmarks = cfg.getDoubleList("world", "landmarks", landmarks);
    waypoints = cfg.getDoubleList("world", "waypoints", waypoints);
    model = cfg.getChoice("vehicle", "model", model, {"bicycle", "diff_drive"});
    DEKF_LOAD(cfg, "vehicle", *this, speed_mps);
    DEKF_LOAD(cfg, "vehicle", *this, max_steer_deg);
    DEKF_LOAD(cfg, "vehicle", *this, steer_rate_deg_s);
    DEKF_LOAD(cfg, "vehicle", *this, wheel_base_m);
    DEKF_LOAD(cfg, "vehicle", *this, dt_control_s);
    DEKF_LOAD(cfg, "vehicle", *this, speed_std_mps);
    DEKF_LOAD(cfg, "vehicle", *this, steer_std_deg);
    DEKF_LOAD(cfg, "vehicle", *this, track_width_m);
    DEKF_LOAD(cfg, "vehicle", *this, wheel_std_per_sqrt_m);
    DEKF_LOAD(cfg, "vehicle", *this, ticks_per_m);
    DEKF_LOAD(cfg, "vehicle", *this, loops);
    DEKF_LOAD(cfg, "vehicle", *this, waypoint_reach_m);
    DEKF_LOAD(cfg, "sensor", *this, dt_observe_s);
    DEKF_LOAD(cfg, "sensor", *this, max_range_m);
    DEKF_LOAD(cfg, "sensor", *this, min_range_m);
    DEKF_LOAD(cfg, "sensor", *this, fov_deg);
    DEKF_LOAD(cfg, "sensor", *this, range_std_m);
    DEKF_LOAD(cfg, "sensor", *this, bearing_std_deg);
    DEKF_LOAD(cfg, "sensor", *this, detection_probability);
    DEKF_LOAD(cfg, "sensor", *this, detect_ids);
    DEKF_LOAD(cfg, "moves", *this, moved_count);
    DEKF_LOAD(cfg, "moves", *this, move_min_distance_m);
    DEKF_LOAD(cfg, "moves", *this, move_near_path_m);
    DEKF_LOAD(cfg, "moves", *this, move_view_margin_m);
    rawlog_format =
        cfg.getChoice("output", "rawlog_format", rawlog_format, {"action_sf", "observations"});

    using core::checkNonNegative;
    using core::checkPositive;
    checkPositive(cfg, "vehicle", "speed_mps", speed_mps);
    checkRange(cfg, "vehicle", "max_steer_deg", max_steer_deg, 1e-3, 89.0);
    checkPositive(cfg, "vehicle", "steer_rate_deg_s", steer_rate_deg_s);
    checkPositive(cfg, "vehicle", "wheel_base_m", wheel_base_m);
    checkPositive(cfg, "vehicle", "dt_control_s", dt_control_s);
    checkNonNegative(cfg, "vehicle", "speed_std_mps", speed_std_mps);
    checkNonNegative(cfg, "vehicle", "steer_std_deg", steer_std_deg);
    checkPositive(cfg, "vehicle", "track_width_m", track_width_m);
    checkNonNegative(cfg, "vehicle", "wheel_std_per_sqrt_m", wheel_std_per_sqrt_m);
    checkPositive(cfg, "vehicle", "ticks_per_m", ticks_per_m);
    if (loops < 1) cfg.fail("vehicle", "loops", "violates loops >= 1");
    checkPositive(cfg, "vehicle", "waypoint_reach_m", waypoint_reach_m);
    checkPositive(cfg, "sensor", "dt_observe_s", dt_observe_s);
    if (dt_observe_s < dt_control_s)
        cfg.fail("sensor", "dt_observe_s", "violates dt_observe_s >= vehicle.dt_control_s");
    checkPositive(cfg, "sensor", "max_range_m", max_range_m);
    checkNonNegative(cfg, "sensor", "min_range_m", min_range_m);
    if (min_range_m >= max_range_m)
        cfg.fail("sensor", "min_range_m", "violates min_range_m < max_range_m");
    checkRange(cfg, "sensor", "fov_deg", fov_deg, 1e-3, 360.0);
    checkPositive(cfg, "sensor", "range_std_m", range_std_m);
    checkPositive(cfg, "sensor", "bearing_std_deg", bearing_std_deg);
    checkRange(cfg, "sensor", "detection_probability", detection_probability, 0.0, 1.0);
    if (moved_count < 0) cfg.fail("moves", "moved_count", "violates moved_count >= 0");
    checkNonNegative(cfg, "moves", "move_min_distance_m", move_min_distance_m);
    checkPositive(cfg, "moves", "move_near_path_m", move_near_path_m);
    checkNonNegative(cfg, "moves", "move_view_margin_m", move_view_margin_m);
    if (map_file.empty())
    {
        if (landmarks.empty())
            cfg.fail("world", "landmarks", "no landmarks (set landmarks or map_file)");
        if (waypoints.empty())
            cfg.fail("world", "waypoints", "no waypoints (set waypoints or map_file)");
        pairs(cfg, "world", "landmarks", landmarks);
        pairs(cfg, "world", "waypoints", waypoints);
    }
    else if (!landmarks.empty() || !waypoints.empty())
        cfg.fail("world", "map_file", "give either map_file or landmarks/waypoints, not both");
    if (moved_count > 0 && loops < 2)
        cfg.fail("moves", "moved_count", "landmarks move between loops: needs vehicle.loops >= 2");
}

namespace
{
/// Vehicle kinematics of one control step and its Jacobians w.r.t. the pose and the controls.
struct Kinematics
{
    const LandmarkSimParams& p;
    /// Bicycle: controls (V, G). Diff drive: controls (ds_r, ds_l).
    Vec3 step(const Vec3& x, double c0, double c1, Mat3* F_x,
              Eigen::Matrix<double, 3, 2>* F_c) const
    {
        const double dt = p.dt_control_s;
        if (p.model == "bicycle")
        {
            const double V = c0, G = c1, a = x[2] + G;
            Vec3 o(x[0] + V * dt * std::cos(a), x[1] + V * dt * std::sin(a),
                   wrap(x[2] + V * dt * std::sin(G) / p.wheel_base_m));
            if (F_x) *F_x << 1, 0, -V * dt * std::sin(a), 0, 1, V * dt * std::cos(a), 0, 0, 1;
            if (F_c)
                *F_c << dt * std::cos(a), -V * dt * std::sin(a),  //
                    dt * std::sin(a), V * dt * std::cos(a),       //
                    dt * std::sin(G) / p.wheel_base_m, V * dt * std::cos(G) / p.wheel_base_m;
            return o;
        }
        const double b = p.track_width_m, ds = 0.5 * (c0 + c1), dth = (c0 - c1) / b;
        const double a = x[2] + 0.5 * dth;
        Vec3 o(x[0] + ds * std::cos(a), x[1] + ds * std::sin(a), wrap(x[2] + dth));
        if (F_x) *F_x << 1, 0, -ds * std::sin(a), 0, 1, ds * std::cos(a), 0, 0, 1;
        if (F_c)
        {
            const double k = 0.5 / b, c = std::cos(a), s = std::sin(a);
            *F_c << 0.5 * c - ds * s * k, 0.5 * c + ds * s * k, 0.5 * s + ds * c * k,
                0.5 * s - ds * c * k, 1.0 / b, -1.0 / b;
        }
        return o;
    }
};

double distanceToPolyline(const Vec2& q, const std::vector<Vec2>& wp)
{
    double best = std::numeric_limits<double>::infinity();
    for (size_t i = 0; i < wp.size(); ++i)
    {
        const Vec2 a = wp[i], b = wp[(i + 1) % wp.size()];
        const Vec2 ab = b - a;
        const double t = std::clamp((q - a).dot(ab) / std::max(ab.squaredNorm(), 1e-12), 0.0, 1.0);
        best = std::min(best, (a + t * ab - q).norm());
    }
    return best;
}
}  // namespace

LandmarkSimResult simulateLandmarks(const LandmarkSimParams& p, uint64_t seed)
{
    LandmarkWorld w;
    if (!p.map_file.empty())
        w = loadWebmap(p.map_file);
    else
    {
        for (size_t i = 0; i + 1 < p.landmarks.size(); i += 2)
            w.landmarks.emplace_back(p.landmarks[i], p.landmarks[i + 1]);
        for (size_t i = 0; i + 1 < p.waypoints.size(); i += 2)
            w.waypoints.emplace_back(p.waypoints[i], p.waypoints[i + 1]);
    }
    std::mt19937_64 rng(seed);
    std::normal_distribution<double> n01(0.0, 1.0);
    std::uniform_real_distribution<double> u01(0.0, 1.0);

    const Kinematics kin{p};
    const bool bicycle = p.model == "bicycle";
    const int control_per_obs =
        std::max(1, static_cast<int>(std::lround(p.dt_observe_s / p.dt_control_s)));
    const double fov_half = 0.5 * p.fov_deg * kDeg;

    // Landmark ids 1..N (as MRPT's simulators number them).
    std::vector<Vec2> lm_pos = w.landmarks;
    LandmarkSimResult res;
    for (size_t i = 0; i < lm_pos.size(); ++i)
    {
        core::LandmarkTruth t;
        t.id = static_cast<core::LandmarkId>(i + 1);
        t.segments.emplace_back(0.0, Vec3(lm_pos[i].x(), lm_pos[i].y(), 0.0));
        res.truth.landmarks[t.id] = t;
    }

    Vec3 x_true = Vec3::Zero();
    double G = 0;  // steering angle (bicycle) / turn command
    size_t iwp = 0;
    int loop = 0;
    double t = 0;
    std::vector<bool> seen_in_loop1(lm_pos.size(), false);
    // Odometry accumulated since the last observation, in the frame of that pose.
    Vec3 u_acc = Vec3::Zero();
    Mat3 cov_acc = Mat3::Zero();
    Vec3 odo_pose = Vec3::Zero();     // integrated noisy odometry (CObservationOdometry)
    double ticks_l = 0, ticks_r = 0;  // cumulative true-with-noise wheel travel in ticks
    int64_t enc_l_last = 0, enc_r_last = 0;
    bool moved = false;
    const double sV = p.speed_std_mps, sG = p.steer_std_deg * kDeg;
    const mrpt::Clock::time_point t0 = mrpt::Clock::fromDouble(0.0);

    auto emitStep = [&](size_t k)
    {
        const auto stamp =
            t0 + std::chrono::microseconds(static_cast<int64_t>(std::llround(t * 1e6)));
        // Observation.
        auto obs = mrpt::obs::CObservationBearingRange::Create();
        obs->sensorLabel = "RANGE_BEARING";
        obs->timestamp = stamp;
        obs->minSensorDistance = static_cast<float>(p.min_range_m);
        obs->maxSensorDistance = static_cast<float>(p.max_range_m);
        obs->fieldOfView_yaw = static_cast<float>(p.fov_deg * kDeg);
        obs->fieldOfView_pitch = 0.0f;
        obs->sensor_std_range = static_cast<float>(p.range_std_m);
        obs->sensor_std_yaw = static_cast<float>(p.bearing_std_deg * kDeg);
        obs->sensor_std_pitch = 0.0f;
        obs->validCovariances = false;
        for (size_t i = 0; i < lm_pos.size(); ++i)
        {
            const Vec2 d = lm_pos[i] - x_true.head<2>();
            const double r = d.norm();
            const double b = wrap(std::atan2(d.y(), d.x()) - x_true[2]);
            if (r > p.max_range_m || r < p.min_range_m || std::abs(b) > fov_half) continue;
            const double draw = u01(rng);
            if (draw > p.detection_probability) continue;
            mrpt::obs::CObservationBearingRange::TMeasurement m;
            m.range = static_cast<float>(r + p.range_std_m * n01(rng));
            m.yaw = static_cast<float>(wrap(b + p.bearing_std_deg * kDeg * n01(rng)));
            m.pitch = 0;
            m.landmarkID = p.detect_ids ? static_cast<int32_t>(i + 1) : -1;
            m.covariance.setZero();
            obs->sensedData.push_back(m);
            if (loop == 0) seen_in_loop1[i] = true;
        }
        if (p.rawlog_format == "action_sf")
        {
            mrpt::obs::CActionCollection acts;
            mrpt::obs::CActionRobotMovement2D mv;
            mv.timestamp = stamp;
            // MRPT serialises an emOdometry movement as the raw increment and its own motion
            // model, and rebuilds poseChange from that model on reading: the simulator's
            // covariance would be replaced by MRPT's default Gaussian model (seed 7, second
            // step: heading variance 1.9e-4 read back against 7.2e-6 simulated). The PDF itself
            // is kept on disk only for a non-odometry estimation method, so the increment is
            // marked as one; rawOdometryIncrementReading still holds the odometry reading.
            mv.estimationMethod = mrpt::obs::CActionRobotMovement2D::emScan2DMatching;
            mrpt::poses::CPosePDFGaussian pdf;
            pdf.mean = mrpt::poses::CPose2D(u_acc[0], u_acc[1], u_acc[2]);
            for (int r = 0; r < 3; ++r)
                for (int c = 0; c < 3; ++c) pdf.cov(r, c) = cov_acc(r, c);
            mv.poseChange = mrpt::poses::CPosePDF::Ptr(new mrpt::poses::CPosePDFGaussian(pdf));
            mv.rawOdometryIncrementReading = pdf.mean;
            if (!bicycle)
            {
                const int64_t el = std::llround(ticks_l), er = std::llround(ticks_r);
                mv.hasEncodersInfo = true;
                mv.encoderLeftTicks = static_cast<int32_t>(el - enc_l_last);
                mv.encoderRightTicks = static_cast<int32_t>(er - enc_r_last);
                enc_l_last = el;
                enc_r_last = er;
            }
            acts.insert(mv);
            res.records.push_back(std::make_shared<mrpt::obs::CActionCollection>(acts));
            auto sf = mrpt::obs::CSensoryFrame::Create();
            sf->insert(obs);
            res.records.push_back(sf);
        }
        else
        {
            auto odo = mrpt::obs::CObservationOdometry::Create();
            odo->sensorLabel = "ODOMETRY";
            odo->timestamp = stamp;
            odo->odometry = mrpt::poses::CPose2D(odo_pose[0], odo_pose[1], odo_pose[2]);
            if (!bicycle)
            {
                odo->hasEncodersInfo = true;
                odo->encoderLeftTicks = static_cast<int32_t>(std::llround(ticks_l));
                odo->encoderRightTicks = static_cast<int32_t>(std::llround(ticks_r));
            }
            res.records.push_back(odo);
            res.records.push_back(obs);
        }
        res.truth.robot.push_back(
            core::planarPose(core::toSeconds(stamp), x_true[0], x_true[1], x_true[2]));
        (void)k;
        u_acc.setZero();
        cov_acc.setZero();
    };

    auto moveLandmarks = [&]()
    {
        std::vector<size_t> cand;
        for (size_t i = 0; i < lm_pos.size(); ++i)
            if (seen_in_loop1[i]) cand.push_back(i);
        if (static_cast<int>(cand.size()) < p.moved_count)
            throw std::runtime_error("moves.moved_count = " + std::to_string(p.moved_count) +
                                     ": only " + std::to_string(cand.size()) +
                                     " landmarks were seen in the first loop");
        std::shuffle(cand.begin(), cand.end(), rng);
        Vec2 lo = w.waypoints.front(), hi = lo;
        for (const auto& q : w.waypoints)
        {
            lo = lo.cwiseMin(q);
            hi = hi.cwiseMax(q);
        }
        lo.array() -= p.move_near_path_m;
        hi.array() += p.move_near_path_m;
        const double out_of_view = p.max_range_m + p.move_view_margin_m;
        const double tmove = core::toSeconds(t0) + t;
        for (int k = 0; k < p.moved_count; ++k)
        {
            const size_t i = cand[static_cast<size_t>(k)];
            const Vec2 from = lm_pos[i];
            if ((from - x_true.head<2>()).norm() <= out_of_view)
            {
                // In view now: pick another candidate if any remains.
                bool swapped = false;
                for (size_t j = static_cast<size_t>(p.moved_count); j < cand.size(); ++j)
                    if ((lm_pos[cand[j]] - x_true.head<2>()).norm() > out_of_view)
                    {
                        std::swap(cand[static_cast<size_t>(k)], cand[j]);
                        swapped = true;
                        break;
                    }
                if (!swapped) throw std::runtime_error("moves: no landmark out of view to move");
                --k;
                continue;
            }
            Vec2 to;
            int tries = 0;
            for (;; ++tries)
            {
                if (tries > 100000)
                    throw std::runtime_error("moves: found no valid new place for landmark " +
                                             std::to_string(i + 1));
                to = Vec2(lo.x() + (hi.x() - lo.x()) * u01(rng),
                          lo.y() + (hi.y() - lo.y()) * u01(rng));
                if (distanceToPolyline(to, w.waypoints) > p.move_near_path_m) continue;
                if ((to - from).norm() < p.move_min_distance_m) continue;
                if ((to - x_true.head<2>()).norm() <= out_of_view) continue;
                break;
            }
            lm_pos[i] = to;
            core::MoveTruth mt;
            mt.t = tmove;
            mt.id = static_cast<core::LandmarkId>(i + 1);
            mt.from = Vec3(from.x(), from.y(), 0);
            mt.to = Vec3(to.x(), to.y(), 0);
            res.truth.moves.push_back(mt);
            res.truth.landmarks[mt.id].segments.emplace_back(tmove, mt.to);
        }
    };

    size_t k = 0;
    emitStep(k++);
    int tick = 0;
    const double max_time = 1e6;
    while (true)
    {
        // Steering towards the current waypoint (Bailey's compute_steering).
        Vec2 cwp = w.waypoints[iwp];
        if ((cwp - x_true.head<2>()).norm() < p.waypoint_reach_m)
        {
            ++iwp;
            if (iwp >= w.waypoints.size())
            {
                iwp = 0;
                ++loop;
                if (loop >= p.loops) break;
                if (!moved && p.moved_count > 0)
                {
                    moveLandmarks();
                    moved = true;
                }
            }
            cwp = w.waypoints[iwp];
        }
        double dG = wrap(std::atan2(cwp.y() - x_true[1], cwp.x() - x_true[0]) - x_true[2] - G);
        const double max_dG = p.steer_rate_deg_s * kDeg * p.dt_control_s;
        dG = std::clamp(dG, -max_dG, max_dG);
        G = std::clamp(G + dG, -p.max_steer_deg * kDeg, p.max_steer_deg * kDeg);

        // True motion and the noisy odometry reading.
        double c0, c1, n0, n1;
        Eigen::Matrix2d Q;
        if (bicycle)
        {
            c0 = p.speed_mps;
            c1 = G;
            n0 = c0 + sV * n01(rng);
            n1 = c1 + sG * n01(rng);
            Q << sV * sV, 0, 0, sG * sG;
        }
        else
        {
            const double ds = p.speed_mps * p.dt_control_s;
            // Same path as the bicycle (turn rate V sin(G) / wheel_base_m), driven by two wheels
            // track_width_m apart.
            const double dth = p.speed_mps * std::sin(G) / p.wheel_base_m * p.dt_control_s;
            c0 = ds + 0.5 * dth * p.track_width_m;  // right wheel
            c1 = ds - 0.5 * dth * p.track_width_m;  // left wheel
            const double k2 = p.wheel_std_per_sqrt_m * p.wheel_std_per_sqrt_m;
            n0 = c0 + std::sqrt(k2 * std::abs(c0)) * n01(rng);
            n1 = c1 + std::sqrt(k2 * std::abs(c1)) * n01(rng);
            Q << k2 * std::abs(c0), 0, 0, k2 * std::abs(c1);
            ticks_r += n0 * p.ticks_per_m;
            ticks_l += n1 * p.ticks_per_m;
        }
        x_true = kin.step(x_true, c0, c1, nullptr, nullptr);
        Mat3 F_x;
        Eigen::Matrix<double, 3, 2> F_c;
        u_acc = kin.step(u_acc, n0, n1, &F_x, &F_c);
        cov_acc = F_x * cov_acc * F_x.transpose() + F_c * Q * F_c.transpose();
        odo_pose = kin.step(odo_pose, n0, n1, nullptr, nullptr);
        t += p.dt_control_s;
        if (++tick % control_per_obs == 0) emitStep(k++);
        if (t > max_time) throw std::runtime_error("simulation: vehicle never completed its loops");
    }
    res.steps = k;
    res.duration_s = t;
    return res;
}

void writeRawlog(const LandmarkSimResult& r, const std::string& rawlog_path)
{
    {
        mrpt::io::CFileGZOutputStream f;
        if (!f.open(rawlog_path))
            throw std::runtime_error("cannot write rawlog '" + rawlog_path + "'");
        auto ar = mrpt::serialization::archiveFrom(f);
        for (const auto& o : r.records) ar << *o;
    }
    r.truth.writeBeside(rawlog_path);
}

}  // namespace dekf::sim
