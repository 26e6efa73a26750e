#include "vmdm/geometry/smoothing.h"

#include <cmath>
#include <stdexcept>

#include "vmdm/geometry/rotations.h"

namespace vmdm {

at::Tensor gaussian_kernel(double sigma) {
    if (!(sigma > 0)) return at::ones({1}, at::kDouble);
    const int64_t r = static_cast<int64_t>(4.0 * sigma + 0.5);
    auto k = at::arange(-r, r + 1, at::kDouble);
    auto w = at::exp(-0.5 * k * k / (sigma * sigma));
    return w / w.sum();
}

at::Tensor gaussian_smooth(const at::Tensor& x, double sigma, int64_t dim) {
    if (!x.defined() || (x.scalar_type() != at::kFloat && x.scalar_type() != at::kDouble))
        throw std::invalid_argument("gaussian_smooth: expected a float32 or float64 array");
    if (x.dim() == 0) throw std::invalid_argument("gaussian_smooth: expected at least one (frame) dimension");
    if (!std::isfinite(sigma)) throw std::invalid_argument("gaussian_smooth: sigma must be finite");
    dim = dim < 0 ? dim + x.dim() : dim;
    if (dim < 0 || dim >= x.dim())
        throw std::invalid_argument("gaussian_smooth: frame dim out of range for shape " + detail::shape_string(x.sizes()));
    const int64_t F = x.size(dim);
    if (sigma <= 0 || F < 2) return x;
    auto w = gaussian_kernel(sigma).to(x.options());
    const int64_t r = (w.size(0) - 1) / 2;
    // Reflected frame index for every padded position, period 2F.
    std::vector<int64_t> idx(F + 2 * r);
    for (int64_t i = -r; i < F + r; ++i) {
        int64_t m = ((i % (2 * F)) + 2 * F) % (2 * F);
        idx[i + r] = m < F ? m : 2 * F - 1 - m;
    }
    auto padded = x.index_select(dim, at::tensor(idx, at::kLong).to(x.device()));
    auto out = at::zeros_like(x);
    for (int64_t k = 0; k <= 2 * r; ++k) out = out + w[k] * padded.narrow(dim, k, F);
    return out;
}

double smoothness(const at::Tensor& x, double alpha) {
    if (!(alpha > 0)) throw std::invalid_argument("smoothness: alpha must be > 0");
    if (x.dim() != 2 && x.dim() != 3)
        throw std::invalid_argument("smoothness: expected (N, T, M) or (T, M), got " + detail::shape_string(x.sizes()));
    auto v = x.dim() == 2 ? x.unsqueeze(0) : x;
    const int64_t T = v.size(1);
    if (T < 3) throw std::invalid_argument("smoothness: needs at least 3 frames, got " + std::to_string(T));
    auto a = v.narrow(1, 2, T - 2) - 2 * v.narrow(1, 1, T - 2) + v.narrow(1, 0, T - 2);
    return at::exp(-alpha * a.abs().to(at::kDouble)).mean().item<double>();
}

}  // namespace vmdm
