// Findings of scripts/fuzz.sh (fuzz_ground_truth), kept as regression inputs in
// test/core/fuzz_regressions/: each input is split into the target's five files.
#include "../fuzz/FuzzSupport.h"

#include <dekf/core/GroundTruth.h>
#include <gtest/gtest.h>

#include <fstream>
#include <iterator>
#include <stdexcept>
#include <string>

namespace
{
std::string bytesOf(const std::string& path)
{
    std::ifstream f(path, std::ios::binary);
    return {std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>()};
}
}  // namespace

// ground_truth_crash_33533734: a landmark id of 7.8e118 in .gt_landmarks.csv, converted to an
// int64 ID (undefined behaviour, UBSan's report). Now an error naming the file and row.
TEST(GroundTruthFuzz, HugeLandmarkIdIsAnErrorNamingFileAndRow)
{
    const std::string in = bytesOf(std::string(DEKF_SOURCE_DIR) +
                                   "/test/core/fuzz_regressions/ground_truth_crash_33533734.bin");
    ASSERT_FALSE(in.empty());
    const auto parts =
        dekf::fuzz::split<5>(reinterpret_cast<const uint8_t*>(in.data()), in.size(), '\0');
    const auto put = [&](const std::string& name, const std::string& text)
    {
        return dekf::fuzz::writeInput("regr_" + name, reinterpret_cast<const uint8_t*>(text.data()),
                                      text.size());
    };
    const std::string tum = put("a.gt.tum", parts[0]);
    put("a.gt_landmarks.csv", parts[1]);
    put("a.gt_moves.csv", parts[2]);
    const std::string stem = tum.substr(0, tum.size() - std::string(".gt.tum").size());
    try
    {
        (void)dekf::core::GroundTruth::loadBeside(stem + ".rawlog");
        ADD_FAILURE() << "no error for a landmark id of 7.8e118";
    }
    catch (const std::runtime_error& e)
    {
        const std::string m = e.what();
        EXPECT_NE(m.find("a.gt_landmarks.csv: data row "), std::string::npos) << m;
        EXPECT_NE(m.find("is not an integer of at most 2^53"), std::string::npos) << m;
    }
}
