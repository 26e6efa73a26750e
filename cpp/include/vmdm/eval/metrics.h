// Evaluation metrics (paper §4.3, App. A.3; SPEC §6) on evaluator feature vectors and joint positions.
//
// Feature sets are (N, d) tensors (float32 or float64; every computation runs in float64). "real"
// is the reference set, "gen" the set under test; for the real-vs-real floor pass another real set
// as "gen". Smoothness (eq. 16) is vmdm::smoothness in vmdm/geometry/smoothing.h.
#pragma once
#include <ATen/ATen.h>

#include "vmdm/geometry/contacts.h"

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
// velocity (Yuan et al. 2023): the mean horizontal speed of the toes (SMPL foot joints 10 and 11)
// over the frames where they are in contact by the project's one rule (geometry/contacts.h: low
// above the window floor AND vertically still), so a foot merely passing low over the floor in a
// stride is not counted, and a real stance foot is. positions (N, F, J, 3), J >= 12, canonical
// windows (Y up). Horizontal speed at t is |p[t+1] - p[t]|_xz * fps, t < F - 1.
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

// Stance drift: how far a planted foot travels with the body. Over the toe contact events of
// foot_skating (the one rule of geometry/contacts.h, frames t -> t+1), the toe's horizontal velocity
// projected on the pelvis's horizontal direction of travel at t (frames where the pelvis moves
// slower than min_pelvis_speed have no direction and are left out). Positive: the foot slides
// forward, the legs step less than the body travels (real walks: ~0.1 m/s).
struct StanceDrift {
    double forward = 0;      // m/s, mean over the events (0 when there are none)
    int64_t events = 0;      // (window, frame, toe) events counted
};
StanceDrift stance_drift(const at::Tensor& positions, double fps, const FootContactRule& rule = {},
                         double min_pelvis_speed = 0.2);

// Mean joint acceleration |p[t+1] - 2 p[t] + p[t-1]| * fps^2 over windows, frames and joints (m/s^2):
// over-smoothed motion has too little of it, jittery motion too much. positions (N, F >= 3, J, 3).
double mean_acceleration(const at::Tensor& positions, double fps);

// Mean horizontal pelvis speed of each window (m/s): positions (N, F, J, 3) -> (N) float64.
at::Tensor pelvis_speed(const at::Tensor& positions, double fps);

// Share of rows whose argmax over logits (N, K) equals labels (N) (int64 class ids).
double recognition_accuracy(const at::Tensor& logits, const at::Tensor& labels);

}  // namespace vmdm
