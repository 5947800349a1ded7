#include <dekf/backend/MapManagement.h>

#include <dekf/backend/MainUpdate.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <tuple>

namespace dekf::backend
{
using core::LandmarkClass;
using core::LandmarkId;

std::vector<size_t> spreadSelect(const core::Step& step, const std::vector<size_t>& cand,
                                 size_t cap)
{
    if (cand.size() <= cap) return cand;
    // Round robin over the grid cells, strongest response first.
    double w = 0, h = 0;
    if (step.rgbd)
        w = step.rgbd->width, h = step.rgbd->height;
    else
        for (size_t i : cand)
        {
            const auto& z = step.observations[i];
            if (std::isfinite(z.u_px)) w = std::max(w, z.u_px + 1);
            if (std::isfinite(z.v_px)) h = std::max(h, z.v_px + 1);
        }
    constexpr int kGx = kSelectionGridX, kGy = kSelectionGridY;
    std::vector<std::vector<size_t>> cells(kGx * kGy);
    for (size_t i : cand)
    {
        const auto& z = step.observations[i];
        int c = 0;
        if (w > 0 && h > 0 && std::isfinite(z.u_px) && std::isfinite(z.v_px))
        {
            const int cx = std::clamp(static_cast<int>(z.u_px / w * kGx), 0, kGx - 1);
            const int cy = std::clamp(static_cast<int>(z.v_px / h * kGy), 0, kGy - 1);
            c = cy * kGx + cx;
        }
        cells[static_cast<size_t>(c)].push_back(i);
    }
    auto stronger = [&](size_t a, size_t b)
    {
        const double ra = step.observations[a].response, rb = step.observations[b].response;
        return ra > rb || (ra == rb && a < b);
    };
    for (auto& c : cells) std::sort(c.begin(), c.end(), stronger);
    std::vector<size_t> out;
    for (size_t rank = 0; out.size() < cap; ++rank)
    {
        std::vector<size_t> layer;
        for (const auto& c : cells)
            if (rank < c.size()) layer.push_back(c[rank]);
        if (layer.empty()) break;
        std::sort(layer.begin(), layer.end(), stronger);
        for (size_t i : layer)
            if (out.size() < cap) out.push_back(i);
    }
    std::sort(out.begin(), out.end());
    return out;
}

void selectForUpdate(const core::Step& step, const std::vector<StaticObservation>& statics,
                     size_t cap, StaticGate& gate)
{
    auto& active = gate.active;
    const auto& pass = gate.pass;
    if (cap > 0 && statics.size() > cap)
    {
        for (int want = 1; want >= 0; --want)
        {
            std::vector<size_t> cand_obs;
            std::map<size_t, size_t> by_obs;
            for (size_t k = 0; k < statics.size(); ++k)
                if (pass[k] == static_cast<bool>(want))
                {
                    cand_obs.push_back(statics[k].obs);
                    by_obs[statics[k].obs] = k;
                }
            if (cand_obs.size() <= cap) continue;
            for (size_t k : cand_obs) active[by_obs[k]] = false;
            for (size_t o : spreadSelect(step, cand_obs, cap)) active[by_obs[o]] = true;
        }
        gate.n_pass = 0;
        for (size_t k = 0; k < statics.size(); ++k) gate.n_pass += active[k] && pass[k];
    }
    gate.act.clear();
    for (size_t k = 0; k < statics.size(); ++k)
        if (active[k]) gate.act.push_back(k);
}

void MapManager::confirmLeftOut(const std::vector<StaticObservation>& statics,
                                const StaticGate& gate, LandmarkMap& map,
                                const VisibilityEvidence& vis, std::vector<LandmarkId>& assoc) const
{
    for (size_t k = 0; k < statics.size(); ++k)
        if (!gate.active[k])
        {
            assoc[statics[k].obs] = core::kNoId;  // seen, left out by the cap
            if (gate.pass[k] && map.policy() != Policy::Naive) vis.confirmed(map.at(statics[k].id));
        }
}

void MapManager::unpark(const ObservationList& unpark, const core::Step& step,
                        LandmarkMap& map) const
{
    for (const auto& [id, i] : unpark)
    {
        LandmarkRecord& r = map.at(id);
        r.parked = false;
        ++r.n_acc;
        map.addToMain(r, step.observations[i], step);
    }
}

void MapManager::selectNew(const core::Step& step, size_t n_matched, StepObservations& obs,
                           LandmarkMap& map, std::vector<LandmarkId>& assoc)
{
    const auto& new_cand = obs.new_candidates;
    if (new_cand.empty()) return;
    size_t want = new_cand.size();
    if (p_.target_matched_per_step > 0)
    {
        const size_t target = static_cast<size_t>(p_.target_matched_per_step);
        want = n_matched >= target ? 0 : std::min(want, target - n_matched);
    }
    if (p_.max_new_per_step > 0) want = std::min(want, static_cast<size_t>(p_.max_new_per_step));
    size_t room = want;
    if (p_.max_landmarks > 0 && want > 0)
    {
        const size_t cap_l = static_cast<size_t>(p_.max_landmarks);
        size_t n = map.filterLandmarks();
        if (p_.evict_when_full && n + want > cap_l)
            n -= evictForRoom(n + want - cap_l, obs.seen, step, map);
        room = n >= cap_l ? 0 : std::min(want, cap_l - n);
    }
    for (size_t i : spreadSelect(step, new_cand, room))
    {
        obs.fresh.emplace_back(map.newInternalId(), i);
        assoc[i] = obs.fresh.back().first;
    }
}

void MapManager::createNew(const ObservationList& fresh, const core::Step& step, LandmarkMap& map,
                           core::BackendStats& stats) const
{
    std::vector<EkfSlam::NewLandmark> to_add;
    stats.landmarks_created += fresh.size();
    for (const auto& [id, i] : fresh)
    {
        const auto& z = step.observations[i];
        LandmarkRecord r;
        r.id = id;
        r.n_obs = 1;
        r.n_acc = 1;
        r.first_step = step.index;
        r.last_seen = step.index;
        r.last_R = z.R;
        // The creating observation counts as its first update (observation_decorrelation_m).
        setUpdatePoint(r, map, step, z.z);
        if (z.size_px > 0 && z.z.size() == 3) r.size_depth = z.size_px * z.z[2];
        r.key = map.newKey();
        r.cls = LandmarkClass::Static;
        if (!z.descriptor.empty())
        {
            r.desc.push_back(z.descriptor);
            r.desc_uses.push_back(1);
        }
        to_add.push_back({r.key, z.z, z.R});
        LandmarkRecord& stored = map.records().emplace(id, std::move(r)).first->second;
        map.announceNew(stored, step);
    }
    map.filter().addLandmarks(to_add, map.model(), step.T_robot_sensor);
}

void MapManager::pruneAndForget(const core::Step& step, LandmarkMap& map)
{
    if (!(p_.prune_min_observations > 0 || p_.forget_lost_steps > 0 || p_.quality_min_ratio > 0))
        return;
    // Weak landmarks (seen fewer than N times in the M steps after creation) leave the main
    // filter (marginalised) and are forgotten; so are long-lost ones.
    const size_t win = static_cast<size_t>(p_.prune_window_steps);
    std::vector<EkfSlam::Key> weak_keys;
    auto& records = map.records();
    for (auto it = records.begin(); it != records.end();)
    {
        LandmarkRecord& r = it->second;
        const bool weak = r.key >= 0 && r.cls == LandmarkClass::Static &&
                          ((p_.prune_min_observations > 0 && step.index - r.first_step >= win &&
                            r.n_acc < static_cast<size_t>(p_.prune_min_observations)) ||
                           (p_.quality_min_ratio > 0 &&
                            r.attempts >= static_cast<size_t>(p_.quality_min_attempts) &&
                            static_cast<double>(r.hits) <
                                p_.quality_min_ratio * static_cast<double>(r.attempts)));
        const bool forgotten = p_.forget_lost_steps > 0 && r.key < 0 && !r.has_filter &&
                               step.index - r.last_seen > static_cast<size_t>(p_.forget_lost_steps);
        if (weak)
        {
            weak_keys.push_back(r.key);
            ++pruned_;
        }
        if (weak || forgotten)
            it = records.erase(it);
        else
            ++it;
    }
    map.filter().removeLandmarks(weak_keys);
}

void MapManager::enforceBound(const std::set<LandmarkId>& seen, const core::Step& step,
                              LandmarkMap& map)
{
    if (!(p_.evict_when_full && p_.max_landmarks > 0)) return;
    const size_t cap_l = static_cast<size_t>(p_.max_landmarks);
    const size_t n = map.filterLandmarks();
    if (n > cap_l) evictForRoom(n - cap_l, seen, step, map);
}

size_t MapManager::evictForRoom(size_t count, const std::set<LandmarkId>& seen,
                                const core::Step& step, LandmarkMap& map)
{
    // Fewest accepted observations first (a landmark found again many times is worth its
    // place), then the oldest last sighting, then id: deterministic.
    std::vector<std::tuple<size_t, size_t, LandmarkId>> cand;
    const size_t min_age = static_cast<size_t>(p_.prune_window_steps);
    for (const auto& [id, r] : map.records())
        if (r.key >= 0 && r.cls == LandmarkClass::Static && !seen.count(id) &&
            step.index - r.last_seen >= min_age)
            cand.emplace_back(r.n_acc, r.last_seen, id);
    std::sort(cand.begin(), cand.end());
    const size_t n = std::min(count, cand.size());
    std::vector<EkfSlam::Key> keys;
    for (size_t k = 0; k < n; ++k)
    {
        LandmarkRecord& r = map.at(std::get<2>(cand[k]));
        r.last_p = map.filter().landmarkMean(r.key);
        r.last_P = map.filter().landmarkCov(r.key);
        keys.push_back(r.key);
        r.key = -1;
        r.parked = true;
        r.miss = 0;
    }
    map.filter().removeLandmarks(keys);
    evicted_ += n;
    return n;
}

}  // namespace dekf::backend
