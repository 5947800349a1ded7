// Issue 11: an unknown INI or --set key suggests the nearest known one.
#include <dekf/core/Config.h>
#include <gtest/gtest.h>

using namespace dekf::core;

TEST(ConfigSuggest, EditDistance)
{
    EXPECT_EQ(editDistance("", ""), 0u);
    EXPECT_EQ(editDistance("abc", ""), 3u);
    EXPECT_EQ(editDistance("kitten", "sitting"), 3u);
    EXPECT_EQ(editDistance("gate_probabilty", "gate_probability"), 1u);
    EXPECT_EQ(editDistance("flaw", "lawn"), 2u);
}

TEST(ConfigSuggest, NearestOnlyWhenCloseForItsLength)
{
    const std::vector<std::string> known{"policy", "gate_probability", "new_landmark_probability",
                                         "evidence_steps"};
    EXPECT_EQ(suggestNearest("gate_probabilty", known), "gate_probability");
    EXPECT_EQ(suggestNearest("gate_probablity", known), "gate_probability");
    EXPECT_EQ(suggestNearest("evidense_step", known), "evidence_steps");  // distance 2, 13 chars
    EXPECT_EQ(suggestNearest("polcy", known), "policy");                  // 1 of 5 chars
    // Too far for its length: no suggestion.
    EXPECT_EQ(suggestNearest("gate_prob", known), "");  // 7 edits
    EXPECT_EQ(suggestNearest("pol", known), "");        // 3 edits, 3 chars
    EXPECT_EQ(suggestNearest("xyz", known), "");
    EXPECT_EQ(suggestNearest("anything", {}), "");
}

TEST(ConfigSuggest, UnknownKeyMessageSuggests)
{
    auto cfg = Config::fromText("[backend]\ngate_probabilty = 0.9\n", "test.ini");
    (void)cfg.getDouble("backend", "gate_probability", 0.999);
    (void)cfg.getString("backend", "policy", "dynamic");
    try
    {
        cfg.checkAllUsed();
        FAIL() << "no error for an unknown key";
    }
    catch (const ConfigError& e)
    {
        const std::string m = e.what();
        EXPECT_NE(m.find("test.ini: unknown key [backend] gate_probabilty = '0.9'"),
                  std::string::npos)
            << m;
        EXPECT_NE(m.find("did you mean gate_probability?"), std::string::npos) << m;
    }
    // The same through --set, and a far-off key gets no suggestion.
    auto c2 = Config::fromText("[backend]\n", "t2.ini", {"backend.zzz=1"});
    (void)c2.getDouble("backend", "gate_probability", 0.999);
    try
    {
        c2.checkAllUsed();
        FAIL() << "no error for an unknown --set key";
    }
    catch (const ConfigError& e)
    {
        const std::string m = e.what();
        EXPECT_NE(m.find("unknown key [backend] zzz"), std::string::npos) << m;
        EXPECT_EQ(m.find("did you mean"), std::string::npos) << m;
    }
}

TEST(ConfigSuggest, UnknownSectionSuggests)
{
    auto cfg = Config::fromText("[backnd]\npolicy = naive\n", "s.ini");
    (void)cfg.getString("backend", "policy", "dynamic");
    try
    {
        cfg.checkAllUsed();
        FAIL() << "no error for an unknown section";
    }
    catch (const ConfigError& e)
    {
        EXPECT_NE(std::string(e.what()).find("did you mean [backend]?"), std::string::npos)
            << e.what();
    }
}
