// Dropout with a counter-based mask, for the denoiser's training on CPU.
//
// ATen's CPU dropout draws its Bernoulli mask element by element from one locked mt19937 (Debian's
// LibTorch has no MKL): measured 0.6-0.75 s of a 2.6 s paper-preset training step. Here each
// element's keep/drop comes from a 32-bit hash of seed + index (hash.h mix32x2, vectorised), computed in parallel; the per-call seed
// is drawn from LibTorch's default generator, so at::manual_seed still makes runs reproducible.
// The mask is applied in one pass and recomputed from the seed in the backward pass (not stored).
#pragma once
#include <ATen/ATen.h>

namespace vmdm {

// x with each element zeroed with probability p and the rest scaled by 1 / (1 - p) when `train`;
// x itself otherwise. Differentiable (the mask is a constant factor). Other devices: at::dropout.
at::Tensor hash_dropout(const at::Tensor& x, double p, bool train);

// The mask itself, for a given seed (CPU): element i of x (contiguous order) is kept, times
// 1 / (1 - p), when mix32x2(hi, lo) of the 64-bit counter seed + i is >= p * 2^32, and is +0 otherwise.
at::Tensor apply_dropout_mask(const at::Tensor& x, uint64_t seed, double p);

// Data-parallel training (vmdm/diffusion/distributed.h): while one lives on this thread, the batch
// being computed is samples [offset, offset + local) of a larger global batch, and masks are drawn
// as for the global batch: element i of a (local * k, ...) input gets the mask bit of element
// i + offset * (numel / local) of the global one. Inputs are batch-major, so a rank's masks are its
// slice of the single-process masks and 1, 2 or 4 processes train the same network.
class DropoutBatchSlice {
public:
    DropoutBatchSlice(int64_t offset, int64_t local);
    ~DropoutBatchSlice();
    DropoutBatchSlice(const DropoutBatchSlice&) = delete;
    DropoutBatchSlice& operator=(const DropoutBatchSlice&) = delete;

private:
    int64_t saved_offset_, saved_local_;
};

}  // namespace vmdm
