// Issue 2: landmark state analysis (new / existing / ingoing / outgoing), the evidence rule and
// the four policies on a small hand-made world with known truth.
#include <dekf/backend/DynamicEkfBackend.h>
#include <gtest/gtest.h>

#include <map>
#include <random>

using namespace dekf;
using namespace dekf::backend;
using core::LandmarkClass;
using core::LandmarkState;

namespace
{
struct World
{
    std::map<core::LandmarkId, Vec2> lm;
};

/// A robot driving along +x at 0.2 m per step, sensing landmarks within 12 m, +-90 deg.
class Scenario
{
   public:
    explicit Scenario(uint32_t seed) : rng_(seed)
    {
        for (int i = 0; i < 12; ++i)
        {
            world_.lm[i + 1] = Vec2(3.0 * i, (i % 2 ? 4.0 : -4.0));
        }
    }
    World& world() { return world_; }

    core::Step next()
    {
        core::Step s;
        s.index = k_;
        s.stamp = mrpt::Clock::fromDouble(0.2 * static_cast<double>(k_));
        s.source = "scenario step " + std::to_string(k_);
        s.model = core::ObservationModel::RangeBearing2D;
        s.fov.max_range_m = 12.0;
        s.fov.fov_h_rad = M_PI;
        if (k_ > 0)
        {
            core::Motion m;
            const Vec3 u(0.2, 0.0, 0.0);
            const Eigen::Vector3d sd(0.01, 0.01, 0.002);
            m.delta = u + Vec3(sd[0] * n_(rng_), sd[1] * n_(rng_), sd[2] * n_(rng_));
            m.cov = sd.cwiseProduct(sd).asDiagonal();
            m.has_cov = true;
            s.motions.push_back(m);
            truth_ = composePose(truth_, u);
        }
        for (const auto& [id, p] : world_.lm)
        {
            Vec2 z = rangeBearing(truth_, p, Vec3::Zero());
            if (z[0] > 12.0 || std::abs(z[1]) > M_PI / 2) continue;
            z += Vec2(0.05 * n_(rng_), 0.005 * n_(rng_));
            core::LandmarkObservation o;
            o.id = id;
            o.z = z;
            o.R = Eigen::Vector2d(0.0025, 0.000025).asDiagonal();
            s.observations.push_back(o);
        }
        ++k_;
        return s;
    }
    const Vec3& truth() const { return truth_; }

   private:
    World world_;
    std::mt19937 rng_;
    std::normal_distribution<double> n_{0.0, 1.0};
    Vec3 truth_ = Vec3::Zero();
    size_t k_ = 0;
};

struct Outcome
{
    std::vector<core::StateEvent> events;
    std::vector<core::LandmarkEstimate> landmarks;
    std::vector<Vec3> robot;
    double final_error = 0;
    const core::LandmarkEstimate* find(core::LandmarkId id) const
    {
        for (const auto& l : landmarks)
            if (l.id == id) return &l;
        return nullptr;
    }
    bool hasEvent(core::LandmarkId id, LandmarkState to) const
    {
        for (const auto& e : events)
            if (e.id == id && e.to == to) return true;
        return false;
    }
};

/// Landmark 5 (at x = 12) jumps 1.5 m sideways at step 30, while it is in view; landmark 10
/// (x = 27, mapped from step 79 on) is taken away at step 100, while it should be in view.
Outcome runScenario(const std::string& policy, int evidence = 3, bool blip_only = false)
{
    BackendParams p;
    p.policy = policy;
    p.evidence_steps = evidence;
    DynamicEkfBackend be;
    be.setParams(p);
    Scenario sc(7);
    Outcome r;
    for (int k = 0; k < 150; ++k)
    {
        if (k == 30) sc.world().lm[5] += Vec2(0.0, 1.5);
        if (k == 100 && !blip_only) sc.world().lm[10] = Vec2(200.0, 200.0);
        if (blip_only && k == 31) sc.world().lm[5] -= Vec2(0.0, 1.5);  // back after one step
        be.process(sc.next());
        for (auto& e : be.takeEvents()) r.events.push_back(e);
        r.robot.push_back(be.robot().x);
    }
    r.landmarks = be.landmarks();
    r.final_error = (be.robot().x.head<2>() - sc.truth().head<2>()).norm();
    return r;
}
}  // namespace

TEST(StateAnalysis, NewThenExistingForEveryLandmark)
{
    const Outcome r = runScenario("dynamic");
    // Landmark 1 sits at -90 deg from the start pose, on the border: never in view.
    for (core::LandmarkId id = 2; id <= 9; ++id)
    {
        EXPECT_TRUE(r.hasEvent(id, LandmarkState::New)) << id;
        if (id != 5)
        {
            EXPECT_TRUE(r.hasEvent(id, LandmarkState::Existing)) << id;
        }
    }
}

