// The evaluator network (SPEC §6): a motion classifier trained by the project on the real data's
// labels, whose penultimate layer gives the feature vectors FID, KID, precision/recall and diversity
// are computed on, and whose logits give the recognition accuracy of conditioned samples.
//
// Input: canonical joint positions (N, W, J, 3) at the training data's fps — the space common to
// every representation (jp samples are used as generated; rotation samples after FK). Per frame the
// network sees the joints relative to the pelvis (J * 3 values: the pose) and the pelvis displacement
// from the previous frame plus its height (4 values: the trajectory), each channel normalised with the
// training split's mean and std.
//
// Network: three 1-D temporal convolutions (kernel 5, ReLU; the last two with stride 2) over frames,
// mean- and max-pooling over time, dropout, a linear layer to `feature_dim` values = the FEATURES
// (taken before their activation, so no dimension is clipped to zero), then ReLU and a linear layer
// to the class LOGITS. Small on purpose: it trains in a minute or two on a CPU.
// The features are returned standardised with the training split's per-dimension mean and std
// (stored in the file): raw activations have arbitrary scales (hundreds here), which would make FID
// and, through the cubic kernel, KID huge; in z-units they read alike for every evaluator.
//
// Heads: one logits layer per head on the shared features. A head classifies one label field
// ("content", "style"), or several joined into one class per combination ({"content", "style"} ->
// "walk/tired"; only combinations the data has become classes). By default every label field of
// the data gets its own head, so `vmdm eval` reports recognition accuracy per field. Windows whose
// value of a head's field is "none" (a source without the field, such as CMU) are left out of that
// head's loss and accuracy; "none" is never a class.
//
// File: one torch archive: "meta" (JSON text: format "vmdm.evaluator", format_version, fields,
// classes, skeleton, joints, window, fps, network config, training config and accuracies), "mean" and
// "std" (input normalisation), "feature_mean" and "feature_std" (feature standardisation), "model"
// (weights; head 0's layer is "fc_logits", head k's "fc_logits_k"). Format version 2 (several
// heads); version 1 files (one head) are still read. Written atomically.
#pragma once
#include <ATen/ATen.h>

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "vmdm/data/prepare.h"

namespace vmdm {

inline constexpr int kEvaluatorFormatVersion = 2;

struct EvaluatorNetConfig {
    int64_t input_dim = 0;      // J * 3 + 4, set from the data
    int64_t hidden = 128;       // conv channels
    int64_t feature_dim = 64;   // size of the feature vector
    int64_t kernel = 5;
    std::vector<int64_t> head_classes;  // classes of each head
    double dropout = 0.5;

    nlohmann::json to_json() const;
    static EvaluatorNetConfig from_json(const nlohmann::json& j);
};

struct EvaluatorHead {
    std::vector<std::string> fields;   // label fields the classes are made of
    std::vector<std::string> classes;  // class names ("walk", or "walk/tired" for two fields)
    // "content", or "content/style" for a joint head.
    std::string name() const;
    // Class name of a label combination ({field: value}; values joined with '/'), or "" when the
    // labels lack one of `fields` or one of them is "none".
    std::string class_name(const std::map<std::string, std::string>& labels) const;
    // Class id, or -1 when the combination is not a class (or a field is missing or "none").
    int64_t class_id(const std::map<std::string, std::string>& labels) const;
};

class Evaluator {
public:
    Evaluator(EvaluatorNetConfig net, at::Tensor mean, at::Tensor std);
    ~Evaluator();
    Evaluator(const Evaluator&) = delete;
    Evaluator& operator=(const Evaluator&) = delete;

    EvaluatorNetConfig net;
    std::vector<EvaluatorHead> heads;  // one per net.head_classes entry
    std::string skeleton = "smpl24";
    int64_t num_joints = 24;
    int64_t window = 64;
    double fps = 30.0;
    at::Tensor mean, std;              // (input_dim) float32 input normalisation
    at::Tensor feature_mean, feature_std;  // (feature_dim) float32 standardisation of the features
    nlohmann::json train_info;         // training settings and accuracies (stored in the file)

    // Per-frame network input (N, W, input_dim), not normalised, from positions (N, W, J, 3).
    static at::Tensor input_features(const at::Tensor& positions);

    struct Output {
        at::Tensor features;  // (N, feature_dim) float32, standardised
        std::vector<at::Tensor> logits;  // per head: (N, classes of the head) float32
    };
    // Inference (no gradients, dropout off) in batches of `batch` windows.
    Output forward(const at::Tensor& positions, int64_t batch = 512);
    // Training-mode forward on normalised inputs (B, W, input_dim) -> logits per head, for the trainer.
    std::vector<at::Tensor> train_logits(const at::Tensor& normalized_input);
    std::vector<at::Tensor> parameters();
    void train(bool on);
    void to(const at::Device& device);
    at::Device device() const;

    void save(const std::string& path) const;
    // Throws CheckpointError (vmdm/diffusion/model.h) with the path and the reason.
    static std::unique_ptr<Evaluator> load(const std::string& path, const at::Device& device = at::kCPU);

private:
    std::string checksum(const std::string& meta_text) const;  // over meta, statistics and weights
    struct Impl;
    std::unique_ptr<Impl> impl_;
};

struct EvaluatorTrainConfig {
    // One entry per head: its field, or several for a joint head. Empty: every label field of the
    // data, one head each.
    std::vector<std::vector<std::string>> heads;
    int64_t steps = 1500;
    int64_t batch = 64;
    double lr = 1e-3;
    uint64_t seed = 0;
    int64_t eval_every = 250;  // steps between test-accuracy log lines (0: only at the end)
    EvaluatorNetConfig net;    // input_dim and num_classes are set from the data
    std::string device = "cpu";
};

struct EvaluatorHeadResult {
    std::string name;
    double train_accuracy = 0;
    double test_accuracy = 0;        // NaN when the data has no labelled test window
    double chance_uniform = 0;       // 1 / classes
    double chance_majority = 0;      // share of the most frequent class in the test split
    int64_t train_windows = 0, test_windows = 0;  // windows with a label for this head
};

struct EvaluatorTrainResult {
    std::unique_ptr<Evaluator> evaluator;
    std::vector<EvaluatorHeadResult> heads;
    int64_t train_windows = 0, test_windows = 0;
    double seconds = 0;
};

// Called every eval_every steps and at the end with {step, loss, train_accuracy and test_accuracy:
// {head name: accuracy} (train: of the recent batches)}.
using EvaluatorLog = std::function<void(const nlohmann::json&)>;

// The sum of the heads' cross-entropies with Adam on the training split's windows (batches, initial
// weights and dropout seeded with config.seed); test accuracy per head on the test split.
EvaluatorTrainResult train_evaluator(const TrainingData& data, const EvaluatorTrainConfig& config,
                                     const EvaluatorLog& log = {});

// Joint positions (N, W, J, 3) float32 of the windows of `split` (0 train, 1 test; -1 all).
at::Tensor split_positions(const TrainingData& data, int split);
// The class id under `head` of every window (N) of the data (-1: no label, or a combination the
// head does not know).
at::Tensor window_class_ids(const TrainingData& data, const EvaluatorHead& head);

}  // namespace vmdm
