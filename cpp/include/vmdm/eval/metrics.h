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

// Foot skating, after GMD's skate ratio (Karunratanakul et al. 2023) and PhysDiff's contact
// velocity (Yuan et al. 2023): a toe (SMPL foot joints 10 and 11) is in CONTACT at frame t when it is
// low (height above the window floor < max_height) AND vertically still (|y[t+1] - y[t]| * fps <
// max_vertical_speed). A foot that merely passes low over the floor in a stride is moving
// vertically, so it is not counted, and a real stance foot is. positions (N, F, J, 3), J >= 12,
// canonical windows (Y up); the floor of each window is its lowest foot-joint height over all frames
// (as `vmdm prepare` defines it). Horizontal speed at t is |p[t+1] - p[t]|_xz * fps, t < F - 1.
struct FootContactRule {
    double max_height = 0.05;          // m above the window floor
    double max_vertical_speed = 0.10;  // m/s
    double skate_speed = 0.50;         // m/s: a contact frame sliding faster skates (GMD: 2.5 cm per frame at 20 fps)
};
struct FootSkating {
    double speed = 0;             // m/s, mean horizontal toe speed over contact events (0 when there are none)
    double ratio = 0;             // share of contact events sliding faster than skate_speed
    double contact_fraction = 0;  // share of (window, frame, toe) events in contact: a model that
                                  // floats above the floor has no contacts and so no "skating"
};
FootSkating foot_skating(const at::Tensor& positions, double fps, const FootContactRule& rule = {});

// The project's earlier measure, kept for comparison under its own name: the mean horizontal speed
// of the foot joints 7, 8, 10, 11 over the frames in which they are merely LOW (toe below
// contact_height; ankle below contact_height plus its rest height above the toe, 5.6 cm on SMPL).
// It counts every low swing frame as contact, so it cannot tell sliding from stepping.
struct LowFootSpeed {
    double speed = 0;             // m/s, mean over low events
    double low_fraction = 0;      // share of (window, frame, joint) events that are low
};
LowFootSpeed low_foot_speed(const at::Tensor& positions, double fps, double contact_height = 0.05);

// Share of rows whose argmax over logits (N, K) equals labels (N) (int64 class ids).
double recognition_accuracy(const at::Tensor& logits, const at::Tensor& labels);

}  // namespace vmdm