TEST(StateAnalysis, DynamicPolicyDetectsIngoingAndOutgoing)
{
    const Outcome r = runScenario("dynamic");
    // Landmark 5 moved in view: ingoing, tracked by its own filter at the new place.
    EXPECT_TRUE(r.hasEvent(5, LandmarkState::Ingoing));
    const auto* l5 = r.find(5);
    ASSERT_TRUE(l5);
    EXPECT_EQ(l5->cls, LandmarkClass::Dynamic);
    EXPECT_TRUE(l5->located);
    EXPECT_LT((l5->p_world.head<2>() - Vec2(12.0, -2.5)).norm(), 0.3);
    // Landmark 10 vanished from its place: outgoing, no longer located.
    EXPECT_TRUE(r.hasEvent(10, LandmarkState::Outgoing));
    const auto* l10 = r.find(10);
    ASSERT_TRUE(l10);
    EXPECT_EQ(l10->cls, LandmarkClass::Dynamic);
    EXPECT_FALSE(l10->located);
    // No other landmark changed class.
    for (const auto& e : r.events)
    {
        if (e.to == LandmarkState::Ingoing || e.to == LandmarkState::Outgoing)
        {
            EXPECT_TRUE(e.id == 5 || e.id == 10) << "false detection on landmark " << e.id;
        }
    }
    EXPECT_LT(r.final_error, 0.3);
}

TEST(StateAnalysis, IngoingNeedsEvidenceSteps)
{
    // The detection happens exactly evidence_steps steps after the move (step 30).
    for (int ev : {1, 3, 5})
    {
        const Outcome r = runScenario("dynamic", ev);
        size_t step = 0;
        for (const auto& e : r.events)
            if (e.id == 5 && e.to == LandmarkState::Ingoing) step = e.step;
        EXPECT_EQ(step, static_cast<size_t>(30 + ev - 1)) << "evidence_steps = " << ev;
    }
    // A one-step blip is not a move with evidence_steps = 3.
    const Outcome b = runScenario("dynamic", 3, true);
    EXPECT_FALSE(b.hasEvent(5, LandmarkState::Ingoing));
    EXPECT_EQ(b.find(5)->cls, LandmarkClass::Static);
}

TEST(StateAnalysis, DynamicLandmarksNeverChangeTheMainFilter)
{
    // `ignore` drops dynamic landmarks; `dynamic` tracks them in individual filters, held as
    // consider rows of the main filter (IndividualFilters.h). The robot estimate must be the
    // same: the individual filters feed nothing back. The consider rows enter the update's
    // sums (P H^T over more rows), so the two agree to rounding, not bit for bit.
    const Outcome d = runScenario("dynamic");
    const Outcome i = runScenario("ignore");
    ASSERT_EQ(d.robot.size(), i.robot.size());
    for (size_t k = 0; k < d.robot.size(); ++k)
        EXPECT_LT((d.robot[k] - i.robot[k]).cwiseAbs().maxCoeff(), 1e-9) << "step " << k;
    // ignore does not locate the moved landmark; dynamic does.
    EXPECT_FALSE(i.find(5)->located);
    EXPECT_TRUE(d.find(5)->located);
}

TEST(StateAnalysis, AsNewReaddsTheMovedLandmarkAsStatic)
{
    const Outcome r = runScenario("as_new");
    EXPECT_TRUE(r.hasEvent(5, LandmarkState::Ingoing));
    const auto* l5 = r.find(5);
    ASSERT_TRUE(l5);
    EXPECT_EQ(l5->cls, LandmarkClass::Static);
    EXPECT_LT((l5->p_world.head<2>() - Vec2(12.0, -2.5)).norm(), 0.3);
}

TEST(StateAnalysis, NaiveKeepsEverythingStaticAndIsPulledOff)
{
    const Outcome n = runScenario("naive");
    for (const auto& e : n.events)
    {
        EXPECT_TRUE(e.to == LandmarkState::New || e.to == LandmarkState::Existing);
    }
    for (const auto& l : n.landmarks) EXPECT_EQ(l.cls, LandmarkClass::Static);
    const Outcome d = runScenario("dynamic");
    // The 1.5 m jump of a landmark in view drags the naive estimate.
    double worst_n = 0, worst_d = 0;
    Scenario sc(7);
    for (size_t k = 0; k < n.robot.size(); ++k)
    {
        sc.next();
        worst_n = std::max(worst_n, (n.robot[k].head<2>() - sc.truth().head<2>()).norm());
        worst_d = std::max(worst_d, (d.robot[k].head<2>() - sc.truth().head<2>()).norm());
    }
    EXPECT_GT(worst_n, 2.0 * worst_d);
}

