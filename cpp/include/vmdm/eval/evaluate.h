// `vmdm eval`: sample a model, score the samples against the real test split with every metric,
// and score the training split the same way as the real-vs-real floor (SPEC §6).
//
// What is compared with what:
//   model column: N generated motions vs the real test split's windows.
//   real column:  N windows drawn (without replacement, seeded; all of them when the split is
//                 smaller) from the TRAINING split vs the same test windows. Using as many real
//                 windows as generated ones keeps the sample-size bias of FID equal in both columns.
//   Diversity and smoothness describe one set: generated, train subset and (reference) test split.
//   Recognition accuracy: generated motions under the labels they were conditioned on; real column:
//   the test windows under their own labels (the evaluator never trained on them).
//
// Labels: N test windows are drawn with replacement (seeded) and their labels (the model's label
// fields) condition the samples, so the conditioning follows the test split's label distribution.
// Equal label combinations are sampled together in chunks of at most `batch` motions; chunk c (in
// the order of the sorted combinations) uses seed `seed + c`, so a report can be reproduced exactly.
//
// The evaluator reads joint positions: for jp models the generated features themselves, for
// rotation representations the FK of the decoded rotations.
#pragma once
#include <cstdint>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>

#include "vmdm/data/prepare.h"
#include "vmdm/diffusion/model.h"
#include "vmdm/diffusion/sampler.h"
#include "vmdm/eval/evaluator.h"
#include "vmdm/eval/metrics.h"

namespace vmdm {

struct EvalConfig {
    int64_t num = 1000;            // generated motions (the paper samples 1000)
    SampleConfig sample;           // sampler, steps, eta, guidance, smooth_sigma, seed (num and labels are set here)
    int64_t batch = 250;           // motions per sampler call
    uint64_t seed = 0;             // label draws, real subsets, KID subsets, diversity subsets
    int64_t kid_subsets = 100;     // KID averaged over this many subset pairs ...
    int64_t kid_subset_size = 1000;  // ... of this many rows (capped at the smaller set)
    int64_t k = 3;                 // precision / recall neighbourhood
    int64_t diversity_size = 200;  // S_d of eq. 15
    double smoothness_alpha = 100; // eq. 16 on joint positions in metres (1/m; per-frame accelerations are mm)
    FootContactRule contact;       // foot skating: what a toe contact is (metrics.h)
    double low_height = 0.05;      // the earlier low-foot speed measure's height, metres
};

// One set to score: evaluator outputs and what the set-level metrics read.
struct EvalSet {
    at::Tensor features;      // (N, d) evaluator features
    at::Tensor positions;     // (N, W, J, 3) joint positions
    at::Tensor rep_features;  // (N, W, D) features in the model's representation (undefined: skipped)
    std::vector<at::Tensor> logits;     // per evaluator head: (N, K) logits (empty or undefined: no accuracy)
    std::vector<at::Tensor> class_ids;  // per head: (N) the class each row should be (-1: left out)
};

// The metrics of one set against the reference (test split) features. NaN = not applicable.
struct SetMetrics {
    int64_t count = 0;
    double fid = 0, kid = 0, kid_std = 0, precision = 0, recall = 0, diversity = 0;
    double smoothness = 0;           // eq. 16 on joint positions (N, W, J * 3)
    double smoothness_features = 0;  // eq. 16 on the model's representation features
    double foot_skating = 0, skate_ratio = 0, contact_fraction = 0;  // foot_skating() of metrics.h
    double low_foot_speed = 0;       // the earlier measure (low_foot_speed() of metrics.h)
    double acceleration = 0;         // mean joint acceleration, m/s^2 (mean_acceleration() of metrics.h)
    double accuracy = 0;             // recognition accuracy of the first evaluator head
    int64_t accuracy_count = 0;      // rows the accuracy was computed on
    std::vector<std::pair<std::string, double>> head_accuracy;  // per head (name, accuracy); NaN: not applicable
    std::vector<int64_t> head_accuracy_count;
    nlohmann::json to_json() const;  // NaN -> null
};

SetMetrics score_set(const at::Tensor& reference_features, const EvalSet& set, double fps, const EvalConfig& config);

// Called with (done, total) generated motions.
using EvalProgress = std::function<void(int64_t, int64_t)>;

// The whole report as JSON: {"settings", "model", "real", "reference", "evaluator", "timings"}.
nlohmann::json evaluate_model(MotionModel& model, Evaluator& evaluator, const TrainingData& data, const EvalConfig& config,
                              const EvalProgress& progress = {});

// A readable table of a report from evaluate_model.
std::string format_eval_table(const nlohmann::json& report);

}  // namespace vmdm
