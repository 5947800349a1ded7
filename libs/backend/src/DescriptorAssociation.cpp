#include <dekf/backend/Association.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace dekf::backend
{
using core::LandmarkId;

namespace
{
/// Keeps `top` the nearest (distance, landmark) pairs, nearest first; on a tie the one inserted
/// first stays ahead.
template <size_t N>
void insertNearest(std::array<std::pair<double, int>, N>& top, double d, int lm)
{
    for (size_t t = 0; t < N; ++t)
        if (d < top[t].first)
        {
            for (size_t u = N - 1; u > t; --u) top[u] = top[u - 1];
            top[t] = {d, lm};
            return;
        }
}
}  // namespace

std::vector<LandmarkId> DescriptorAssociation::associate(
    const core::Step& step, LandmarkMap& map, std::vector<double>& dist,
    std::vector<std::vector<std::pair<LandmarkId, double>>>* alternatives) const
{
    const EkfSlam& main = map.filter();
    // Brute force over every known landmark's kept views (static, dynamic and lost ones: a
    // landmark found again elsewhere must match globally), as one float matrix product.
    const size_t M = step.observations.size();
    std::vector<LandmarkId> ids(M, core::kNoId);
    dist.assign(M, std::numeric_limits<double>::infinity());
    Eigen::Index dd = -1;
    for (size_t i = 0; i < M; ++i)
    {
        const auto& z = step.observations[i];
        if (z.id != core::kNoId) continue;
        if (z.descriptor.empty())
            throw std::runtime_error(step.source + ": observation " + std::to_string(i) +
                                     " has neither a landmark ID nor a descriptor (backend "
                                     "association = descriptor)");
        if (dd < 0) dd = static_cast<Eigen::Index>(z.descriptor.size());
        if (static_cast<Eigen::Index>(z.descriptor.size()) != dd)
            throw std::runtime_error(
                step.source + ": observation " + std::to_string(i) + " has a descriptor of size " +
                std::to_string(z.descriptor.size()) + ", expected " + std::to_string(dd));
        for (float v : z.descriptor)
            if (!std::isfinite(v))
                throw std::runtime_error(step.source + ": observation " + std::to_string(i) +
                                         " has a non-finite descriptor value");
    }
    if (alternatives) alternatives->assign(M, {});
    if (dd < 0) return ids;
    std::vector<LandmarkId> owner_id;
    size_t rows = 0;
    for (const auto& [id, r] : map.records())
        if (!r.ignored && !r.desc.empty()) rows += r.desc.size();
    Eigen::MatrixXf D(static_cast<Eigen::Index>(rows), dd);
    std::vector<int> row_lm;
    row_lm.reserve(rows);
    // D is column-major (the product and the norms below are evaluated on it as they always
    // were), so a descriptor is a strided row: the views go in through a row-major block of
    // kBlock descriptors, copied into D a block of rows at a time (contiguous per column).
    constexpr Eigen::Index kBlock = 16;
    Eigen::Matrix<float, kBlock, Eigen::Dynamic, Eigen::RowMajor> block(kBlock, dd);
    Eigen::Index row = 0, in_block = 0;
    auto flush = [&]
    {
        D.middleRows(row - in_block, in_block) = block.topRows(in_block);
        in_block = 0;
    };
    for (const auto& [id, r] : map.records())
    {
        if (r.ignored || r.desc.empty()) continue;
        for (const auto& d : r.desc)
        {
            if (static_cast<Eigen::Index>(d.size()) != dd)
                throw std::runtime_error(step.source + ": descriptor size " + std::to_string(dd) +
                                         " differs from the map's (" + std::to_string(d.size()) +
                                         ")");
            block.row(in_block++) = Eigen::Map<const Eigen::RowVectorXf>(d.data(), dd);
            ++row;
            if (in_block == kBlock) flush();
            row_lm.push_back(static_cast<int>(owner_id.size()));
        }
        owner_id.push_back(id);
    }
    if (in_block > 0) flush();
    std::vector<size_t> qi;
    for (size_t i = 0; i < M; ++i)
        if (step.observations[i].id == core::kNoId) qi.push_back(i);
    Eigen::MatrixXf Q(static_cast<Eigen::Index>(qi.size()), dd);
    for (size_t k = 0; k < qi.size(); ++k)
        Q.row(static_cast<Eigen::Index>(k)) =
            Eigen::Map<const Eigen::RowVectorXf>(step.observations[qi[k]].descriptor.data(), dd);
    struct Cand
    {
        double d;
        size_t obs;
        int lm;
    };
    std::vector<Cand> cands;
    std::vector<bool> lm_taken(owner_id.size(), false);  // landmarks of the guided stage
    const double ratio = p_.descriptor_ratio, dmax = p_.descriptor_max_distance;
    if (rows > 0)
    {
        const Eigen::VectorXf qn = Q.rowwise().squaredNorm();
        const Eigen::RowVectorXf dn = D.rowwise().squaredNorm().transpose();
        // Squared distances (-2 q.d + |q|^2) + |d|^2, then per observation and landmark the
        // minimum over the landmark's views (its rows are contiguous, in map order): what both
        // stages below scan, landmark by landmark (one contiguous column each), so each
        // observation still meets the landmarks in map order. One pass over the product P
        // instead of three over a distance matrix: the same float operations in the same order
        // (the factor -2 is exact), so the same values as before; this file is compiled without
        // contraction into fused multiply-adds (CMakeLists.txt).
        const Eigen::MatrixXf P = Q * D.transpose();
        const auto L = static_cast<Eigen::Index>(owner_id.size());
        Eigen::MatrixXf Mt =
            Eigen::MatrixXf::Constant(P.rows(), L, std::numeric_limits<float>::infinity());
        const Eigen::Index n_obs = P.rows();
        for (Eigen::Index j = 0; j < P.cols(); ++j)
        {
            float* m = Mt.col(row_lm[static_cast<size_t>(j)]).data();
            const float* pj = P.col(j).data();
            const float* q2 = qn.data();
            const float d2 = dn(j);
            for (Eigen::Index i = 0; i < n_obs; ++i)
                m[i] = std::min(m[i], (-2.0f * pj[i] + q2[i]) + d2);
        }
        // Where the landmarks are: the guided stage's located ones (main and individual filters)
        // and, for the alternatives, the fixed places of parked and lost ones too.
        std::vector<Eigen::VectorXd> lp(owner_id.size());
        std::vector<char> located(owner_id.size(), 0), placed(owner_id.size(), 0);
        if (p_.guided_radius_m > 0 || alternatives)
            for (size_t o = 0; o < owner_id.size(); ++o)
            {
                const LandmarkRecord& r = map.at(owner_id[o]);
                if (r.key >= 0)
                    lp[o] = main.landmarkMean(r.key), located[o] = 1;
                else if (r.has_filter)
                    lp[o] = main.landmarkMean(r.fkey), located[o] = 1;
                else if (r.last_p.size() == map.dim())
                    lp[o] = r.last_p;
                placed[o] = lp[o].size() > 0;
            }
        // The observed points in the world, for the guided stage and the alternatives.
        std::vector<Eigen::VectorXd> pw(qi.size());
        if (p_.guided_radius_m > 0 || alternatives)
            for (size_t k = 0; k < qi.size(); ++k)
                pw[k] = main.observeInverse(map.model(), step.observations[qi[k]].z,
                                            step.T_robot_sensor, nullptr, nullptr);
        // Guided stage (guided_radius_m > 0): near located landmarks first.
        std::vector<bool> guided_done(qi.size(), false);
        if (p_.guided_radius_m > 0)
        {
            // Per observation the landmark views' minimum distance, for the near landmarks.
            std::vector<Cand> near;
            const double r2 = p_.guided_radius_m * p_.guided_radius_m;
            for (size_t o = 0; o < owner_id.size(); ++o)
            {
                if (!located[o]) continue;
                const auto mo = Mt.col(static_cast<Eigen::Index>(o));
                for (size_t k = 0; k < qi.size(); ++k)
                {
                    const double dmin = mo(static_cast<Eigen::Index>(k));
                    if (!std::isfinite(dmin)) continue;
                    if ((lp[o] - pw[k]).squaredNorm() > r2) continue;
                    const double d = std::sqrt(std::max(0.0, dmin));
                    if (d <= dmax) near.push_back({d, k, static_cast<int>(o)});
                }
            }
            // A total order (each pair once): the result does not depend on the push order.
            std::sort(near.begin(), near.end(),
                      [](const Cand& a, const Cand& b) {
                          return a.d < b.d ||
                                 (a.d == b.d && (a.obs < b.obs || (a.obs == b.obs && a.lm < b.lm)));
                      });
            for (const auto& c : near)
            {
                if (guided_done[c.obs] || lm_taken[static_cast<size_t>(c.lm)]) continue;
                guided_done[c.obs] = true;
                lm_taken[static_cast<size_t>(c.lm)] = true;
                ids[qi[c.obs]] = owner_id[static_cast<size_t>(c.lm)];
                dist[qi[c.obs]] = c.d;
            }
        }
        // Per observation the nearest distinct landmarks (min over each one's views), nearest
        // first; on a tie the one met first (map order) stays ahead. Alternatives: the nearest
        // by appearance among the landmarks away from the observed point (farther than
        // ingoing_agreement_m; a landmark there, such as one made from this surface at an
        // earlier step, is no move candidate).
        using Top = std::array<std::pair<double, int>, 2>;
        using Alt = std::array<std::pair<double, int>, kAppearanceAlternatives>;
        Top top_init;
        top_init.fill({std::numeric_limits<double>::infinity(), -1});
        Alt alt_init;
        alt_init.fill({std::numeric_limits<double>::infinity(), -1});
        std::vector<Top> top(qi.size(), top_init);
        std::vector<Alt> alt(alternatives ? qi.size() : 0, alt_init);
        std::vector<size_t> active;  // the observations scanned
        for (size_t k = 0; k < qi.size(); ++k)
            if (!guided_done[k] || alternatives) active.push_back(k);
        const double r2_alt = p_.ingoing_agreement_m * p_.ingoing_agreement_m;
        for (int lm = 0; lm < static_cast<int>(L); ++lm)
        {
            const auto ml = Mt.col(lm);
            const auto ulm = static_cast<size_t>(lm);
            for (const size_t k : active)
            {
                const double d2 = ml(static_cast<Eigen::Index>(k));
                insertNearest(top[k], d2, lm);
                if (alternatives && !(placed[ulm] && (lp[ulm] - pw[k]).squaredNorm() <= r2_alt))
                    insertNearest(alt[k], d2, lm);
            }
        }
        for (const size_t k : active)
        {
            if (alternatives)
                for (const auto& [d2, lm] : alt[k])
                {
                    const double d = std::sqrt(std::max(0.0, d2));
                    if (lm >= 0 && d <= dmax)
                        (*alternatives)[qi[k]].emplace_back(owner_id[static_cast<size_t>(lm)], d);
                }
            if (guided_done[k]) continue;
            const double b1 = top[k][0].first, b2 = top[k][1].first;
            const int l1 = top[k][0].second;
            const double d1 = std::sqrt(std::max(0.0, b1));
            const double d2 = std::sqrt(std::max(0.0, b2));
            const size_t i = qi[k];
            dist[i] = d1;
            if (l1 < 0 || d1 > dmax) continue;  // new landmark
            if (std::isfinite(b2) && !(d1 < ratio * d2))
            {
                ids[i] = kAmbiguous;  // dropped
                continue;
            }
            cands.push_back({d1, i, l1});
        }
    }
    // One observation per landmark: greedy by distance.
    std::sort(cands.begin(), cands.end(),
              [](const Cand& a, const Cand& b)
              { return a.d < b.d || (a.d == b.d && a.obs < b.obs); });
    std::vector<bool> used = lm_taken;  // landmarks taken in the guided stage stay taken
    for (const auto& c : cands)
    {
        if (used[static_cast<size_t>(c.lm)])
        {
            ids[c.obs] = kAmbiguous;  // a closer observation took this landmark
            continue;
        }
        used[static_cast<size_t>(c.lm)] = true;
        ids[c.obs] = owner_id[static_cast<size_t>(c.lm)];
    }
    return ids;
}

}  // namespace dekf::backend
