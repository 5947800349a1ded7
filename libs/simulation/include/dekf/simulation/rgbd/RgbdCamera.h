#pragma once
/// \file RgbdCamera.h
/// The RGB-D sensor model on a noiseless render, and its MRPT observation.

#include <dekf/simulation/rgbd/RgbdScene.h>
#include <mrpt/core/Clock.h>
#include <mrpt/obs/CObservation3DRangeScan.h>

#include <cstdint>
#include <vector>

namespace dekf::sim
{
/// One frame as the sensor delivers it.
struct SensorFrame
{
    int width = 0, height = 0;
    std::vector<uint16_t> depth_mm;  ///< optical z in millimetres; 0 = no depth
    std::vector<uint8_t> bgr;        ///< 8-bit colour, 3 per pixel, row-major
};

/// Sensor model: depth noise sigma = coeff * z^2, disparity quantisation (step in pixels at
/// baseline b, focal fx), millimetre quantisation, no depth outside [min_depth_m, max_depth_m]
/// or beyond max_incidence_deg or at depth discontinuities (depth_edge_ratio), random dropout,
/// Gaussian colour noise.
///
/// The noise of pixel i of frame `frame` comes from a counter-based generator keyed by
/// (seed, frame, i), so the output does not depend on the number of threads.
void applySensorModel(const CameraParams& cam, const RenderBuffers& clean, uint64_t seed,
                      uint64_t frame, SensorFrame& out, int threads = 1);

/// A standard normal sample from 16 random bits (inverse CDF table, tails cut at 4.4 sigma).
float gaussianFromBits(uint16_t bits);

/// The CObservation3DRangeScan of a frame: range image in mm (rangeUnits 0.001, range is
/// depth), colour as the intensity image (lossless when saved with JPEG disabled), both with
/// the same intrinsics, relativePoseIntensityWRTDepth = CPose3D(0,0,0,-90deg,0,-90deg),
/// sensorPose = the camera mount on the robot.
mrpt::obs::CObservation3DRangeScan::Ptr makeRangeScan(const CameraParams& cam,
                                                      const SensorFrame& frame,
                                                      mrpt::Clock::time_point stamp);

}  // namespace dekf::sim
