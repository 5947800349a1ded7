#pragma once
/// \file TestImages.h
/// Fixed-seed synthetic images for the feature tests (no data files needed).

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include <random>

namespace dekf::frontend::test
{
/// Blobs, rectangles and lines of random grey levels on a mid-grey background, lightly blurred:
/// structure at many scales and orientations, reproducible bit for bit from the seed.
inline cv::Mat texturedImage(int width = 480, int height = 480, unsigned seed = 7)
{
    cv::Mat img(height, width, CV_8U, cv::Scalar(128));
    std::mt19937 rng(seed);
    std::uniform_int_distribution<int> x(0, width - 1), y(0, height - 1), r(3, 28), g(0, 255);
    for (int i = 0; i < 500; ++i)
    {
        const cv::Point c(x(rng), y(rng));
        switch (i % 3)
        {
            case 0:
                cv::circle(img, c, r(rng), cv::Scalar(g(rng)), cv::FILLED, cv::LINE_AA);
                break;
            case 1:
                cv::rectangle(img, c, c + cv::Point(r(rng), r(rng)), cv::Scalar(g(rng)), cv::FILLED,
                              cv::LINE_AA);
                break;
            default:
                cv::line(img, c, cv::Point(x(rng), y(rng)), cv::Scalar(g(rng)), 2, cv::LINE_AA);
        }
    }
    cv::GaussianBlur(img, img, cv::Size(0, 0), 1.2);
    return img;
}

/// Warps `img` by H (3x3) into an image of `size`, bilinear, border replicated.
inline cv::Mat warp(const cv::Mat& img, const cv::Matx33d& H, cv::Size size)
{
    cv::Mat out;
    cv::warpPerspective(img, out, cv::Mat(H), size, cv::INTER_LINEAR, cv::BORDER_REPLICATE);
    return out;
}

/// Rotation by `deg` about the image centre (same canvas size).
inline cv::Matx33d rotationAboutCentre(cv::Size size, double deg)
{
    const cv::Mat R =
        cv::getRotationMatrix2D(cv::Point2f(0.5f * static_cast<float>(size.width - 1),
                                            0.5f * static_cast<float>(size.height - 1)),
                                deg, 1.0);
    cv::Matx33d H = cv::Matx33d::eye();
    for (int i = 0; i < 2; ++i)
        for (int j = 0; j < 3; ++j) H(i, j) = R.at<double>(i, j);
    return H;
}
}  // namespace dekf::frontend::test
