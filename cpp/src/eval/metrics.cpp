#include "vmdm/eval/metrics.h"

#include <ATen/CPUGeneratorImpl.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "vmdm/geometry/skeleton.h"

namespace vmdm {

namespace {
// (N, d) float64 on the CPU, or a clear error naming the metric and the argument.
at::Tensor feature_matrix(const at::Tensor& x, const char* metric, const char* name, int64_t min_rows) {
    if (!x.defined() || x.dim() != 2)
        throw std::invalid_argument(std::string(metric) + ": " + name + " must be an (N, d) feature matrix");
    if (x.size(0) < min_rows)
        throw std::invalid_argument(std::string(metric) + ": " + name + " needs at least " + std::to_string(min_rows) +
                                    " rows, got " + std::to_string(x.size(0)));
    return x.detach().to(at::kCPU).to(at::kDouble).contiguous();
}

void same_width(const at::Tensor& a, const at::Tensor& b, const char* metric) {
    if (a.size(1) != b.size(1))
        throw std::invalid_argument(std::string(metric) + ": feature sizes differ (" + std::to_string(a.size(1)) + " vs " +
                                    std::to_string(b.size(1)) + ")");
}

// Symmetric PSD square root via the eigen-decomposition; tiny negative eigenvalues (round-off) -> 0.
at::Tensor psd_sqrt(const at::Tensor& s) {
    auto [w, v] = at::linalg_eigh(s);
    return at::matmul(v * w.clamp_min(0).sqrt().unsqueeze(0), v.transpose(0, 1));
}

at::Tensor covariance(const at::Tensor& x) {
    auto c = x - x.mean(0, true);
    return at::matmul(c.transpose(0, 1), c) / static_cast<double>(x.size(0) - 1);
}

// Unbiased MMD^2 with k(x, y) = (x.y / d + 1)^3.
double mmd2_unbiased(const at::Tensor& x, const at::Tensor& y) {
    const double d = static_cast<double>(x.size(1));
    const double m = static_cast<double>(x.size(0)), n = static_cast<double>(y.size(0));
    auto kxx = (at::matmul(x, x.transpose(0, 1)) / d + 1).pow(3);
    auto kyy = (at::matmul(y, y.transpose(0, 1)) / d + 1).pow(3);
    auto kxy = (at::matmul(x, y.transpose(0, 1)) / d + 1).pow(3);
    // The diagonal (a sample with itself) is left out of the within-set terms: that makes it unbiased.
    const double sxx = (kxx.sum() - kxx.diagonal().sum()).item<double>() / (m * (m - 1));
    const double syy = (kyy.sum() - kyy.diagonal().sum()).item<double>() / (n * (n - 1));
    return sxx + syy - 2 * kxy.mean().item<double>();
}

// Pairwise Euclidean distances (a rows x b rows), float64.
at::Tensor distances(const at::Tensor& a, const at::Tensor& b) {
    auto sq = a.square().sum(1, true) + b.square().sum(1).unsqueeze(0) - 2 * at::matmul(a, b.transpose(0, 1));
    return sq.clamp_min(0).sqrt();
}

// Rows processed at once in the k-NN steps, so memory stays ~chunk x N doubles for large sets.
constexpr int64_t kChunk = 1024;

// Distance of every row of x to its k-th nearest neighbour among the other rows of x.
at::Tensor knn_radii(const at::Tensor& x, int64_t k) {
    std::vector<at::Tensor> out;
    for (int64_t i = 0; i < x.size(0); i += kChunk) {
        auto d = distances(x.narrow(0, i, std::min(kChunk, x.size(0) - i)), x);
        // The smallest entry of each row is the row itself (0), so the k-th neighbour is the (k+1)-th value.
        out.push_back(std::get<0>(d.kthvalue(k + 1, 1)));
    }
    return at::cat(out);
}

// Share of the rows of `query` that lie in at least one ball (centre manifold[i], radius radii[i]).
double inside_manifold(const at::Tensor& query, const at::Tensor& manifold, const at::Tensor& radii) {
    int64_t inside = 0;
    for (int64_t i = 0; i < query.size(0); i += kChunk) {
        auto d = distances(query.narrow(0, i, std::min(kChunk, query.size(0) - i)), manifold);
        inside += (d <= radii.unsqueeze(0)).any(1).sum().item<int64_t>();
    }
    return static_cast<double>(inside) / static_cast<double>(query.size(0));
}
}  // namespace

double fid(const at::Tensor& real_in, const at::Tensor& gen_in) {
    auto real = feature_matrix(real_in, "fid", "real", 2), gen = feature_matrix(gen_in, "fid", "gen", 2);
    same_width(real, gen, "fid");
    const double mean_term = (real.mean(0) - gen.mean(0)).square().sum().item<double>();
    auto sr = covariance(real), sg = covariance(gen);
    auto root = psd_sqrt(sr);
    auto m = at::matmul(at::matmul(root, sg), root);
    m = 0.5 * (m + m.transpose(0, 1));  // symmetric up to round-off; make it exactly so for eigh
    const double tr_sqrt = at::linalg_eigvalsh(m).clamp_min(0).sqrt().sum().item<double>();
    return mean_term + sr.trace().item<double>() + sg.trace().item<double>() - 2 * tr_sqrt;
}

KidResult kid(const at::Tensor& real_in, const at::Tensor& gen_in, int64_t subsets, int64_t subset_size, uint64_t seed) {
    auto real = feature_matrix(real_in, "kid", "real", 2), gen = feature_matrix(gen_in, "kid", "gen", 2);
    same_width(real, gen, "kid");
    if (subsets < 1) throw std::invalid_argument("kid: subsets must be >= 1");
    if (subsets == 1 && subset_size <= 0) return {mmd2_unbiased(real, gen), 0.0};
    const int64_t size = subset_size > 0 ? std::min({subset_size, real.size(0), gen.size(0)})
                                         : std::min(real.size(0), gen.size(0));
    if (size < 2) throw std::invalid_argument("kid: subsets need at least 2 rows");
    auto g = at::detail::createCPUGenerator(seed);
    std::vector<double> values;
    for (int64_t s = 0; s < subsets; ++s) {
        auto ir = at::randperm(real.size(0), g, at::kLong).narrow(0, 0, size);
        auto ig = at::randperm(gen.size(0), g, at::kLong).narrow(0, 0, size);
        values.push_back(mmd2_unbiased(real.index_select(0, ir), gen.index_select(0, ig)));
    }
    auto v = at::tensor(values, at::kDouble);
    return {v.mean().item<double>(), subsets > 1 ? v.std().item<double>() : 0.0};
}

PrecisionRecall precision_recall(const at::Tensor& real_in, const at::Tensor& gen_in, int64_t k) {
    if (k < 1) throw std::invalid_argument("precision_recall: k must be >= 1");
    auto real = feature_matrix(real_in, "precision_recall", "real", k + 1);
    auto gen = feature_matrix(gen_in, "precision_recall", "gen", k + 1);
    same_width(real, gen, "precision_recall");
    PrecisionRecall r;
    r.precision = inside_manifold(gen, real, knn_radii(real, k));
    r.recall = inside_manifold(real, gen, knn_radii(gen, k));
    return r;
}

double diversity(const at::Tensor& features_in, int64_t subset_size, uint64_t seed) {
    auto f = feature_matrix(features_in, "diversity", "features", 2);
    if (subset_size < 1) throw std::invalid_argument("diversity: subset_size must be >= 1");
    const int64_t n = std::min(subset_size, f.size(0));
    auto g = at::detail::createCPUGenerator(seed);
    auto a = at::randperm(f.size(0), g, at::kLong).narrow(0, 0, n);
    auto b = at::randperm(f.size(0), g, at::kLong).narrow(0, 0, n);
    return (f.index_select(0, a) - f.index_select(0, b)).norm(2, 1).mean().item<double>();
}

namespace {
// Foot joints (N, F, K, 3) of canonical positions and their height above each window's floor.
std::pair<at::Tensor, at::Tensor> feet_and_height(const at::Tensor& positions, double fps, const char* who) {
    if (!positions.defined() || positions.dim() != 4 || positions.size(3) != 3 || positions.size(2) < 12)
        throw std::invalid_argument(std::string(who) + ": expected positions (N, F, J >= 12, 3)");
    if (positions.size(1) < 2) throw std::invalid_argument(std::string(who) + ": needs at least 2 frames");
    if (!(fps > 0)) throw std::invalid_argument(std::string(who) + ": fps must be > 0");
    auto p = positions.detach().to(at::kCPU).to(at::kDouble);
    auto feet = p.index_select(2, at::tensor(std::vector<int64_t>(kFootJoints.begin(), kFootJoints.end()), at::kLong));
    auto y = feet.select(3, 1);                                              // (N, F, 4)
    auto height = y - std::get<0>(y.flatten(1).min(1)).view({-1, 1, 1});  // above the window floor
    return {feet, height};
}

at::Tensor horizontal_speed(const at::Tensor& joints, double fps) {
    const int64_t F = joints.size(1);
    auto xz = joints.index_select(3, at::tensor({0, 2}, at::kLong));
    return (xz.narrow(1, 1, F - 1) - xz.narrow(1, 0, F - 1)).norm(2, 3) * fps;  // (N, F-1, K)
}
}  // namespace

FootSkating foot_skating(const at::Tensor& positions, double fps, const FootContactRule& rule) {
    auto feet = feet_and_height(positions, fps, "foot_skating").first;
    auto toes = feet.narrow(2, 2, 2);  // joints 10, 11
    const int64_t F = toes.size(1);
    auto contact = foot_contacts(positions, fps, rule, "foot_skating").narrow(2, 2, 2).narrow(1, 0, F - 1);
    auto speed = horizontal_speed(toes, fps);
    FootSkating r;
    const int64_t events = contact.sum().item<int64_t>();
    r.contact_fraction = static_cast<double>(events) / static_cast<double>(contact.numel());
    if (events > 0) {
        auto s = speed.masked_select(contact);
        r.speed = s.mean().item<double>();
        r.ratio = (s > rule.skate_speed).to(at::kDouble).mean().item<double>();
    }
    return r;
}

LowFootSpeed low_foot_speed(const at::Tensor& positions, double fps, double contact_height) {
    auto [feet, height] = feet_and_height(positions, fps, "low_foot_speed");
    // Ankles rest this much above the foot joints when the foot is flat (SMPL rest skeleton, both sides).
    const auto& rest = Skeleton::smpl24().rest_joints;
    const double ankle_offset = 0.5 * ((rest[7][1] - rest[10][1]) + (rest[8][1] - rest[11][1]));
    auto threshold = at::tensor({contact_height + ankle_offset, contact_height + ankle_offset, contact_height, contact_height},
                                at::kDouble);
    const int64_t F = feet.size(1);
    auto low = height.narrow(1, 0, F - 1) < threshold;  // (N, F-1, 4)
    auto speed = horizontal_speed(feet, fps);
    LowFootSpeed r;
    const int64_t events = low.sum().item<int64_t>();
    r.low_fraction = static_cast<double>(events) / static_cast<double>(low.numel());
    r.speed = events > 0 ? speed.masked_select(low).mean().item<double>() : 0.0;
    return r;
}

StanceDrift stance_drift(const at::Tensor& positions, double fps, const FootContactRule& rule, double min_pelvis_speed) {
    auto feet = feet_and_height(positions, fps, "stance_drift").first;
    auto p = positions.detach().to(at::kCPU, at::kDouble);
    const int64_t F = p.size(1);
    auto toes = feet.narrow(2, 2, 2).index_select(3, at::tensor({0, 2}, at::kLong));    // (N, F, 2, 2) xz
    auto pelvis = p.select(2, 0).index_select(2, at::tensor({0, 2}, at::kLong));        // (N, F, 2)
    auto toe_v = (toes.narrow(1, 1, F - 1) - toes.narrow(1, 0, F - 1)) * fps;           // (N, F-1, 2, 2)
    auto pel_v = (pelvis.narrow(1, 1, F - 1) - pelvis.narrow(1, 0, F - 1)) * fps;       // (N, F-1, 2)
    auto pel_speed = pel_v.norm(2, -1, true);
    auto dir = pel_v / pel_speed.clamp_min(1e-9);
    auto forward = (toe_v * dir.unsqueeze(2)).sum(-1);                                  // (N, F-1, 2)
    auto contact = foot_contacts(positions, fps, rule, "stance_drift").narrow(2, 2, 2).narrow(1, 0, F - 1);
    auto counted = contact.logical_and((pel_speed >= min_pelvis_speed).expand_as(contact));
    StanceDrift r;
    r.events = counted.sum().item<int64_t>();
    if (r.events > 0) r.forward = forward.masked_select(counted).mean().item<double>();
    return r;
}

double mean_acceleration(const at::Tensor& positions, double fps) {
    if (!positions.defined() || positions.dim() != 4 || positions.size(3) != 3 || positions.size(1) < 3)
        throw std::invalid_argument("mean_acceleration: expected positions (N, F >= 3, J, 3)");
    if (!(fps > 0) || !std::isfinite(fps)) throw std::invalid_argument("mean_acceleration: fps must be > 0");
    auto p = positions.detach().to(at::kCPU, at::kDouble);
    const int64_t F = p.size(1);
    auto a = p.narrow(1, 2, F - 2) - 2 * p.narrow(1, 1, F - 2) + p.narrow(1, 0, F - 2);
    return a.norm(2, -1).mean().item<double>() * fps * fps;
}

at::Tensor pelvis_speed(const at::Tensor& positions, double fps) {
    (void)feet_and_height(positions, fps, "pelvis_speed");  // checks the shape and fps
    auto pelvis = positions.detach().to(at::kCPU, at::kDouble).select(2, 0).index_select(2, at::tensor({0, 2}, at::kLong));
    const int64_t F = pelvis.size(1);
    return ((pelvis.narrow(1, 1, F - 1) - pelvis.narrow(1, 0, F - 1)).norm(2, -1) * fps).mean(1);
}

double recognition_accuracy(const at::Tensor& logits, const at::Tensor& labels) {
    if (!logits.defined() || logits.dim() != 2 || !labels.defined() || labels.dim() != 1 || labels.size(0) != logits.size(0))
        throw std::invalid_argument("recognition_accuracy: expected logits (N, K) and labels (N)");
    if (logits.size(0) == 0) throw std::invalid_argument("recognition_accuracy: no samples");
    auto pred = logits.detach().to(at::kCPU).argmax(1);
    return pred.eq(labels.to(at::kCPU).to(at::kLong)).to(at::kDouble).mean().item<double>();
}

}  // namespace vmdm
