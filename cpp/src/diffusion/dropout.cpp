#include "vmdm/diffusion/dropout.h"

#include <ATen/CPUGeneratorImpl.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>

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

// out = in * mask(seed) in one pass: element i is kept (times 1 / (1 - p)) when the top 32 bits
// of splitmix64(seed + i) are >= p * 2^32. The backward pass applies the same mask to the
// gradient, recomputed from the seed, so no mask is stored.
at::Tensor apply_mask(const at::Tensor& in_any, uint64_t seed, double p) {
    auto in = in_any.to(at::kFloat).contiguous();
    auto out = at::empty_like(in);
    const uint64_t threshold = static_cast<uint64_t>(p * 4294967296.0);
    const float scale = static_cast<float>(1.0 / (1.0 - p));
    const float* src = in.data_ptr<float>();
    float* dst = out.data_ptr<float>();
    at::parallel_for(0, in.numel(), 1 << 15, [&](int64_t begin, int64_t end) {
        for (int64_t i = begin; i < end; ++i)
            dst[i] = (splitmix64(seed + static_cast<uint64_t>(i)) >> 32) >= threshold ? src[i] * scale : 0.0f;
    });
    return out.to(in_any.scalar_type());
}

struct HashDropout : torch::autograd::Function<HashDropout> {
    static at::Tensor forward(torch::autograd::AutogradContext* ctx, const at::Tensor& x, double p) {
        uint64_t seed = draw_seed();
        if (slice_local > 0 && x.dim() > 0 && x.size(0) % slice_local == 0)  // DropoutBatchSlice
            seed += static_cast<uint64_t>(x.numel() / slice_local) * static_cast<uint64_t>(slice_offset);
        ctx->saved_data["seed"] = static_cast<int64_t>(seed);
        ctx->saved_data["p"] = p;
        return apply_mask(x, seed, p);
    }
    static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx, torch::autograd::variable_list grads) {
        const auto seed = static_cast<uint64_t>(ctx->saved_data["seed"].toInt());
        return {apply_mask(grads[0], seed, ctx->saved_data["p"].toDouble()), at::Tensor()};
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
