// Issue 12, item 6: the association phase on tiny hand-made maps (strategies in isolation).
#include "phase_fixtures.h"

#include <dekf/backend/Association.h>
#include <dekf/backend/ChangeDetection.h>
#include <gtest/gtest.h>

#include <Eigen/Cholesky>

using namespace dekf;
using namespace dekf::backend;
using namespace dekf::backend::test;

namespace
{
constexpr auto kRB = core::ObservationModel::RangeBearing2D;
constexpr auto k3D = core::ObservationModel::Point3D;

Eigen::VectorXd rb(double r, double b)
{
    return Eigen::Vector2d(r, b);
}

/// Three range-bearing landmarks at (5, 0), (0, 5), (-5, 0) seen from the origin.
struct RangeBearingMap
{
    LandmarkMap map = makeMap(kRB);
    core::Step step = makeStep(kRB);
    RangeBearingMap()
    {
        addLandmark(map, 1, makeObs(rb(5, 0), 0.05), step);
        addLandmark(map, 2, makeObs(rb(5, M_PI / 2), 0.05), step);
        addLandmark(map, 3, makeObs(rb(5, M_PI), 0.05), step);
    }
};
}  // namespace

TEST(PhaseAssociation, MahalanobisAssignsNearestAndCreatesNew)
{
    for (bool jcbb : {false, true})
    {
        RangeBearingMap w;
        BackendParams p;
        MahalanobisAssociation assoc;
        assoc.configure(p, jcbb);
        w.step.observations = {makeObs(rb(5.01, M_PI / 2 + 0.002), 0.05),
                               makeObs(rb(4.99, -0.003), 0.05), makeObs(rb(8, -M_PI / 2), 0.05)};
        std::vector<double> dist;
        const auto ids = assoc.associate(w.step, w.map, dist);
        ASSERT_EQ(ids.size(), 3u);
        EXPECT_EQ(ids[0], 2) << "jcbb " << jcbb;
        EXPECT_EQ(ids[1], 1) << "jcbb " << jcbb;
        // Far from every landmark: a new landmark with the map's first internal ID.
        EXPECT_EQ(ids[2], LandmarkMap::kFirstInternalId) << "jcbb " << jcbb;
        EXPECT_EQ(w.map.newInternalId(), LandmarkMap::kFirstInternalId + 1);
    }
}

TEST(PhaseAssociation, MahalanobisObservationBetweenGatesIsAmbiguous)
{
    // Innovation with squared Mahalanobis distance 16: outside the 0.999 gate (13.8) but within
    // the 0.9999 new-landmark bound (18.4): neither used nor added.
    RangeBearingMap w;
    BackendParams p;
    MahalanobisAssociation assoc;
    assoc.configure(p, true);
    const Eigen::MatrixXd R = makeObs(rb(5, 0), 0.05).R;
    const auto pred = w.map.filter().predict(w.map.at(1).key, kRB, w.step.T_robot_sensor, R);
    const Eigen::MatrixXd L = pred.S.llt().matrixL();
    const Eigen::VectorXd z = pred.z_hat + L * Eigen::Vector2d(4.0, 0.0);
    w.step.observations = {makeObs(z, 0.05)};
    std::vector<double> dist;
    EXPECT_EQ(assoc.associate(w.step, w.map, dist)[0], kAmbiguous);
    // Farther out (squared distance 36) it is a new landmark.
    w.step.observations = {makeObs(pred.z_hat + L * Eigen::Vector2d(6.0, 0.0), 0.05)};
    EXPECT_EQ(assoc.associate(w.step, w.map, dist)[0], LandmarkMap::kFirstInternalId);
}

namespace
{
std::vector<float> desc(std::initializer_list<float> v)
{
    return std::vector<float>(v);
}

/// Two 3-D landmarks with descriptors, in front of the camera.
struct DescriptorMap
{
    LandmarkMap map = makeMap(k3D);
    core::Step step = makeStep(k3D);
    DescriptorMap()
    {
        addLandmark(map, 10, makeObs(Eigen::Vector3d(0, 0, 2), 0.01), step).desc = {
            desc({1, 0, 0, 0})};
        addLandmark(map, 11, makeObs(Eigen::Vector3d(1, 0, 2), 0.01), step).desc = {
            desc({0, 1, 0, 0})};
        for (auto id : {10, 11}) map.at(id).desc_uses = {1};
    }
    core::LandmarkObservation obs(const Eigen::Vector3d& z, std::vector<float> d) const
    {
        auto o = makeObs(z, 0.01);
        o.descriptor = std::move(d);
        return o;
    }
};
}  // namespace

