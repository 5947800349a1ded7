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

// MRPT's exception text (its banner, the message, "Call stack backtrace:" and the frames; a
// nested exception repeats them) becomes the message lines alone; other text is kept as it is.
TEST(ErrorText, KeepsTheMessageLinesWithoutMrptsBannerAndCallStack)
{
    const std::runtime_error nested(
        "==== MRPT exception ====\nouter.cpp:10: load(): reading 'a.rawlog'\nCall stack "
        "backtrace:\n[0 ]     0x7f54 \n[1 ] (unknown file) f()\n==== MRPT exception ====\nerror "
        "writing rawlog 'a.rawlog': No space left on device\nCall stack backtrace:\n[0 ] g()\n");
    EXPECT_EQ(dekf::core::errorText(nested),
              "outer.cpp:10: load(): reading 'a.rawlog'\nerror writing rawlog 'a.rawlog': No "
              "space left on device");
    EXPECT_EQ(dekf::core::errorText(std::runtime_error("bad key [a] b = 'c'")),
              "bad key [a] b = 'c'");
    // The older form: the stack after a blank line.
    EXPECT_EQ(dekf::core::errorText(std::runtime_error("message\n\nstack frame 1\nframe 2")),
              "message");
}
