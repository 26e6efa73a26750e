// Cosine noise schedule and the three prediction objectives (paper §3.2, §3.4; SPEC §5).
//
//   alpha_bar(t) = f(t) / f(0),  f(t) = cos^2(((t / T) + s) / (1 + s) * pi / 2),  s = 0.008
//   beta_t = min(1 - alpha_bar_t / alpha_bar_{t-1}, 0.999)
//   x_t = sqrt(ab) x0 + sqrt(1 - ab) eps,   v = sqrt(ab) eps - sqrt(1 - ab) x0
//
// Timesteps are 0-based indices t = 0..T-1 into these arrays (t = 0 is the least noisy step), as in
// MDM / guided-diffusion. Schedules are computed in float64 and cast where used.
#pragma once
#include <ATen/ATen.h>

#include <string>
#include <vector>

#include "vmdm/diffusion/model_meta.h"  // Objective, LossWeighting and their names (torch-free)

namespace vmdm {

// Objective, objective_name() and objective_from_name() are in vmdm/diffusion/model_meta.h.

// Per-timestep weight of the objective's MSE: the paper's omega(t) = alpha_bar_t for v (= SNR/(SNR+1),
// which makes the weighted v-loss equal the eps-MSE), none, or SNR-based (min-SNR-5 style, clipped).
// LossWeighting and its names are in vmdm/diffusion/model_meta.h.

class CosineSchedule {
public:
    explicit CosineSchedule(int64_t num_steps = 1000);
    int64_t num_steps() const { return T_; }
    const std::vector<double>& alpha_bar() const { return alpha_bar_; }
    const std::vector<double>& betas() const { return betas_; }
    // Posterior q(x_{t-1} | x_t, x0) variance beta~_t = beta_t (1 - ab_{t-1}) / (1 - ab_t); ab_{-1} = 1.
    const std::vector<double>& posterior_variance() const { return posterior_variance_; }

    // Gathers alpha_bar at integer timesteps t (B) -> (B, 1, ..., 1) broadcastable to like.
    at::Tensor alpha_bar_at(const at::Tensor& t, const at::Tensor& like) const;

    at::Tensor q_sample(const at::Tensor& x0, const at::Tensor& t, const at::Tensor& eps) const;
    // The training target of an objective.
    at::Tensor target(Objective o, const at::Tensor& x0, const at::Tensor& eps, const at::Tensor& t) const;
    // x0 and eps implied by a network output of an objective at (x_t, t).
    at::Tensor predict_x0(Objective o, const at::Tensor& out, const at::Tensor& x_t, const at::Tensor& t) const;
    at::Tensor predict_eps(Objective o, const at::Tensor& out, const at::Tensor& x_t, const at::Tensor& t) const;
    // Loss weight per sample (B) for an objective and weighting.
    at::Tensor loss_weight(Objective o, LossWeighting w, const at::Tensor& t, const at::TensorOptions& opts) const;

private:
    int64_t T_;
    std::vector<double> alpha_bar_, betas_, posterior_variance_;
    at::Tensor alpha_bar_tensor_;  // float64 (T)
};

}  // namespace vmdm
