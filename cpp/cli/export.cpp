// vmdm export: a training checkpoint -> a sampling-only model file (no optimizer state; ~1/3 the size).
#include <filesystem>
#include <iostream>
#include <memory>

#include "commands.h"
#include "vmdm/diffusion/model.h"

namespace vmdm::cli {

void add_export_command(CLI::App& app) {
    auto in = std::make_shared<std::string>(), out = std::make_shared<std::string>();
    CLI::App* cmd = app.add_subcommand("export", "Write a checkpoint without its optimizer state (for sampling and bundling).");
    cmd->add_option("--model", *in, "training checkpoint (.pt)")->required()->check(CLI::ExistingFile);
    cmd->add_option("--out", *out, "output model (.pt)")->required();
    cmd->callback([in, out] {
        auto model = MotionModel::load(*in);
        model->save(*out);
        std::cout << "wrote " << *out << " (" << std::filesystem::file_size(*out) / 1024 << " KiB, " << model->net->num_parameters()
                  << " parameters, step " << model->meta.step << ")\n";
    });
}

}  // namespace vmdm::cli
