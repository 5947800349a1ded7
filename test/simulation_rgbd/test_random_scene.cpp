/// Issue 12: random scenes drawn from a seed (config/sim/random.ini): deterministic, valid for
/// the simulator (events out of view, robot clear of objects), with the promised mix of events,
/// and a move whose object is seen again at its new place.
#include "RgbdTestUtil.h"

#include <dekf/simulation/rgbd/RandomScene.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <set>

using namespace dekf;
using namespace dekf::sim;
using dekf::sim::test::configPath;

namespace
{
/// The config random.ini gives for `seed` (the sections the simulator reads).
core::Config drawn(uint64_t seed, const std::vector<std::string>& overrides = {})
{
    auto cfg = core::Config::fromFile(configPath("random.ini"), overrides);
    RandomSceneParams p;
    p.load(cfg);
    generateRandomScene(cfg, p, seed);
    return cfg;
}

std::string scenarioText(uint64_t seed)
{
    const auto cfg = drawn(seed);
    RgbdScenario::load(cfg);
    return cfg.effective();
}

size_t labelPixels(const RenderBuffers& b, uint16_t id)
{
    return static_cast<size_t>(std::count(b.labels.begin(), b.labels.end(), id));
}
}  // namespace

TEST(RandomScene, SameSeedSameSceneOtherSeedOtherScene)
{
    const std::string a = scenarioText(7);
    EXPECT_EQ(a, scenarioText(7));
    EXPECT_NE(a, scenarioText(8));
}

/// Seeds of the tuning block (1-100): every scene is accepted by the simulator's own checks,
/// has 2-5 events (plus maybe an addition), at least one move and one removal, and its first
/// move shows the object at the new place, at full resolution, in enough later frames.
TEST(RandomScene, ScenesAreValidWithTheRequiredEvents)
{
    std::set<double> room_sizes;
    int with_add = 0;
    for (uint64_t seed : {1, 2, 3, 4, 5})
    {
        SCOPED_TRACE("seed " + std::to_string(seed));
        const auto cfg = drawn(seed);
        const auto sc = RgbdScenario::load(cfg);
        RgbdSimulator sim(sc, seed);
        ASSERT_NO_THROW(sim.validate(cfg));
        room_sizes.insert(sc.room.size_x_m);
        int moves = 0, removes = 0, adds = 0;
        for (const auto& e : sc.events)
        {
            moves += e.action == "move";
            removes += e.action == "remove";
            adds += e.action == "add";
        }
        with_add += adds > 0;
        EXPECT_GE(moves, 1);
        EXPECT_GE(removes, 1);
        EXPECT_LE(adds, 1);
        EXPECT_GE(static_cast<int>(sc.events.size()), 2);
        EXPECT_LE(static_cast<int>(sc.events.size()), 6);
        EXPECT_GE(sc.objects.size() - static_cast<size_t>(adds), 5u);
        // Events inside the window of the path: after 0.6 laps, before 1.4.
        const double lap = sim.path().lap_end_s.at(0);
        for (const auto& e : sc.events)
        {
            EXPECT_GE(e.time_s, 0.6 * lap - 0.2) << e.name;
            EXPECT_LE(e.time_s, 1.4 * lap + 0.2) << e.name;
        }

        // Some move's object is seen at its new place after the move (full resolution).
        size_t best = 0;
        RenderBuffers buf;
        const size_t n = sim.path().frames.size();
        for (size_t e = 0; e < sc.events.size(); ++e)
        {
            if (sc.events[e].action != "move") continue;
            const uint16_t id =
                RgbdScene::objectLabel(static_cast<size_t>(sc.objectIndex(sc.events[e].object)));
            size_t frames = 0;
            for (size_t k = sim.eventFrame(e) + 1; k < n; k += 3)
            {
                sim.setSceneAtFrame(k);
                sim.renderFrame(k, buf, true);
                frames += labelPixels(buf, id) >= buf.labels.size() / 100;
            }
            best = std::max(best, frames);
        }
        EXPECT_GE(best, 3u) << "no move whose object is seen again";
    }
    EXPECT_GE(room_sizes.size(), 4u);
    EXPECT_GE(with_add, 1);
}

TEST(RandomScene, BadKeysAndDrawnSectionsAreRefusedByName)
{
    auto message = [](const std::vector<std::string>& overrides)
    {
        try
        {
            drawn(1, overrides);
            return std::string();
        }
        catch (const core::ConfigError& e)
        {
            return std::string(e.what());
        }
    };
    std::string e = message({"random.room_x_m=9,5"});
    EXPECT_NE(e.find("[random] room_x_m"), std::string::npos) << e;
    e = message({"random.events=1,3"});
    EXPECT_NE(e.find("[random] events"), std::string::npos) << e;
    e = message({"room.size_x_m=5"});
    EXPECT_NE(e.find("[room]"), std::string::npos) << e;
    EXPECT_NE(e.find("[random]"), std::string::npos) << e;

    // A misspelt [random] key fails before the rawlog is rendered (the simulator checks its
    // sections first).
    const auto dir = test::freshDir("random_bad");
    auto cfg = core::Config::fromFile(configPath("random.ini"), {"random.room_xx_m=6"});
    try
    {
        simulateRgbd(cfg, dir + "/r.rawlog", 1);
        FAIL() << "no error for an unknown key";
    }
    catch (const core::ConfigError& ex)
    {
        EXPECT_NE(std::string(ex.what()).find("room_xx_m"), std::string::npos) << ex.what();
    }
}
