// core::simdAllowed: DEKF_SIMD=0 in the environment turns dekf's own SIMD kernels off. Each case
// runs in a fresh process (gtest's "threadsafe" death-test style re-executes the binary), since
// the environment is read once per process.
#include <dekf/core/Simd.h>
#include <gtest/gtest.h>

#include <cstdlib>

namespace
{
int allowedAsExitCode()
{
    return dekf::core::simdAllowed() ? 1 : 0;
}
}  // namespace

TEST(Simd, DekfSimdZeroInTheEnvironmentTurnsOwnKernelsOff)
{
    GTEST_FLAG_SET(death_test_style, "threadsafe");
    ASSERT_EQ(::setenv("DEKF_SIMD", "0", 1), 0);
    EXPECT_EXIT(std::exit(allowedAsExitCode()), ::testing::ExitedWithCode(0), "");
    // Any other value, or none, allows them.
    ASSERT_EQ(::setenv("DEKF_SIMD", "1", 1), 0);
    EXPECT_EXIT(std::exit(allowedAsExitCode()), ::testing::ExitedWithCode(1), "");
    ASSERT_EQ(::unsetenv("DEKF_SIMD"), 0);
    EXPECT_EXIT(std::exit(allowedAsExitCode()), ::testing::ExitedWithCode(1), "");
}
