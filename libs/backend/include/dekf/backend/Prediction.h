#pragma once
/// \file Prediction.h
/// Prediction phase (method.md section 2, eq. 8): the main filter's robot pose moved by the
/// step's odometry, in order. The landmarks are static in the main filter; dynamic landmarks
/// take the predicted robot when their individual filters are synchronised.

#include <dekf/backend/EkfSlam.h>
#include <dekf/core/Types.h>

#include <vector>

namespace dekf::backend
{
/// Applies one motion: a pose increment, or wheel travel (throws on a wheel base <= 0).
void predictMotion(EkfSlam& filter, const core::Motion& m);
/// Applies the step's motions in order and checks the filter's health.
void predictMotions(EkfSlam& filter, const std::vector<core::Motion>& motions);

}  // namespace dekf::backend
