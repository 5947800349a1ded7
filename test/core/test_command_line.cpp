// CommandLine::argumentsOf: the arguments a program passes on to itself (the Slurm job scripts).
#include <dekf/core/CommandLine.h>
#include <gtest/gtest.h>

TEST(CommandLine, ArgumentsOfRepeatsTheGivenOptionsInTheAskedOrder)
{
    dekf::core::CommandLine cl("prog", "test");
    cl.addOption("config", "F", "c", true);
    cl.addOption("set", "K=V", "s", false, true);
    cl.addOption("out", "D", "o");
    cl.addFlag("quiet", "q");
    cl.addFlag("strict", "s");
    const char* argv[] = {"prog",  "--set", "a.b=1",   "--quiet", "--config",
                          "c.ini", "--set", "c.d=x y", "--out",   "o"};
    ASSERT_TRUE(cl.parse(10, argv));
    const std::vector<std::string> want = {"--config", "c.ini",   "--set", "a.b=1", "--set",
                                           "c.d=x y",  "--quiet", "--out", "o"};
    EXPECT_EQ(cl.argumentsOf({"config", "set", "strict", "quiet", "out"}), want);
    EXPECT_TRUE(cl.argumentsOf({"strict"}).empty());
}
