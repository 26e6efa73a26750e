#include "vmdm/diffusion/adam_step.h"

#include <ATen/Parallel.h>

#include <cmath>
#include <stdexcept>
#include <string>

namespace vmdm {

namespace {
// Up to this many averages go through the one pass (the trainer keeps --ema and --ema-also's).
constexpr size_t kMaxAverages = 4;

struct Coefficients {
    float beta1, one_minus_beta1, beta2, one_minus_beta2, inv_sqrt_bias2, eps, step_size;
    float decay[kMaxAverages], one_minus_decay[kMaxAverages];
};

// Elements [0, n) of one parameter. Compiled for AVX-512, AVX2 and the baseline, chosen at load
// time (GCC's target_clones), at -O3 with -fno-math-errno so the square root vectorises
// (CMakeLists.txt). The operations are ATen's, in its order: mul_ then add_, addcmul_, sqrt, the
// division by sqrt(bias correction) (here a product with its inverse), add_ eps, addcdiv_.
__attribute__((target_clones("avx512f", "avx2", "default"))) void adam_block(float* __restrict w, const float* __restrict g,
                                                                              float* __restrict m, float* __restrict v, int64_t n,
                                                                              const Coefficients& c, float* const* averages,
                                                                              size_t num_averages) {
    for (int64_t i = 0; i < n; ++i) {
        const float gi = g[i];
        const float mi = m[i] * c.beta1 + c.one_minus_beta1 * gi;
        const float vi = v[i] * c.beta2 + c.one_minus_beta2 * gi * gi;
        m[i] = mi;
        v[i] = vi;
        const float denom = std::sqrt(vi) * c.inv_sqrt_bias2 + c.eps;
        w[i] = w[i] - c.step_size * (mi / denom);
    }
    for (size_t k = 0; k < num_averages; ++k) {
        float* __restrict e = averages[k];
        const float d = c.decay[k], od = c.one_minus_decay[k];
        for (int64_t i = 0; i < n; ++i) e[i] = e[i] * d + od * w[i];
    }
}

void check_operand(const at::Tensor& t, const at::Tensor& weight, const char* what) {
    if (!t.defined() || !t.device().is_cpu() || t.scalar_type() != at::kFloat || !t.is_contiguous() || t.numel() != weight.numel())
        throw std::invalid_argument(std::string("adam_step_with_averages: ") + what +
                                    " must be a contiguous CPU float32 tensor with the weight's " + std::to_string(weight.numel()) +
                                    " elements");
}
}  // namespace

void adam_step_with_averages(at::Tensor& weight, const at::Tensor& grad, at::Tensor& exp_avg, at::Tensor& exp_avg_sq,
                             const AdamStepSettings& s, const std::vector<at::Tensor*>& averages, const std::vector<double>& decays) {
    check_operand(weight, weight, "the weight");
    check_operand(grad, weight, "the gradient");
    check_operand(exp_avg, weight, "exp_avg");
    check_operand(exp_avg_sq, weight, "exp_avg_sq");
    if (averages.size() != decays.size() || averages.size() > kMaxAverages)
        throw std::invalid_argument("adam_step_with_averages: " + std::to_string(averages.size()) + " averages and " +
                                    std::to_string(decays.size()) + " decays (at most " + std::to_string(kMaxAverages) + ", one decay each)");
    if (s.step < 1) throw std::invalid_argument("adam_step_with_averages: step must be >= 1, got " + std::to_string(s.step));
    Coefficients c{};
    // The scalars as ATen rounds them: each operation's double argument becomes a float.
    c.beta1 = static_cast<float>(s.beta1);
    c.one_minus_beta1 = static_cast<float>(1.0 - s.beta1);
    c.beta2 = static_cast<float>(s.beta2);
    c.one_minus_beta2 = static_cast<float>(1.0 - s.beta2);
    const double bias1 = 1.0 - std::pow(s.beta1, static_cast<double>(s.step));
    const double bias2 = 1.0 - std::pow(s.beta2, static_cast<double>(s.step));
    c.inv_sqrt_bias2 = static_cast<float>(1.0 / std::sqrt(bias2));
    c.eps = static_cast<float>(s.eps);
    c.step_size = static_cast<float>(s.lr / bias1);
    float* ptrs[kMaxAverages] = {};
    for (size_t k = 0; k < averages.size(); ++k) {
        check_operand(*averages[k], weight, "each average");
        ptrs[k] = averages[k]->data_ptr<float>();
        c.decay[k] = static_cast<float>(decays[k]);
        c.one_minus_decay[k] = static_cast<float>(1.0 - decays[k]);
    }
    float* w = weight.data_ptr<float>();
    const float* g = grad.data_ptr<float>();
    float* m = exp_avg.data_ptr<float>();
    float* v = exp_avg_sq.data_ptr<float>();
    const size_t na = averages.size();
    at::parallel_for(0, weight.numel(), 1 << 14, [&](int64_t begin, int64_t end) {
        float* shifted[kMaxAverages] = {};
        for (size_t k = 0; k < na; ++k) shifted[k] = ptrs[k] + begin;
        adam_block(w + begin, g + begin, m + begin, v + begin, end - begin, c, shifted, na);
    });
}

}  // namespace vmdm
