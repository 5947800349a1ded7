/// \file test_features_app.cpp
/// Issue 3: the dekf-features app on a synthetic homography sequence, its errors on bad input,
/// and the exit code of the real binary.

#include "TestImages.h"

#include <dekf/core/CommandLine.h>
#include <dekf/core/Config.h>
#include <dekf/core/Registry.h>
#include <dekf/frontend/features/FeaturesApp.h>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

namespace fs = std::filesystem;

namespace dekf::frontend
{
namespace
{
fs::path tempDir(const std::string& name)
{
    const fs::path p = fs::temp_directory_path() /
                       ("dekf_features_test_" + name + "_" + std::to_string(::getpid()));
    fs::remove_all(p);
    fs::create_directories(p);
    return p;
}

void writeH(const fs::path& file, const cv::Matx33d& H, double scale = 1.0)
{
    std::ofstream f(file);
    f.precision(17);
    for (int i = 0; i < 3; ++i)
        f << scale * H(i, 0) << " " << scale * H(i, 1) << " " << scale * H(i, 2) << "\n";
}

/// img1 and two warps of it; H files deliberately not normalised (H(3,3) = 2).
fs::path syntheticSequence(const fs::path& root, const std::string& name)
{
    const fs::path dir = root / name;
    fs::create_directories(dir);
    const cv::Mat img = test::texturedImage();
    cv::imwrite((dir / "img1.png").string(), img);
    const cv::Matx33d H2 = test::rotationAboutCentre(img.size(), 20);
    const double s = 1.3, c = 0.5 * (img.cols - 1);
    const cv::Matx33d H3(s, 0, (1 - s) * c, 0, s, (1 - s) * c, 0, 0, 1);
    cv::imwrite((dir / "img2.png").string(), test::warp(img, H2, img.size()));
    cv::imwrite((dir / "img3.png").string(), test::warp(img, H3, img.size()));
    writeH(dir / "H1to2p", H2, 2.0);
    writeH(dir / "H1to3p", H3, 2.0);
    return dir;
}

FeaturesApp parsed(std::vector<std::string> args)
{
    args.insert(args.begin(), "dekf-features");
    std::vector<const char*> argv;
    for (const auto& a : args) argv.push_back(a.c_str());
    FeaturesApp app;
    std::ostringstream out;
    EXPECT_TRUE(app.parse(static_cast<int>(argv.size()), argv.data(), out));
    return app;
}

std::string readFile(const fs::path& p)
{
    std::ifstream f(p);
    std::stringstream ss;
    ss << f.rdbuf();
    return ss.str();
}
}  // namespace

TEST(FeaturesApp, EvaluatesASyntheticSequenceAndWritesCsvAndMarkdown)
{
    const fs::path root = tempDir("ok");
    syntheticSequence(root, "synth");
    const fs::path out = root / "out";
    FeaturesApp app = parsed({"--dataset", root.string(), "--detectors", "surf,orb", "--out",
                              out.string(), "--set", "surf.hessian_threshold=200"});
    std::ostringstream log;
    app.run(log);
    ASSERT_EQ(app.rows().size(), 4u);  // 2 detectors x images 2, 3
    for (const auto& r : app.rows())
    {
        EXPECT_EQ(r.sequence, "synth");
        EXPECT_TRUE(r.image == 2 || r.image == 3);
        for (const double f : {r.scores.repeatability, r.scores.matching_score, r.scores.precision})
        {
            EXPECT_GE(f, 0.0);
            EXPECT_LE(f, 1.0);
        }
        EXPECT_GT(r.keypoints, 50);
        EXPECT_GT(r.ms, 0.0);
        // Rotation by 20 deg and zoom by 1.3 of a clean image: both detectors do well.
        EXPECT_GT(r.scores.repeatability, 0.5) << r.detector << " img" << r.image;
    }
    const std::string csv = readFile(out / "features.csv");
    EXPECT_EQ(csv.substr(0, csv.find('\n')),
              "detector,sequence,image,repeatability,matching_score,precision,keypoints,ms");
    EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), 5);
    const std::string md = readFile(out / "features.md");
    EXPECT_NE(md.find("| synth | surf |"), std::string::npos) << md;
    EXPECT_NE(md.find("| synth | orb |"), std::string::npos) << md;
    // The effective configuration is printed from the same code that reads it.
    EXPECT_NE(log.str().find("hessian_threshold = 200"), std::string::npos) << log.str();
    // A single sequence folder works too.
    FeaturesApp one = parsed({"--dataset", (root / "synth").string(), "--detectors", "surf"});
    one.run(log);
    EXPECT_EQ(one.rows().size(), 2u);
    fs::remove_all(root);
}

TEST(FeaturesApp, BadInputGivesClearErrors)
{
    const fs::path root = tempDir("bad");
    auto runError = [](std::vector<std::string> args) -> std::string
    {
        try
        {
            FeaturesApp app = parsed(std::move(args));
            std::ostringstream out;
            app.run(out);
        }
        catch (const std::exception& e)
        {
            return e.what();
        }
        return "";
    };
    EXPECT_NE(runError({"--dataset", "/nonexistent/oxford"}).find("/nonexistent/oxford"),
              std::string::npos);
    EXPECT_NE(runError({"--dataset", root.string()}).find("no sequence"), std::string::npos);
    syntheticSequence(root, "s");
    const std::string unknown = runError({"--dataset", root.string(), "--detectors", "surf,fast"});
    EXPECT_NE(unknown.find("'fast'"), std::string::npos) << unknown;
    EXPECT_NE(unknown.find("akaze"), std::string::npos) << unknown;
    const std::string bad_value = runError({"--dataset", root.string(), "--set", "surf.octaves=0"});
    EXPECT_NE(bad_value.find("octaves"), std::string::npos) << bad_value;
    const std::string bad_key = runError({"--dataset", root.string(), "--set", "surf.octave=3"});
    EXPECT_NE(bad_key.find("octave"), std::string::npos) << bad_key;
    {
        std::ofstream(root / "s" / "H1to3p") << "1 0 0\n0 1 nonsense\n";
    }
    const std::string bad_h = runError({"--dataset", root.string()});
    EXPECT_NE(bad_h.find("H1to3p"), std::string::npos) << bad_h;

    FeaturesApp app;
    std::ostringstream out;
    const char* no_dataset[] = {"dekf-features", "--detectors", "surf"};
    EXPECT_THROW(app.parse(3, no_dataset, out), core::CommandLineError);
    fs::remove_all(root);
}

TEST(FeaturesApp, BinaryExitsNonZeroWithAMessageOnBadInput)
{
    const fs::path bin = fs::path(DEKF_BIN_DIR) / "dekf-features";
    if (!fs::exists(bin)) GTEST_SKIP() << bin << " not built";
    const fs::path log =
        fs::temp_directory_path() / ("dekf_features_err_" + std::to_string(::getpid()) + ".txt");
    const std::string cmd =
        bin.string() + " --dataset /nonexistent/folder > " + log.string() + " 2>&1";
    const int rc = std::system(cmd.c_str());
    EXPECT_NE(rc, 0);
    const std::string text = readFile(log);
    EXPECT_NE(text.find("dekf-features: --dataset /nonexistent/folder"), std::string::npos) << text;
    fs::remove(log);
    const std::string help = bin.string() + " --help > /dev/null 2>&1";
    EXPECT_EQ(std::system(help.c_str()), 0);
}

}  // namespace dekf::frontend
