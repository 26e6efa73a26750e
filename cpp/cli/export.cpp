// vmdm export: a training checkpoint -> a sampling-only model file (no optimizer state; ~1/3 the size).
#include <ATen/core/grad_mode.h>  // at::NoGradGuard (not reached through ATen.h in LibTorch 2.x)
#include <filesystem>
#include <iostream>
#include <memory>

#include "commands.h"
#include <torch/serialize/input-archive.h>

#include "vmdm/diffusion/model.h"

namespace vmdm::cli {

namespace {
struct ExportArgs {
    std::string in, out;
    bool train_weights = false;
    double smooth = -1;  // < 0: keep the checkpoint's
};
}  // namespace

void add_export_command(CLI::App& app) {
    auto a = std::make_shared<ExportArgs>();
    CLI::App* cmd = app.add_subcommand("export", "Write a checkpoint without its optimizer state (for sampling and bundling).");
    cmd->footer("The model written is the checkpoint's weight average (EMA; `vmdm train --ema`) where the run kept one.");
    cmd->add_option("--model", a->in, "training checkpoint (.pt)")->required()->check(CLI::ExistingFile);
    cmd->add_option("--out", a->out, "output model (.pt)")->required();
    cmd->add_flag("--train-weights", a->train_weights, "write the optimizer's own weights instead of their moving average");
    cmd->add_option("--smooth", a->smooth, "store this Gaussian filter sigma (frames, 0 = none) as the model's sampling default")
        ->check(number_in(0, 1e4));
    cmd->callback([a] {
        std::vector<at::Tensor> own;
        auto model = MotionModel::load(a->in, at::kCPU, [&](torch::serialize::InputArchive& archive) {
            if (a->train_weights) own = read_train_weights(archive);
        });
        if (a->train_weights) {
            auto params = model->net->parameters();
            if (own.empty()) throw std::invalid_argument(a->in + ": has no train_weights entry (trained without --ema), so its weights are already the optimizer's");
            if (own.size() != params.size())
                throw CheckpointError(a->in + ": train_weights holds " + std::to_string(own.size()) + " tensors, the network has " +
                                      std::to_string(params.size()));
            at::NoGradGuard no_grad;
            for (size_t i = 0; i < own.size(); ++i) params[i].copy_(own[i]);
        }
        if (a->smooth >= 0) model->meta.smooth_sigma = a->smooth;
        model->save(a->out);
        std::cout << "wrote " << a->out << " (" << std::filesystem::file_size(a->out) / 1024 << " KiB, " << model->net->num_parameters()
                  << " parameters, step " << model->meta.step << ", " << (a->train_weights ? "optimizer weights" : "weights as stored")
                  << ", smoothing sigma " << model->meta.smooth_sigma << ")\n";
    });
}

}  // namespace vmdm::cli
