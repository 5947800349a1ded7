/// \file test_oxford.cpp
/// Issue 3 acceptance: dekf-features on the shared Oxford sequences (graf, boat, bikes,
/// leuven) with config/features_oxford.ini; our SURF within 5 points of the issue's reference
/// (OpenCV contrib SURF 4.6) in repeatability and matching score on each sequence, beside
/// OpenCV's SIFT and AKAZE from the same run. Skipped when the shared data is absent.

#include <dekf/frontend/features/FeaturesApp.h>

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

namespace fs = std::filesystem;

namespace dekf::frontend
{
TEST(OxfordIssue3, SurfNotMoreThanFivePointsBelowTheReference)
{
    const fs::path data = fs::path(DEKF_SHARED_DATA_DIR) / "oxford";
    if (!fs::is_directory(data)) GTEST_SKIP() << data << " is absent (a fresh clone has none)";
    const fs::path out = fs::temp_directory_path() / ("dekf_oxford_" + std::to_string(::getpid()));
    const std::string config = std::string(DEKF_SOURCE_DIR) + "/config/features_oxford.ini";
    const std::vector<std::string> args = {"dekf-features", "--dataset",       data.string(),
                                           "--detectors",   "surf,sift,akaze", "--config",
                                           config,          "--out",           out.string()};
    std::vector<const char*> argv;
    for (const auto& a : args) argv.push_back(a.c_str());
    FeaturesApp app;
    std::ostringstream log;
    ASSERT_TRUE(app.parse(static_cast<int>(argv.size()), argv.data(), log));
    app.run(log);
    std::cout << app.markdown();

    struct Ref
    {
        double rep, ms;
    };
    const std::map<std::string, Ref> reference = {{"graf", {0.30, 0.12}},
                                                  {"boat", {0.64, 0.35}},
                                                  {"bikes", {0.86, 0.66}},
                                                  {"leuven", {0.69, 0.41}}};
    std::map<std::string, std::pair<double, double>> sum;
    std::map<std::string, int> n;
    for (const auto& r : app.rows())
    {
        EXPECT_GE(r.scores.repeatability, 0.0);
        EXPECT_LE(r.scores.repeatability, 1.0);
        EXPECT_GE(r.scores.matching_score, 0.0);
        EXPECT_LE(r.scores.matching_score, 1.0);
        if (r.detector != "surf") continue;
        sum[r.sequence].first += r.scores.repeatability;
        sum[r.sequence].second += r.scores.matching_score;
        ++n[r.sequence];
    }
    EXPECT_EQ(app.rows().size(), 4u * 5u * 3u);  // sequences x images 2..6 x detectors
    for (const auto& [seq, ref] : reference)
    {
        ASSERT_EQ(n[seq], 5) << seq;
        const double rep = sum[seq].first / 5, ms = sum[seq].second / 5;
        // At most 5 points below the reference on every sequence (above it is better, not a
        // failure). Measured: graf 32.4 / 19.2, boat 60.0 / 37.4, bikes 85.6 / 72.4,
        // leuven 69.1 / 48.1 (docs/features.md).
        EXPECT_GE(100 * rep, 100 * ref.rep - 5.0) << seq << " repeatability";
        EXPECT_GE(100 * ms, 100 * ref.ms - 5.0) << seq << " matching score";
        std::printf("%s: repeatability %.1f (ref %.0f), matching score %.1f (ref %.0f)\n",
                    seq.c_str(), 100 * rep, 100 * ref.rep, 100 * ms, 100 * ref.ms);
    }
    // The files a person reads are there, with the exact CSV header.
    std::ifstream csv(out / "features.csv");
    std::string header;
    std::getline(csv, header);
    EXPECT_EQ(header,
              "detector,sequence,image,repeatability,matching_score,precision,keypoints,ms");
    EXPECT_TRUE(fs::exists(out / "features.md"));
    fs::remove_all(out);
}
}  // namespace dekf::frontend
