// Training vMDM / MDM (paper §3.4, §4.2; SPEC §5): `vmdm train`.
//
// Loss = w(t) * MSE(objective target, prediction)                       (v: w = alpha_bar, eq. 8)
//      + lambda_pos * L_pos + lambda_vel * L_vel + lambda_foot * L_fc    (eqs. 9-11, on x0_hat)
// The geometric terms compare joint positions of x0_hat after de-normalisation (FK for rotation
// representations, the features themselves for jp) with the data's canonical positions; L_fc is
// the predicted foot-joint velocity where the data says the foot is in contact.
//
// Determinism: every step draws its batch, timesteps, noise, condition dropout and network dropout
// from generators seeded with (seed, step), so a run resumed from a checkpoint reproduces the loss
// curve of an uninterrupted run, step for step (on the same device and thread count).
#pragma once
#include <atomic>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "vmdm/data/prepare.h"
#include "vmdm/diffusion/model.h"

namespace vmdm {

struct TrainConfig {
    std::string data;     // training-data .npz from `vmdm prepare`
    std::string out_dir;  // checkpoints, log.jsonl, loss.png
    std::string representation = "jp";
    std::string objective = "v";
    std::string weighting = "paper";
    std::string preset = "cpu";
    // Network size overrides (0 / negative = the preset's value).
    int64_t latent = 0, layers = 0, ffn = 0, heads = 0;
    double dropout = -1;
    int64_t steps = 2000;
    int64_t batch = 64;
    double lr = 1e-4;
    double lr_final = -1;  // < 0: constant lr (the paper); else linear decay from lr to lr_final
    int64_t lr_decay_from = 0;  // with lr_final: the lr stays at lr up to this step, then decays (0: from step 1)
    int64_t warmup = 0;         // > 0: the lr rises linearly over the first `warmup` steps (lr / warmup at step 1)
    // Every this many steps (-1: at every checkpoint; 0: never) the log line also gets the loss terms,
    // without dropout, of the weights sampling uses on up to 512 fixed test-split windows
    // ("heldout_<term>") and on as many fixed training windows ("fit_<term>"), each window with a
    // timestep and noise fixed for the run: comparable from step to step, and their gap shows overfitting.
    int64_t heldout_every = -1;
    uint64_t seed = 0;
    int64_t checkpoint_every = 500;
    int64_t log_every = 10;
    bool geo_loss = true;
    double lambda_pos = 1.0, lambda_vel = 1.0, lambda_foot = 1.0;
    double cond_dropout = 0.1;   // all label fields dropped together (classifier-free guidance)
    double field_dropout = 0.1;  // and each field on its own, so partial labels (style only) are learned
    std::vector<std::string> label_fields;  // empty: every label field of the data; {"none"}: unconditional
    int64_t max_windows = 0;                // > 0: only the first N training windows (tests, overfitting)
    bool resume = false;
    std::string device = "cpu";
    std::string precision = "fp32";        // "bf16": products in bfloat16, fp32 master weights (denoiser.h)
    // Data parallel (vmdm/diffusion/distributed.h): one process of a job launched torchrun-style.
    // `batch` is then per rank and the global batch is batch x world size (or global_batch, split
    // evenly over the ranks, when > 0); batches come from per-epoch permutations of the windows.
    bool distributed = false;
    int64_t global_batch = 0;
    std::string dist_backend = "auto";  // auto, gloo, nccl
    double dist_timeout_s = 180;        // a collective waiting longer fails the job
    double bucket_mb = 4;               // gradient all-reduce bucket size
    bool dist_overlap = true;           // all-reduce buckets during backward (autograd hooks)
    // Exponential moving average of the weights, updated after every optimizer step with the decay
    // min(ema_decay, (1 + step) / (10 + step)) (a warm-up, so the early average is not the random
    // initialisation). The checkpoint's "model" entry holds the average, which sampling, `vmdm eval`
    // and `vmdm export` use; the optimizer's own weights are kept beside it ("train_weights") for an
    // exact --resume. 0: off ("model" holds the optimizer's weights).
    double ema_decay = 0.9995;
    // Further averages with other decays (the same warm-up), updated beside the main one and kept in
    // the checkpoint's "ema_also" entry, so one run yields a decay sweep: `vmdm export --ema D` writes
    // the average with decay D. Each is restored exactly on --resume; one the checkpoint lacks starts
    // from the optimizer's weights.
    std::vector<double> ema_also;
    // Left-right mirrored copies of the training windows join the training set (prepare.h
    // append_mirrored_training_windows), so the feature statistics are those of the mirrored-
    // symmetric set; the test split is left as it is.
    bool mirror = false;
    // The model also predicts the data's foot contacts, as 4 channels after the representation's
    // features (model_meta.h contact_channels); sampling returns them, and locks on them when asked.
    bool contact_channels = false;
    // Fine-tuning: a trained model or checkpoint whose network, weights and feature normalisation
    // the run starts from (fresh optimizer, step 0; the EMA starts from these weights). Its
    // representation, objective, contact channels, features and label vocabularies must match the
    // data's; --preset and the size overrides are ignored. Empty: random initial weights.
    std::string init;
    bool progress = true;                   // progress bar on stderr
    bool plot = true;                       // loss.png at the end (matplotlib via /usr/bin/python3)

