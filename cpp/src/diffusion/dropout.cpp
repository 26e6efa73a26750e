#include "vmdm/diffusion/dropout.h"

#include <ATen/CPUGeneratorImpl.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>

#include <algorithm>
#include <cstring>
#include <mutex>

#include "vmdm/hash.h"

namespace vmdm {

namespace {
thread_local int64_t slice_offset = 0, slice_local = 0;

uint64_t draw_seed() {
    auto gen = at::detail::getDefaultCPUGenerator();
    std::lock_guard<std::mutex> lock(gen.mutex());
    return at::check_generator<at::CPUGeneratorImpl>(gen)->random64();
}

// dst[k] = src[k] * scale where mix32x2(hi, lo + k) >= threshold, else 0, for k < n; lo + k does not
// wrap within a block (apply_dropout_mask splits there), so the loop is 32-bit lanes only. Compiled for AVX2
// and the baseline, chosen at load time (GCC's target_clones): Debian builds for plain x86-64; the
// file is compiled with -O3 (CMakeLists.txt), as -O2's cost model does not vectorise a loop with a tail.
__attribute__((target_clones("avx2", "default"))) void mask_block(const float* __restrict src, float* __restrict dst, int64_t n,
                                                                   uint32_t hi, uint32_t lo, uint32_t threshold, float scale) {
    for (int64_t k = 0; k < n; ++k) {
        // A bit mask rather than a branch or a ternary, which GCC leaves scalar; a dropped element is +0.
        const uint32_t keep = 0U - static_cast<uint32_t>(mix32x2(hi, lo + static_cast<uint32_t>(k)) >= threshold);
        const float kept = src[k] * scale;
        uint32_t bits;
        std::memcpy(&bits, &kept, sizeof bits);
        bits &= keep;
        std::memcpy(&dst[k], &bits, sizeof bits);
    }
}

}  // namespace

// out = in * mask(seed) in one pass: element i is kept (times 1 / (1 - p)) when the 32-bit hash of
// the counter seed + i is >= p * 2^32. The backward pass applies the same mask to the gradient,
// recomputed from the seed, so no mask is stored. Element i's bit depends on seed + i only, which
// DropoutBatchSlice relies on.

at::Tensor apply_dropout_mask(const at::Tensor& in_any, uint64_t seed, double p) {
    auto in = in_any.to(at::kFloat).contiguous();
    auto out = at::empty_like(in);
    const auto threshold = static_cast<uint32_t>(std::min(p * 4294967296.0, 4294967295.0));
    const float scale = static_cast<float>(1.0 / (1.0 - p));
    const float* src = in.data_ptr<float>();
    float* dst = out.data_ptr<float>();
    at::parallel_for(0, in.numel(), 1 << 15, [&](int64_t begin, int64_t end) {
        while (begin < end) {
            const uint64_t counter = seed + static_cast<uint64_t>(begin);
            const auto lo = static_cast<uint32_t>(counter);
            const int64_t n = std::min<int64_t>(end - begin, static_cast<int64_t>((1ULL << 32) - lo));  // up to lo's wrap
            mask_block(src + begin, dst + begin, n, static_cast<uint32_t>(counter >> 32), lo, threshold, scale);
            begin += n;
        }
    });
    return out.to(in_any.scalar_type());
}

namespace {
struct HashDropout : torch::autograd::Function<HashDropout> {
    static at::Tensor forward(torch::autograd::AutogradContext* ctx, const at::Tensor& x, double p) {
        uint64_t seed = draw_seed();
        if (slice_local > 0 && x.dim() > 0 && x.size(0) % slice_local == 0)  // DropoutBatchSlice
            seed += static_cast<uint64_t>(x.numel() / slice_local) * static_cast<uint64_t>(slice_offset);
        ctx->saved_data["seed"] = static_cast<int64_t>(seed);
        ctx->saved_data["p"] = p;
        return apply_dropout_mask(x, seed, p);
    }
    static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx, torch::autograd::variable_list grads) {
        const auto seed = static_cast<uint64_t>(ctx->saved_data["seed"].toInt());
        return {apply_dropout_mask(grads[0], seed, ctx->saved_data["p"].toDouble()), at::Tensor()};
    }
};
}  // namespace

DropoutBatchSlice::DropoutBatchSlice(int64_t offset, int64_t local) : saved_offset_(slice_offset), saved_local_(slice_local) {
    slice_offset = offset;
    slice_local = local;
}
DropoutBatchSlice::~DropoutBatchSlice() {
    slice_offset = saved_offset_;
    slice_local = saved_local_;
}

at::Tensor hash_dropout(const at::Tensor& x, double p, bool train) {
    if (!train || p <= 0) return x;
    if (p >= 1) return x * 0;
    if (!x.device().is_cpu()) return at::dropout(x, p, train);
    return HashDropout::apply(x, p);
}

}  // namespace vmdm
