#include <dekf/backend/LandmarkRecord.h>

#include <algorithm>
#include <cmath>
#include <limits>

namespace dekf::backend
{
double nearestViewDistance(const LandmarkRecord& r, const std::vector<float>& d, size_t* index)
{
    double best = std::numeric_limits<double>::infinity();
    for (size_t k = 0; k < r.desc.size(); ++k)
    {
        if (r.desc[k].size() != d.size()) continue;
        double s = 0;
        for (size_t j = 0; j < d.size(); ++j)
        {
            const double e = static_cast<double>(r.desc[k][j]) - d[j];
            s += e * e;
        }
        if (s < best)
        {
            best = s;
            if (index) *index = k;
        }
    }
    return std::sqrt(best);
}

bool nearHitView(const LandmarkRecord& r, const Eigen::Vector3d& cam_w, double dist)
{
    return std::any_of(r.hit_views.begin(), r.hit_views.end(),
                       [&](const Eigen::Vector3d& v) { return (v - cam_w).norm() < dist; });
}

void learnDescriptor(LandmarkRecord& r, const std::vector<float>& d, const BackendParams& p)
{
    if (d.empty()) return;
    size_t best = 0;
    const double best_d = nearestViewDistance(r, d, &best);
    if (!r.desc.empty() && std::isfinite(best_d)) ++r.desc_uses[best];
    if (best_d <= p.descriptor_new_view_distance) return;  // view known
    if (r.desc.size() < static_cast<size_t>(p.descriptors_per_landmark))
    {
        r.desc.push_back(d);
        r.desc_uses.push_back(1);
        return;
    }
    // Full: replace the least used view (never the first one, the creation view).
    size_t worst = r.desc.size();
    for (size_t k = 1; k < r.desc.size(); ++k)
        if (worst == r.desc.size() || r.desc_uses[k] < r.desc_uses[worst]) worst = k;
    if (worst == r.desc.size()) return;
    r.desc[worst] = d;
    r.desc_uses[worst] = 1;
}

}  // namespace dekf::backend
