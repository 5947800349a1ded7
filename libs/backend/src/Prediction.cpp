#include <dekf/backend/Prediction.h>

#include <stdexcept>

namespace dekf::backend
{
void predictMotion(EkfSlam& filter, const core::Motion& m)
{
    if (m.kind == core::Motion::Kind::PoseIncrement)
        filter.predictIncrement(m.delta, m.cov);
    else
    {
        if (!(m.wheel_base_m > 0))
            throw std::invalid_argument("backend: wheel motion with wheel base <= 0");
        filter.predictWheels(m.ds_right_m, m.ds_left_m, m.wheel_base_m, m.wheel_cov);
    }
}

void predictMotions(EkfSlam& filter, const std::vector<core::Motion>& motions)
{
    for (const auto& m : motions) predictMotion(filter, m);
    filter.checkHealth("after prediction");
}

}  // namespace dekf::backend
