#include <dekf/frontend/RangeBearingFrontend.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservationOdometry.h>
#include <mrpt/obs/CSensoryFrame.h>
#include <mrpt/poses/CPosePDFGaussian.h>

#include <Eigen/LU>
#include <cmath>

namespace dekf::frontend
{
using mrpt::obs::CObservationBearingRange;

void RangeBearingParams::load(const core::Config& cfg, const std::string& s)
{
    noise = cfg.getChoice(s, "noise", noise, {"source", "params"});
    DEKF_LOAD(cfg, s, *this, range_std_m);
    DEKF_LOAD(cfg, s, *this, bearing_std_deg);
    fov = cfg.getChoice(s, "fov", fov, {"source", "params"});
    DEKF_LOAD(cfg, s, *this, min_range_m);
    DEKF_LOAD(cfg, s, *this, max_range_m);
    DEKF_LOAD(cfg, s, *this, fov_deg);
    StepOdometryParams::load(cfg, s);
    core::checkPositive(cfg, s, "range_std_m", range_std_m);
    core::checkPositive(cfg, s, "bearing_std_deg", bearing_std_deg);
    core::checkNonNegative(cfg, s, "min_range_m", min_range_m);
    if (!(max_range_m > min_range_m))
        cfg.fail(s, "max_range_m", "violates max_range_m > min_range_m");
    core::checkRange(cfg, s, "fov_deg", fov_deg, 1e-3, 360.0);
}

RangeBearingConverter::RangeBearingConverter(RangeBearingParams p) : p_(std::move(p)), odometry_(p_)
{
}

void RangeBearingConverter::makeStep(const CObservationBearingRange& o, const std::string& where,
                                     core::Step& step)
{
    step = core::Step{};
    step.index = steps_++;
    step.stamp = o.timestamp;
    step.source = where;
    step.motions.swap(pending_);
    step.model = core::ObservationModel::RangeBearing2D;
    step.T_robot_sensor = o.sensorLocationOnRobot;
    if (p_.fov == "source")
    {
        step.fov.min_range_m = o.minSensorDistance;
        step.fov.max_range_m =
            o.maxSensorDistance > 0 ? o.maxSensorDistance : std::numeric_limits<double>::infinity();
        step.fov.fov_h_rad = o.fieldOfView_yaw;
        step.fov_from_source = true;
        if (!std::isfinite(o.minSensorDistance) || !std::isfinite(o.fieldOfView_yaw) ||
            o.fieldOfView_yaw <= 0)
            throwRawlogError(where, "sensor limits (minSensorDistance, fieldOfView_yaw) not valid");
    }
    else
    {
        step.fov.min_range_m = p_.min_range_m;
        step.fov.max_range_m = p_.max_range_m;
        step.fov.fov_h_rad = p_.fov_deg * M_PI / 180.0;
    }
    const bool params_noise = p_.noise == "params";
    for (size_t k = 0; k < o.sensedData.size(); ++k)
    {
        const auto& m = o.sensedData[k];
        const std::string item = where + " measurement " + std::to_string(k);
        if (!std::isfinite(m.range) || !std::isfinite(m.yaw) || m.range < 0)
            throwRawlogError(item, "range/yaw not finite or negative range");
        core::LandmarkObservation lo;
        lo.id = m.landmarkID < 0 ? core::kNoId : static_cast<core::LandmarkId>(m.landmarkID);
        lo.z = Eigen::Vector2d(m.range, m.yaw);
        Eigen::Matrix2d R;
        if (params_noise)
        {
            const double sb = p_.bearing_std_deg * M_PI / 180.0;
            R << p_.range_std_m * p_.range_std_m, 0, 0, sb * sb;
        }
        else if (o.validCovariances)
        {
            R << m.covariance(0, 0), m.covariance(0, 1), m.covariance(1, 0), m.covariance(1, 1);
        }
        else
        {
            R << double(o.sensor_std_range) * o.sensor_std_range, 0, 0,
                double(o.sensor_std_yaw) * o.sensor_std_yaw;
        }
        if (!R.allFinite() || !(R(0, 0) > 0) || !(R(1, 1) > 0) || R.determinant() <= 0)
            throwRawlogError(
                item,
                "observation noise is not positive (sensor_std_range / sensor_std_yaw or "
                "covariance); set [frontend] noise = params to supply it");
        lo.R = R;
        step.observations.push_back(std::move(lo));
    }
}

bool RangeBearingConverter::push(const mrpt::serialization::CSerializable::Ptr& obj,
                                 const std::string& where, core::Step& step)
{
    using namespace mrpt::obs;
    if (auto acts = std::dynamic_pointer_cast<CActionCollection>(obj))
    {
        for (auto& m : odometry_.fromActions(*acts, where)) pending_.push_back(std::move(m));
        return false;
    }
    if (auto sf = std::dynamic_pointer_cast<CSensoryFrame>(obj))
    {
        auto br = sf->getObservationByClass<CObservationBearingRange>();
        if (!br)
        {
            ignored_ += sf->size();
            return false;
        }
        makeStep(*br, where, step);
        return true;
    }
    if (auto odo = std::dynamic_pointer_cast<CObservationOdometry>(obj))
    {
        if (auto m = odometry_.fromOdometry(*odo, where)) pending_.push_back(std::move(*m));
        return false;
    }
    if (auto br = std::dynamic_pointer_cast<CObservationBearingRange>(obj))
    {
        makeStep(*br, where, step);
        return true;
    }
    if (std::dynamic_pointer_cast<CObservation>(obj))
    {
        ++ignored_;  // other sensors: not used by this frontend
        return false;
    }
    throwRawlogError(where, std::string("unexpected object of class ") +
                                obj->GetRuntimeClass()->className +
                                " (a rawlog holds actions, sensory frames or observations)");
}

void RangeBearingFrontend::configure(const core::Config& cfg, const std::string& section)
{
    params_.load(cfg, section);
}

void RangeBearingFrontend::open(const std::string& path)
{
    reader_ = std::make_unique<RawlogReader>(path, strict_input_);
    conv_ = std::make_unique<RangeBearingConverter>(params_);
}

bool RangeBearingFrontend::next(core::Step& step)
{
    if (!reader_) throw std::logic_error("RangeBearingFrontend::next before open");
    while (auto obj = reader_->next())
        if (conv_->push(obj, reader_->where(), step)) return true;
    if (conv_->steps() == 0)
        throw RawlogError(reader_->path() + ": no CObservationBearingRange found (" +
                          std::to_string(reader_->recordsRead()) + " records read)");
    return false;
}

std::vector<core::InputDamage> RangeBearingFrontend::inputDamage() const
{
    return reader_ ? reader_->damage() : std::vector<core::InputDamage>{};
}

double RangeBearingFrontend::fractionRead()
{
    return reader_ ? reader_->fractionRead() : 0.0;
}

namespace
{
const core::Registrar<core::Frontend> kRegister(core::frontendRegistry(), "range_bearing",
                                                [] {
                                                    return std::make_unique<RangeBearingFrontend>();
                                                });
}

}  // namespace dekf::frontend
