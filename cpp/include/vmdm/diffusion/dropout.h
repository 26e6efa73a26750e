// Dropout with a counter-based mask, for the denoiser's training on CPU.
//
// ATen's CPU dropout draws its Bernoulli mask element by element from one locked mt19937 (Debian's
// LibTorch has no MKL): measured 0.6-0.75 s of a 2.6 s paper-preset training step. Here each
// element's keep/drop comes from splitmix64(seed + index), computed in parallel; the per-call seed
// is drawn from LibTorch's default generator, so at::manual_seed still makes runs reproducible.
// The mask is applied in one pass and recomputed from the seed in the backward pass (not stored).
#pragma once
#include <ATen/ATen.h>

namespace vmdm {

// x with each element zeroed with probability p and the rest scaled by 1 / (1 - p) when `train`;
// x itself otherwise. Differentiable (the mask is a constant factor). Other devices: at::dropout.
at::Tensor hash_dropout(const at::Tensor& x, double p, bool train);

}  // namespace vmdm
