// Temporal Gaussian filtering (paper App. A.6) and the smoothness score (paper eq. 16).
#pragma once
#include <ATen/ATen.h>

namespace vmdm {

// Gaussian filter along the frame axis `dim` of x (default: (..., F, D) -> dim -2).
// sigma in frames (<= 0 returns x unchanged); kernel truncated at radius round(4 sigma);
// edges by reflection about the boundary (d c b a | a b c d | d c b a), as scipy.ndimage's default
// 'reflect' mode, so a constant signal stays constant and nothing leaks in from outside.
at::Tensor gaussian_smooth(const at::Tensor& x, double sigma, int64_t dim = -2);

// The normalised kernel weights (2r + 1) used by gaussian_smooth, float64.
at::Tensor gaussian_kernel(double sigma);

// Smoothness (eq. 16): mean over clips, feature dims and interior frames of exp(-alpha |a|), where
// a is the discrete acceleration x[t+1] - 2 x[t] + x[t-1]. x is (N, T, M) or (T, M); alpha > 0.
// 1 for perfectly linear motion, towards 0 for jittery features.
double smoothness(const at::Tensor& x, double alpha);

}  // namespace vmdm
