// Sampling (paper eq. 6, App. A.6; SPEC §5): DDPM ancestral with the posterior variance, DDIM with
// any step count and eta, classifier-free guidance, then Gaussian smoothing and decoding to Motions
// (rotation representations by FK; jp through inverse kinematics).
#pragma once
#include <ATen/ATen.h>

#include <atomic>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "vmdm/data/motion.h"
#include "vmdm/diffusion/model.h"

namespace vmdm {

struct SampleConfig {
    std::string sampler = "ddim";  // "ddpm" (always the model's 1000 steps) or "ddim"
    int64_t steps = 50;            // DDIM steps
    double eta = 0.0;              // DDIM stochasticity (1 at full steps = DDPM)
    int64_t num = 1;
    int64_t frames = 0;            // 0 = the model's training window
    double guidance = 1.0;         // classifier-free guidance scale s: uncond + s (cond - uncond)
    uint64_t seed = 0;             // row i of the batch draws all its noise from the stream (seed, first_row + i)
    uint64_t first_row = 0;        // (diffusion/noise.h), so a motion does not depend on the batch it was sampled in
                                   // and sample(num=1, first_row=i) remakes row i alone; seeds share no rows
    Precision precision = Precision::FP32;  // the network's matrix products (denoiser.h)
    std::map<std::string, std::string> labels;  // field -> value; fields left out are unconditioned
    std::optional<double> smooth_sigma;  // Gaussian filter on the features, frames (0 = off); unset: the model's
                                         // meta.smooth_sigma
    int ik_refine_iterations = 0;  // jp only: gradient steps after the closed-form IK
    // Foot locking after decoding (vmdm/geometry/foot_lock.h: toes low and slower than 1 m/s pinned,
    // two-bone leg IK); not with known values (inpainting keeps what it was given). Off here; the
    // CLI, the Python API and the add-on turn it on unless asked not to.
    bool foot_lock = false;
    // With foot_lock: first move the root so that planted toes stay put (foot_lock.h root_follow_feet),
    // leaving the leg IK only the residual. False: lock the legs alone.
    bool root_follow = true;
    // With foot_lock and a model with contact channels: the lock and the root correction find the
    // contacts from the toes' height and speed (false), as for a model without them, or follow the ones
    // the model predicted (true). False by default: measured on two trainings, the predicted contacts
    // doubled walks' stance drift for the same FID (docs/results/quality.md). SampleResult::contacts
    // holds the predicted ones either way.
    bool predicted_contacts = false;
    // Inpainting (sampling with known values): features (N or 1, F, D) in the model's representation
    // (not normalised) and a mask of the same shape, 1 where the value is known. At every step the
    // known part of x_t is replaced by the known values noised to that step (and by the values
    // themselves at the end, after smoothing), so the network completes the rest. Undefined: none.
    at::Tensor known;
    at::Tensor known_mask;
    int64_t inpaint_resample = 1;  // with known values: each step taken this many times (RePaint resampling)
};

// Called with (steps done, total); `cancel` (if given) is polled every step: when it turns true the
// sampler throws SamplingCancelled.
using SampleProgress = std::function<void(int64_t, int64_t)>;
struct SamplingCancelled : std::runtime_error {
    SamplingCancelled() : std::runtime_error("sampling cancelled") {}
};

// The network's raw output (in the model's objective) for x_t (B, F, D) at timesteps t (B).
using DenoiseFn = std::function<at::Tensor(const at::Tensor& x_t, const at::Tensor& t)>;

// The reverse process alone, on normalised features of `shape`, for any denoise function (used with
// oracle denoisers in tests). Row i's initial and per-step noise come from the stream (config.seed,
// config.first_row + i) of diffusion/noise.h.
// Inpainting: `known` and `mask` are normalised, broadcastable to `shape` (undefined: none). The
// known part is imposed before every step but not after the last, so the result is the network's
// own completion everywhere (sample() puts the known values back).
at::Tensor run_reverse_process(const CosineSchedule& schedule, Objective objective, const DenoiseFn& denoise,
                               at::IntArrayRef shape, const SampleConfig& config, const at::TensorOptions& options,
                               const SampleProgress& progress = {}, const std::atomic<bool>* cancel = nullptr,
                               const at::Tensor& known = {}, const at::Tensor& mask = {});

struct SampleResult {
    at::Tensor features;          // (N, F, D) de-normalised, smoothed features of the representation
    at::Tensor contacts;          // (N, F, 4) bool, the contacts a model with contact channels predicted
    std::vector<Motion> motions;  // decoded, with labels
    double ik_residual = 0;       // jp: mean |FK(IK) - positions|, metres
    at::Tensor unimposed;         // with known values: the features before the known ones were put back
};

SampleResult sample(MotionModel& model, const SampleConfig& config, const SampleProgress& progress = {},
                    const std::atomic<bool>* cancel = nullptr);

// One Motion from float64 tensors: poses and positions (F, J, 3), trans (F, 3).
Motion motion_from_tensors(const at::Tensor& poses, const at::Tensor& trans, const at::Tensor& positions, double fps,
                           const std::map<std::string, std::string>& labels, const std::string& source);

// Features (N, F, D) of a model's representation -> Motions (FK or IK), with the given labels. With
// foot_lock, `contacts` (N, F, 4) (predicted) replace the detected ones for the root correction and the lock.
std::vector<Motion> features_to_motions(const at::Tensor& features, Representation rep, const Skeleton& skeleton,
                                        double fps, const std::map<std::string, std::string>& labels,
                                        int ik_refine_iterations = 0, double* ik_residual = nullptr, bool foot_lock = false,
                                        bool root_follow = true, const at::Tensor& contacts = {});

}  // namespace vmdm
