#pragma once
/// \file FeaturesApp.h
/// The `dekf-features` application: evaluates detectors side by side on homography datasets
/// in the Oxford layout (imgN.*, H1toNp). Lives in the library so that tests can drive it.

#include "dekf/frontend/features/Evaluation.h"

#include <iosfwd>
#include <string>
#include <vector>

namespace dekf::frontend
{
/// One result line: detector, sequence, image N (2..6) against img1.
struct FeaturesRow
{
    std::string detector, sequence;
    int image = 0;
    HomographyScores scores;
    int keypoints = 0;  ///< keypoints detected in image N
    double ms = 0;      ///< detect + describe time of image N, milliseconds
};

/// A sequence folder: img1..imgN and the homographies H1to2p .. H1toNp.
struct HomographySequence
{
    std::string name, folder;
    std::vector<std::string> images;  ///< images[0] = img1
    std::vector<cv::Matx33d> H;       ///< H[k] maps img1 to images[k + 1]
};

/// Lists the sequences in `dir`: the folder itself if it holds img1.* and H1to2p, otherwise
/// its sub-folders that do (sorted by name). Throws naming the folder when there is none.
std::vector<HomographySequence> findSequences(const std::string& dir);

class FeaturesApp
{
   public:
    /// Parses the command line; false when --help was printed to `out`. Throws on bad options.
    bool parse(int argc, const char* const* argv, std::ostream& out);
    /// Runs the evaluation, prints the table to `out`, writes --out files. Throws on bad input.
    void run(std::ostream& out);

    const std::vector<FeaturesRow>& rows() const { return rows_; }
    /// The CSV text (header and rows) and the Markdown report of the rows so far.
    std::string csv() const;
    std::string markdown() const;

   private:
    std::string dataset_, out_dir_, config_path_;
    std::vector<std::string> detectors_, overrides_;
    std::vector<FeaturesRow> rows_;
    std::string effective_config_;
};

}  // namespace dekf::frontend
