// Evaluation metrics (paper §4.3, App. A.3; SPEC §6) on evaluator feature vectors and joint positions.
//
// Feature sets are (N, d) tensors (float32 or float64; every computation runs in float64). "real"
// is the reference set, "gen" the set under test; for the real-vs-real floor pass another real set
// as "gen". Smoothness (eq. 16) is vmdm::smoothness in vmdm/geometry/smoothing.h.
#pragma once
#include <ATen/ATen.h>

#include <cstdint>

namespace vmdm {

// Fréchet distance between Gaussians fitted to the two sets (eq. 13):
//   |mu_r - mu_g|^2 + tr(S_r + S_g - 2 (S_r S_g)^1/2),   S = unbiased covariance (N - 1).
// tr((S_r S_g)^1/2) is computed as tr((S_r^1/2 S_g S_r^1/2)^1/2): that matrix is symmetric PSD, so
// two symmetric eigen-decompositions give it stably (no complex square roots, no sqrtm iterations).
// Each set needs at least 2 rows.
double fid(const at::Tensor& real, const at::Tensor& gen);

// Kernel Inception Distance: the unbiased estimate of MMD^2 with the cubic polynomial kernel
// k(x, y) = (x.y / d + 1)^3 (Bińkowski et al. 2018). With subsets > 1 (or subset_size > 0) the
// estimate is averaged over `subsets` random pairs of subsets of subset_size rows each (drawn
// without replacement, seeded), as the reference implementations do; subset_size 0 = the smaller
// set's size. subsets = 1 and subset_size = 0: one estimate on the full sets (no sampling).
// Unbiased, so it can be slightly negative for sets from the same distribution.
struct KidResult {
    double mean = 0;  // KID
    double std = 0;   // spread over the subsets (0 for one estimate)
};
KidResult kid(const at::Tensor& real, const at::Tensor& gen, int64_t subsets = 1, int64_t subset_size = 0,
              uint64_t seed = 0);

// Improved precision and recall (Kynkäänniemi et al. 2019): each sample of a set defines a ball whose
// radius is the distance to its k-th nearest neighbour within its own set (itself excluded); the
// union of the balls is the set's manifold.
//   precision = fraction of gen samples inside the real manifold (fidelity)
//   recall    = fraction of real samples inside the gen manifold (coverage)
// Each set needs more than k rows.
struct PrecisionRecall {
    double precision = 0;
    double recall = 0;
};
PrecisionRecall precision_recall(const at::Tensor& real, const at::Tensor& gen, int64_t k = 3);

// Diversity of ONE set (eq. 15, Guo et al. 2020): two index lists of subset_size samples are drawn
// independently without replacement (seeded), and the mean distance |f[a_i] - f[b_i]| is returned.
// A set smaller than subset_size uses all of its rows in each list. For N(0, I_d), ~sqrt(2 d).
double diversity(const at::Tensor& features, int64_t subset_size = 200, uint64_t seed = 0);

// Foot skating: the mean horizontal (x, z) speed, m/s, of the foot joints 7, 8, 10, 11 (left/right
// ankle, left/right foot) over the frames in which they touch the ground. positions (N, F, J, 3),
// J >= 12, canonical windows (Y up). The floor of each window is its lowest foot-joint height over
// all frames (as `vmdm prepare` defines it). A foot (toe) joint is in contact at frame t when its
// height above the floor is below `contact_height`; an ankle when it is below contact_height plus the
// ankle's rest height above the foot joint (5.6 cm on SMPL), since a flat foot holds the ankle there.
// Speed at frame t is |p[t+1] - p[t]|_xz * fps, for t < F - 1.
struct FootSkating {
    double speed = 0;             // m/s, mean over contact events (0 when there are none)
    double contact_fraction = 0;  // share of (window, frame, joint) events in contact: a model that
                                  // floats above the floor has no contacts and so no "skating"
};
FootSkating foot_skating(const at::Tensor& positions, double fps, double contact_height = 0.05);

// Share of rows whose argmax over logits (N, K) equals labels (N) (int64 class ids).
double recognition_accuracy(const at::Tensor& logits, const at::Tensor& labels);

}  // namespace vmdm
