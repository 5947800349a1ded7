// Issue 2: observations without landmark IDs, associated by NN and JCBB (MRPT's
// data_association_full_covariance on the Mahalanobis distance), in the paper's static world.
#include <dekf/backend/DynamicEkfBackend.h>
#include <dekf/core/Config.h>
#include <dekf/frontend/RangeBearingFrontend.h>
#include <dekf/simulation/LandmarkSimulator.h>
#include <gtest/gtest.h>

using namespace dekf;

namespace
{
struct Score
{
    double robot_error = 0, landmark_error = 0;
    size_t landmarks = 0;
};

Score runWorld(bool ids, const std::string& association, uint64_t seed)
{
    const auto cfg = core::Config::fromFile(std::string(DEKF_SOURCE_DIR) + "/config/paper.ini");
    sim::LandmarkSimParams p;
    p.load(cfg);
    p.moved_count = 0;
    p.loops = 1;
    p.speed_std_mps = 0.1;
    p.steer_std_deg = 1.0;
    p.detect_ids = ids;
    const auto r = sim::simulateLandmarks(p, seed);
    frontend::RangeBearingConverter conv;
    backend::BackendParams bp;
    bp.association = association;
    backend::DynamicEkfBackend be;
    be.setParams(bp);
    core::Step s;
    Score sc;
    for (size_t i = 0; i < r.records.size(); ++i)
    {
        if (!conv.push(r.records[i], "record", s)) continue;
        be.process(s);
        sc.robot_error += (be.robot().x.head<2>() - r.truth.robot[s.index].p.head<2>()).norm();
    }
    sc.robot_error /= static_cast<double>(r.truth.robot.size());
    for (const auto& l : be.landmarks())
    {
        double best = 1e9;
        for (const auto& [id, t] : r.truth.landmarks)
            best = std::min(best, (l.p_world - t.at(0)).norm());
        sc.landmark_error += best;
        ++sc.landmarks;
    }
    sc.landmark_error /= static_cast<double>(std::max<size_t>(1, sc.landmarks));
    return sc;
}
}  // namespace

TEST(Association, NnAndJcbbMatchKnownIdsInAStaticWorld)
{
    for (uint64_t seed : {1, 2, 3})
    {
        const Score known = runWorld(true, "jcbb", seed);
        for (const std::string a : {"nn", "jcbb"})
        {
            const Score s = runWorld(false, a, seed);
            // The same landmarks found (at most two duplicates of a landmark first seen at the
            // border of the view), the same accuracy within 20 %.
            EXPECT_LE(s.landmarks, known.landmarks + 2) << a << " seed " << seed;
            EXPECT_GE(s.landmarks, known.landmarks) << a << " seed " << seed;
            EXPECT_LT(s.robot_error, 1.2 * known.robot_error + 0.05) << a << " seed " << seed;
            EXPECT_LT(s.landmark_error, 1.2 * known.landmark_error + 0.05) << a << " seed " << seed;
        }
    }
}