    nlohmann::json to_json() const;
};

// Condition dropout of one batch of label ids (B, K): every field of a row becomes -1 ("no label")
// with probability `all`, and each field on its own with probability `each`, from the default
// generator. A field is then unlabelled with probability all + (1 - all) * each.
at::Tensor drop_labels(const at::Tensor& labels, double all, double each);

struct TrainResult {
    int64_t steps_done = 0;
    double steps_per_second = 0;
    std::map<std::string, double> last_losses;  // the final step's terms
    std::string checkpoint;                     // path of the final checkpoint
    nlohmann::json distributed;                 // --distributed: world size, buckets, timings (else null)
    int64_t fused_optimizer_steps = 0;          // steps whose Adam + averages ran fused (adam_step.h); the rest LibTorch's
};

// The learning rate of optimizer step `step` (1-based): a linear warm-up over the first
// config.warmup steps (lr * step / warmup), then config.lr, and with config.lr_final >= 0 a linear
// decay that leaves lr after step max(1, lr_decay_from) and reaches lr_final at config.steps (a
// warm-up, stable, decay schedule; lr_decay_from 0 decays over the whole run, as before).
double learning_rate_at(const TrainConfig& config, int64_t step);

// Per-step callback (step, loss terms); return false to stop early (a checkpoint is written).
using TrainCallback = std::function<bool(int64_t, const std::map<std::string, double>&)>;

TrainResult train(const TrainConfig& config, const TrainCallback& callback = {});

// For `vmdm bench train`: median milliseconds of one optimizer step as train() takes it (Adam and
// one weight average, decay 0.9995), fused (one pass per parameter) and as LibTorch's Adam step
// followed by the average's own update, on copies of `params` with random gradients, alternating.
nlohmann::json time_optimizer_step(const std::vector<at::Tensor>& params, int repeats);

// One loss evaluation (no optimizer step) for a batch of windows: used by the trainer, the tests and
// the benchmark. x0 normalised features (B, W, D); positions (B, W, J, 3); contacts (B, W, 4);
// labels (B, K) or undefined; t (B); eps like x0.
std::map<std::string, at::Tensor> diffusion_loss(MotionModel& model, const at::Tensor& x0, const at::Tensor& positions,
                                                 const at::Tensor& contacts, const at::Tensor& labels, const at::Tensor& t,
                                                 const at::Tensor& eps, const TrainConfig& config);

// Normalised features and their statistics for a representation, from training data.
struct EncodedData {
    at::Tensor features;   // (N, W, D) float32, not normalised
    at::Tensor positions;  // (N, W, J, 3)
    at::Tensor contacts;   // (N, W, 4) float32
    at::Tensor labels;     // (N, K) int64 or undefined
    at::Tensor split;      // (N) uint8
    std::vector<std::string> label_fields;
    std::vector<std::vector<std::string>> vocabularies;
    std::string skeleton;
};
EncodedData encode_training_data(const TrainingData& data, Representation rep, const std::vector<std::string>& label_fields);
// Per-dimension mean and std over the training split. The std has a relative floor, 1% of the
// mean std over the dimensions, so near-constant dims (the zero padding of the root slot, joints
// that barely move) are not blown up to unit-variance noise.
std::pair<at::Tensor, at::Tensor> feature_statistics(const at::Tensor& features, const at::Tensor& split);

}  // namespace vmdm
