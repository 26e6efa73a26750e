#include "vmdm/diffusion/schedule.h"

#include <cmath>
#include <stdexcept>

namespace vmdm {

// Objective and LossWeighting names: model_meta.cpp.

CosineSchedule::CosineSchedule(int64_t T) : T_(T) {
    if (T < 2) throw std::invalid_argument("diffusion needs at least 2 steps, got " + std::to_string(T));
    const double s = 0.008;
    auto f = [&](double t) {
        double c = std::cos((t / T + s) / (1 + s) * M_PI / 2);
        return c * c;
    };
    // Betas from the ratio of consecutive f (clipped at 0.999), and alpha_bar as their product, so
    // that the sampler's alpha_t = 1 - beta_t and alpha_bar agree exactly.
    double prod = 1.0;
    for (int64_t t = 0; t < T; ++t) {
        double beta = std::min(1.0 - f(t + 1) / f(t), 0.999);
        betas_.push_back(beta);
        prod *= 1.0 - beta;
        alpha_bar_.push_back(prod);
    }
    for (int64_t t = 0; t < T; ++t) {
        double prev = t == 0 ? 1.0 : alpha_bar_[t - 1];
        posterior_variance_.push_back(betas_[t] * (1.0 - prev) / (1.0 - alpha_bar_[t]));
    }
    alpha_bar_tensor_ = at::tensor(alpha_bar_, at::kDouble);
}

at::Tensor CosineSchedule::alpha_bar_at(const at::Tensor& t, const at::Tensor& like) const {
    auto ab = alpha_bar_tensor_.to(like.device()).index_select(0, t.to(at::kLong).to(like.device()).flatten());
    std::vector<int64_t> shape(like.dim(), 1);
    shape[0] = ab.size(0);
    return ab.view(shape).to(like.scalar_type());
}

at::Tensor CosineSchedule::q_sample(const at::Tensor& x0, const at::Tensor& t, const at::Tensor& eps) const {
    auto ab = alpha_bar_at(t, x0);
    return at::sqrt(ab) * x0 + at::sqrt(1 - ab) * eps;
}

at::Tensor CosineSchedule::target(Objective o, const at::Tensor& x0, const at::Tensor& eps, const at::Tensor& t) const {
    switch (o) {
        case Objective::X0: return x0;
        case Objective::Eps: return eps;
        case Objective::V: {
            auto ab = alpha_bar_at(t, x0);
            return at::sqrt(ab) * eps - at::sqrt(1 - ab) * x0;
        }
    }
    return x0;
}

at::Tensor CosineSchedule::predict_x0(Objective o, const at::Tensor& out, const at::Tensor& x_t, const at::Tensor& t) const {
    auto ab = alpha_bar_at(t, x_t);
    switch (o) {
        case Objective::X0: return out;
        case Objective::Eps: return (x_t - at::sqrt(1 - ab) * out) / at::sqrt(ab);
        case Objective::V: return at::sqrt(ab) * x_t - at::sqrt(1 - ab) * out;
    }
    return out;
}

at::Tensor CosineSchedule::predict_eps(Objective o, const at::Tensor& out, const at::Tensor& x_t, const at::Tensor& t) const {
    auto ab = alpha_bar_at(t, x_t);
    switch (o) {
        case Objective::Eps: return out;
        case Objective::X0: return (x_t - at::sqrt(ab) * out) / at::sqrt(1 - ab);
        case Objective::V: return at::sqrt(1 - ab) * x_t + at::sqrt(ab) * out;
    }
    return out;
}

at::Tensor CosineSchedule::loss_weight(Objective o, LossWeighting w, const at::Tensor& t, const at::TensorOptions& opts) const {
    auto ab = alpha_bar_tensor_.index_select(0, t.to(at::kLong).to(at::kCPU).flatten()).to(opts);
    if (w == LossWeighting::None) return at::ones_like(ab);
    auto snr = ab / (1 - ab);
    if (w == LossWeighting::Paper) {
        // The paper weights its v-loss by omega(t) = SNR / (SNR + 1) = alpha_bar; x0 and eps get none.
        return o == Objective::V ? ab : at::ones_like(ab);
    }
    // min-SNR-gamma (gamma = 5), expressed for each objective's own target scale.
    auto clipped = at::clamp_max(snr, 5.0);
    switch (o) {
        case Objective::X0: return clipped;
        case Objective::Eps: return clipped / snr;
        case Objective::V: return clipped / (snr + 1);
    }
    return at::ones_like(ab);
}

}  // namespace vmdm
