// A trained motion model: denoiser + everything needed to use it, saved as one checkpoint file.
//
// Checkpoint = one torch archive holding: "meta" (JSON text: format, format_version, representation,
// objective, loss weighting, skeleton, window, fps, label fields and vocabularies, network config,
// condition dropout, the full training config, step), "mean"/"std" (normalisation, per feature dim),
// "model" (weights) and, in training checkpoints, "optimizer" (Adam state). Written to a temporary
// file and renamed, so a crash never leaves a half-written checkpoint. Since format version 2 it also
// holds "checksum": CRC-32 over the meta text, mean, std and every weight, checked on load, so a
// truncated or edited file is refused by name (it detects corruption; it is not a signature).
// Version-1 files (no checksum) still load.
#pragma once
#include <ATen/ATen.h>

#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "vmdm/diffusion/denoiser.h"
#include "vmdm/diffusion/model_meta.h"
#include "vmdm/diffusion/schedule.h"
#include "vmdm/geometry/representations.h"
#include "vmdm/geometry/skeleton.h"

namespace vmdm {

// kCheckpointFormatVersion, kOldestCheckpointFormatVersion, CheckpointError and ModelMeta (with its
// JSON form) are declared in vmdm/diffusion/model_meta.h, torch-free, so the meta parsing can be fuzzed.

// "crc32:xxxxxxxx" over `text` and the bytes of `tensors` in order (each made contiguous on the CPU).
std::string content_checksum(const std::string& text, const std::vector<at::Tensor>& tensors);

class MotionModel {
public:
    MotionModel(ModelMeta meta, at::Tensor mean, at::Tensor std);
    ModelMeta meta;
    std::unique_ptr<Denoiser> net;
    CosineSchedule schedule;
    at::Tensor mean, std;  // (D) float32 feature statistics of the training split
    int file_format_version = kCheckpointFormatVersion;  // of the file it was loaded from (1: no checksum)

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

// `model` (no contact channels) with `extra_mean.numel()` channels appended to its features, for
// `vmdm train --init --contact-channels`: every weight is kept, the input's new columns and the
// output's new rows start at zero, so the widened network computes what `model` computed (the new
// channels are read as nothing and predicted as their mean). extra_mean/extra_std: (C) statistics
// of the new channels.
std::unique_ptr<MotionModel> with_contact_channels(const MotionModel& model, const at::Tensor& extra_mean,
                                                   const at::Tensor& extra_std);

// A training checkpoint's "train_weights" entry (the optimizer's weights beside their moving
// average, trainer.h), in parameter order; empty when the entry is absent (EMA off). For `extra`.
std::vector<at::Tensor> read_train_weights(torch::serialize::InputArchive& archive);

// A list of tensors as an archive entry, named "0", "1", ... in order (how train_weights and each
// ema_also average are stored); reading stops at the first missing index.
void write_tensor_list(torch::serialize::OutputArchive& archive, const std::string& key, const std::vector<at::Tensor>& tensors);
std::vector<at::Tensor> read_tensor_list(torch::serialize::InputArchive& archive);

// A further moving average of the weights kept by a training run (`vmdm train --ema-also`).
struct WeightAverage {
    double decay = 0;
    std::vector<at::Tensor> weights;  // in parameter order
};
// The checkpoint's "ema_also" entry: a "decays" tensor (float64) and one archive of tensors per
// decay, named by its index. read_extra_averages gives none when the entry is absent.
void write_extra_averages(torch::serialize::OutputArchive& archive, const std::vector<WeightAverage>& averages);
std::vector<WeightAverage> read_extra_averages(torch::serialize::InputArchive& archive);

}  // namespace vmdm