TEST(BackendParams, ValidationNamesTheKey)
{
    const auto cfg = core::Config::fromText("[backend]\nevidence_steps = 0\n", "t.ini");
    BackendParams p;
    try
    {
        p.load(cfg, "backend");
        FAIL() << "no error";
    }
    catch (const core::ConfigError& e)
    {
        EXPECT_NE(std::string(e.what()).find("[backend] evidence_steps = '0'"), std::string::npos)
            << e.what();
    }
    const auto bad_policy = core::Config::fromText("[backend]\npolicy = smart\n", "t.ini");
    EXPECT_THROW(p.load(bad_policy, "backend"), core::ConfigError);
    const auto bad_gate = core::Config::fromText("[backend]\ngate_probability = 1.5\n", "t.ini");
    EXPECT_THROW(p.load(bad_gate, "backend"), core::ConfigError);
}

// Issue 14, item 1: a moved landmark that stays where it was put rejoins the main filter as a
// static landmark at its new place; moved back, it leaves again and is found at its old place.
TEST(StateAnalysis, SettledDynamicLandmarkRejoinsAndLeavesAgain)
{
    auto run = [](int rejoin, bool back)
    {
        BackendParams p;
        p.policy = "dynamic";
        p.dynamic_rejoin_observations = rejoin;
        DynamicEkfBackend be;
        be.setParams(p);
        Scenario sc(7);
        Outcome r;
        std::vector<size_t> static_steps;  // steps after its first move found, static at the end
        bool moved = false;
        for (int k = 0; k < 70; ++k)
        {
            if (k == 20) sc.world().lm[5] += Vec2(0.0, 1.5);
            if (back && k == 40) sc.world().lm[5] -= Vec2(0.0, 1.5);
            be.process(sc.next());
            for (auto& e : be.takeEvents())
            {
                moved = moved || (e.id == 5 && e.to == LandmarkState::Ingoing);
                r.events.push_back(e);
            }
            for (const auto& l : be.landmarks())
                if (l.id == 5 && l.cls == LandmarkClass::Static && moved)
                    static_steps.push_back(static_cast<size_t>(k));
        }
        r.landmarks = be.landmarks();
        r.final_error = (be.robot().x.head<2>() - sc.truth().head<2>()).norm();
        return std::make_pair(r, static_steps);
    };
    auto count = [](const Outcome& r, LandmarkState to)
    {
        int n = 0;
        for (const auto& e : r.events) n += e.id == 5 && e.to == to;
        return n;
    };
    const Vec2 old_place(12.0, -4.0), new_place(12.0, -2.5);

    // Without rejoining (the paper): dynamic to the end.
    const auto [never, never_static] = run(0, false);
    ASSERT_TRUE(never.find(5));
    EXPECT_EQ(never.find(5)->cls, LandmarkClass::Dynamic);
    EXPECT_TRUE(never_static.empty());

    // Rejoins after 5 accepted observations at the new place, and stays static there.
    const auto [once, once_static] = run(5, false);
    EXPECT_EQ(count(once, LandmarkState::Ingoing), 1);
    ASSERT_TRUE(once.find(5));
    EXPECT_EQ(once.find(5)->cls, LandmarkClass::Static);
    EXPECT_LT((once.find(5)->p_world.head<2>() - new_place).norm(), 0.2);
    ASSERT_FALSE(once_static.empty());
    EXPECT_LT(once_static.front(), 35u);  // the move at 20, 3 steps of evidence, 5 to settle
    bool rejoined = false;
    for (const auto& e : once.events)
        rejoined = rejoined || (e.id == 5 && e.from == LandmarkState::Ingoing &&
                                e.to == LandmarkState::Existing);
    EXPECT_TRUE(rejoined);
    EXPECT_LT(once.final_error, 0.3);

    // Moved back to its old place: leaves again (a second ingoing), then rejoins there.
    const auto [twice, twice_static] = run(5, true);
    EXPECT_EQ(count(twice, LandmarkState::Ingoing), 2);
    ASSERT_TRUE(twice.find(5));
    EXPECT_EQ(twice.find(5)->cls, LandmarkClass::Static);
    EXPECT_LT((twice.find(5)->p_world.head<2>() - old_place).norm(), 0.2);
    EXPECT_LT(twice.final_error, 0.3);
}
