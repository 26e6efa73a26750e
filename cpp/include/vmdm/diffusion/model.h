// A trained motion model: denoiser + everything needed to use it, saved as one checkpoint file.
//
// Checkpoint = one torch archive holding: "meta" (JSON text: format, format_version, representation,
// objective, loss weighting, skeleton, window, fps, label fields and vocabularies, network config,
// condition dropout, the full training config, step), "mean"/"std" (normalisation, per feature dim),
// "model" (weights) and, in training checkpoints, "optimizer" (Adam state). Written to a temporary
// file and renamed, so a crash never leaves a half-written checkpoint.
#pragma once
#include <ATen/ATen.h>

#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "vmdm/diffusion/denoiser.h"
#include "vmdm/diffusion/schedule.h"
#include "vmdm/geometry/representations.h"
#include "vmdm/geometry/skeleton.h"

namespace vmdm {

inline constexpr int kCheckpointFormatVersion = 1;

// A checkpoint that cannot be used: missing, truncated, not a vMDM checkpoint, or another format version.
class CheckpointError : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

struct ModelMeta {
    Representation representation = Representation::JP;
    Objective objective = Objective::V;
    LossWeighting weighting = LossWeighting::Paper;
    std::string skeleton = "smpl24";  // "smpl24" or "humanml22"
    int64_t window = 64;
    double fps = 30.0;
    double cond_dropout = 0.1;
    std::vector<std::string> label_fields;               // e.g. {"content", "style"}
    std::vector<std::vector<std::string>> vocabularies;  // per field, index = class id
    DenoiserConfig net;
    nlohmann::json train_config;  // as given to the trainer
    int64_t step = 0;

    nlohmann::json to_json() const;
    static ModelMeta from_json(const nlohmann::json& j);
    const Skeleton& skeleton_ref() const;
    // Class id of a label value; throws std::invalid_argument listing the valid values.
    int64_t label_id(const std::string& field, const std::string& value) const;
};

class MotionModel {
public:
    MotionModel(ModelMeta meta, at::Tensor mean, at::Tensor std);
    ModelMeta meta;
    std::unique_ptr<Denoiser> net;
    CosineSchedule schedule;
    at::Tensor mean, std;  // (D) float32 feature statistics of the training split

    at::Tensor normalize(const at::Tensor& features) const;    // (..., D)
    at::Tensor denormalize(const at::Tensor& normalized) const;
    void to(const at::Device& device);

    // Atomic save. `extra` may add entries (the trainer adds the optimizer state).
    void save(const std::string& path,
              const std::function<void(torch::serialize::OutputArchive&)>& extra = {}) const;
    // Throws CheckpointError with the path and the reason. `extra` reads additional entries.
    static std::unique_ptr<MotionModel> load(const std::string& path, const at::Device& device = at::kCPU,
                                             const std::function<void(torch::serialize::InputArchive&)>& extra = {});
    // The meta data alone (cheap: for `vmdm info` and the Blender panel's dropdowns).
    static ModelMeta read_meta(const std::string& path);
};

}  // namespace vmdm
