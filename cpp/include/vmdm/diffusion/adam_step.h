// Adam's update and the weight averages (EMA) in one pass over each parameter, for CPU training.
//
// LibTorch's Adam runs eight tensor operations per parameter (two of them allocating) and the
// averages two more each, most of it memory traffic: 5.4 ms at the cpu preset's 2.4 M parameters
// (`vmdm bench train`'s optimizer_step). Here each element is read once: grad, moments, weight
// and averages go through registers and back (2.7 ms). The formula is LibTorch's (amsgrad and
// weight decay off), in float, so a step differs from LibTorch's in rounding only.
#pragma once
#include <ATen/ATen.h>

#include <vector>

namespace vmdm {

struct AdamStepSettings {
    double lr = 1e-3, beta1 = 0.9, beta2 = 0.999, eps = 1e-8;
    int64_t step = 1;  // the step being taken (1 for the first): sets the bias corrections
};

// One parameter's update, in place:
//   m = beta1 m + (1 - beta1) g,  v = beta2 v + (1 - beta2) g^2,
//   w -= lr / (1 - beta1^step) * m / (sqrt(v) / sqrt(1 - beta2^step) + eps),
//   then for each k: averages[k] = decays[k] averages[k] + (1 - decays[k]) w.
// Every tensor: CPU, float32, contiguous, w's number of elements (checked; std::invalid_argument).
void adam_step_with_averages(at::Tensor& weight, const at::Tensor& grad, at::Tensor& exp_avg, at::Tensor& exp_avg_sq,
                             const AdamStepSettings& settings, const std::vector<at::Tensor*>& averages,
                             const std::vector<double>& decays);

}  // namespace vmdm
