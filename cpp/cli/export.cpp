// vmdm export: a training checkpoint -> a sampling-only model file (no optimizer state; ~1/3 the size).
#include <ATen/core/grad_mode.h>  // at::NoGradGuard (not reached through ATen.h in LibTorch 2.x)
#include <algorithm>
#include <filesystem>
#include <iostream>
#include <memory>
#include <sstream>

#include "commands.h"
#include <torch/serialize/input-archive.h>

#include "vmdm/diffusion/model.h"

namespace vmdm::cli {

namespace {
struct ExportArgs {
    std::string in, out;
    bool train_weights = false;
    double smooth = -1;  // < 0: keep the checkpoint's
    double ema = -1;     // < 0: the average stored as the model (the run's --ema)
};
}  // namespace

void add_export_command(CLI::App& app) {
    auto a = std::make_shared<ExportArgs>();
    CLI::App* cmd = app.add_subcommand("export", "Write a checkpoint without its optimizer state (for sampling and bundling).");
    cmd->footer("The model written is the checkpoint's weight average (EMA; `vmdm train --ema`) where the run kept one.");
    cmd->add_option("--model", a->in, "training checkpoint (.pt)")->required()->check(CLI::ExistingFile);
    cmd->add_option("--out", a->out, "output model (.pt)")->required();
    cmd->add_flag("--train-weights", a->train_weights, "write the optimizer's own weights instead of their moving average");
    cmd->add_option("--ema", a->ema,
                    "write the weight average with this decay: the run's --ema (the stored model) or one of its --ema-also")
        ->check(number_in(0, 1, true))
        ->excludes("--train-weights");
    cmd->add_option("--smooth", a->smooth, "store this Gaussian filter sigma (frames, 0 = none) as the model's sampling default")
        ->check(number_in(0, 1e4));
    cmd->callback([a] {
        std::vector<at::Tensor> own;
        std::vector<WeightAverage> extra;
        auto model = MotionModel::load(a->in, at::kCPU, [&](torch::serialize::InputArchive& archive) {
            if (a->train_weights) own = read_train_weights(archive);
            if (a->ema > 0) extra = read_extra_averages(archive);
        });
        auto average_of = [](double decay) {
            std::ostringstream w;
            w << "weight average, decay " << decay;
            return w.str();
        };
        const auto& cfg = model->meta.train_config;
        const double stored = cfg.is_object() ? cfg.value("ema_decay", 0.0) : 0.0;
        // Which weights the file holds, recorded for `vmdm info` (the run's ema_decay alone would call
        // optimizer weights an average); a re-export of an export keeps what was chosen then.
        std::string what = a->train_weights ? "optimizer weights"
                           : cfg.is_object() && cfg.contains("exported_weights") && cfg["exported_weights"].is_string()
                               ? cfg["exported_weights"].get<std::string>()
                           : stored > 0 ? average_of(stored)
                                        : "optimizer weights";
        if (a->ema > 0) {
            auto found = std::find_if(extra.begin(), extra.end(), [&](const WeightAverage& w) { return w.decay == a->ema; });
            if (found != extra.end()) {
                own = found->weights;
            } else if (stored != a->ema) {
                std::ostringstream msg;
                msg << a->in << ": has no weight average with decay " << a->ema << "; it holds ";
                if (stored > 0) msg << stored << " (the stored model)";
                else msg << "none as the stored model (trained with --ema 0)";
                for (const auto& w : extra) msg << ", " << w.decay;
                msg << " (`vmdm train --ema-also` keeps more)";
                throw std::invalid_argument(msg.str());
            }
            what = average_of(a->ema);
        }
        if (a->train_weights && own.empty())
            throw std::invalid_argument(a->in + ": has no train_weights entry (trained without --ema), so its weights are already the optimizer's");
        if (!own.empty()) {  // the optimizer's weights or an --ema-also average replace the stored ones
            auto params = model->net->parameters();
            if (own.size() != params.size())
                throw CheckpointError(a->in + ": " + (a->train_weights ? "train_weights" : "ema_also") + " holds " +
                                      std::to_string(own.size()) + " tensors, the network has " + std::to_string(params.size()));
            at::NoGradGuard no_grad;
            for (size_t i = 0; i < own.size(); ++i) params[i].copy_(own[i]);
        }
        if (a->smooth >= 0) model->meta.smooth_sigma = a->smooth;
        if (model->meta.train_config.is_object()) model->meta.train_config["exported_weights"] = what;
        model->save(a->out);
        std::cout << "wrote " << a->out << " (" << std::filesystem::file_size(a->out) / 1024 << " KiB, " << model->net->num_parameters()
                  << " parameters, step " << model->meta.step << ", " << what
                  << ", smoothing sigma " << model->meta.smooth_sigma << ")\n";
    });
}

}  // namespace vmdm::cli