TEST(PhaseAssociation, DescriptorMatchRatioTestAndNewCandidates)
{
    DescriptorMap w;
    BackendParams p;  // ratio 0.8, max distance 0.3
    DescriptorAssociation assoc;
    assoc.configure(p);
    // Landmark 11's view is 0.32 from landmark 10's: an observation halfway is ambiguous.
    w.map.at(11).desc = {desc({0.9f, 0.3f, 0, 0})};
    w.step.observations = {
        w.obs({1, 0, 2}, desc({0.9f, 0.32f, 0, 0})),     // landmark 11
        w.obs({0, 0, 2}, desc({1, 0.02f, 0, 0})),        // landmark 10
        w.obs({0.5, 0, 2}, desc({0.95f, 0.15f, 0, 0})),  // as near to both: ambiguous
        w.obs({0, 1, 2}, desc({0, 0, 1, 0})),            // like nothing known: new candidate
        w.obs({0, 0, 2.1}, desc({1, -0.05f, 0, 0}))};    // 10 again, farther: loses to obs 1
    std::vector<double> dist;
    const auto ids = assoc.associate(w.step, w.map, dist);
    ASSERT_EQ(ids.size(), 5u);
    EXPECT_EQ(ids[0], 11);
    EXPECT_EQ(ids[1], 10);
    EXPECT_NEAR(dist[1], 0.02, 1e-5);  // float matrix product
    EXPECT_EQ(ids[2], kAmbiguous);
    EXPECT_EQ(ids[3], core::kNoId);
    EXPECT_EQ(ids[4], kAmbiguous);
}

TEST(PhaseAssociation, DescriptorGuidedStageTakesTheNearLandmark)
{
    // Both landmarks look alike (the ratio test would call it ambiguous); within
    // guided_radius_m of landmark 11's place the observation is 11's.
    DescriptorMap w;
    w.map.at(10).desc = {desc({1, 0, 0, 0})};
    w.map.at(11).desc = {desc({1, 0.01f, 0, 0})};
    BackendParams p;
    DescriptorAssociation assoc;
    std::vector<double> dist;
    w.step.observations = {w.obs({1.02, 0, 2}, desc({1, 0.005f, 0, 0}))};  // halfway
    assoc.configure(p);
    EXPECT_EQ(assoc.associate(w.step, w.map, dist)[0], kAmbiguous);
    p.guided_radius_m = 0.1;
    assoc.configure(p);
    EXPECT_EQ(assoc.associate(w.step, w.map, dist)[0], 11);
}

TEST(PhaseAssociation, DescriptorRejectsMalformedInput)
{
    DescriptorMap w;
    BackendParams p;
    DescriptorAssociation assoc;
    assoc.configure(p);
    std::vector<double> dist;
    w.step.observations = {w.obs({0, 0, 2}, {})};
    EXPECT_THROW(assoc.associate(w.step, w.map, dist), std::runtime_error);
    w.step.observations = {w.obs({0, 0, 2}, desc({1, 0, 0}))};  // map descriptors have 4
    EXPECT_THROW(assoc.associate(w.step, w.map, dist), std::runtime_error);
}

TEST(PhaseAssociation, AssociatorKeepsIdsAndPicksTheStrategy)
{
    DescriptorMap w;
    BackendParams p;  // association = jcbb
    Associator assoc;
    assoc.configure(p);
    // Observations with IDs only: no strategy runs.
    w.step.observations = {w.obs({0, 0, 2}, {}), w.obs({1, 0, 2}, {})};
    w.step.observations[0].id = 10;
    w.step.observations[1].id = 77;
    auto a = assoc.associate(w.step, w.map);
    EXPECT_FALSE(a.by_descriptor);
    EXPECT_EQ(a.ids, (std::vector<core::LandmarkId>{10, 77}));
    // A Point3D observation without ID but with a descriptor: by descriptor whatever the key.
    w.step.observations.push_back(w.obs({1, 0, 2}, desc({0, 1, 0, 0})));
    a = assoc.associate(w.step, w.map);
    EXPECT_TRUE(a.by_descriptor);
    EXPECT_EQ(a.ids, (std::vector<core::LandmarkId>{10, 77, 11}));
    // Descriptor association asked for range-bearing observations is an error.
    RangeBearingMap rbw;
    p.association = "descriptor";
    assoc.configure(p);
    rbw.step.observations = {makeObs(rb(5, 0), 0.05)};
    EXPECT_THROW(assoc.associate(rbw.step, rbw.map), std::runtime_error);
}

TEST(PhaseAssociation, SortObservationsByWhatTheLandmarkIs)
{
    RangeBearingMap w;
    BackendParams p;
    InnovationGates gates;
    gates.set(p.gate_probability);
    ChangeDetector detector;
    detector.configure(p, gates, Policy::Dynamic);
    w.map.at(2).ignored = true;
    w.map.records()[5].id = 5;  // lost, without descriptors: found again at once
    w.map.at(5).lost = true;
    StepAssociation a;
    a.ids = {1, 2, 5, 40, 1, kAmbiguous};
    w.step.observations.assign(6, makeObs(rb(5, 0), 0.05));
    core::BackendStats stats;
    std::vector<core::LandmarkId> assoc(6, core::kNoId);
    const auto obs = sortObservations(w.step, a, w.map, detector, gates, stats, assoc);
    ASSERT_EQ(obs.statics.size(), 1u);
    EXPECT_EQ(obs.statics[0].id, 1);
    EXPECT_EQ(obs.refound, (ObservationList{{5, 2}}));
    EXPECT_EQ(obs.fresh, (ObservationList{{40, 3}}));
    EXPECT_EQ(obs.seen, (std::set<core::LandmarkId>{1, 2, 5, 40}));
    // The second observation of landmark 1 and the ambiguous one are not used; the ignored
    // landmark's observation is seen but not reported.
    EXPECT_EQ(assoc,
              (std::vector<core::LandmarkId>{1, core::kNoId, 5, 40, core::kNoId, core::kNoId}));
    EXPECT_EQ(stats.observations_matched, 3u);
    EXPECT_EQ(w.map.at(2).n_obs, 1u);
}
