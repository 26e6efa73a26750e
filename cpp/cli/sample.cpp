// vmdm sample: generate motions from a checkpoint. See vmdm/diffusion/sampler.h.
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>

#include "commands.h"
#include "vmdm/diffusion/sampler.h"
#include "vmdm/io/bvh.h"
#include "vmdm/io/npz.h"
#include "vmdm/progress.h"
#include "vmdm/runtime.h"

namespace fs = std::filesystem;

namespace vmdm::cli {

namespace {
struct SampleArgs {
    std::string model, out, precision = "fp32";
    std::vector<std::string> labels;
    SampleConfig config;
    bool no_progress = false;
};

// The samples as one .npz: format "vmdm.samples", poses (N, F, J, 3), trans (N, F, 3),
// positions (N, F, J, 3) float32, fps, skeleton, labels (JSON), settings (JSON).
void write_samples_npz(const std::string& path, const std::vector<Motion>& motions, const nlohmann::json& settings,
                       const std::string& skeleton) {
    const int64_t N = motions.size(), F = motions[0].num_frames, J = motions[0].num_joints;
    std::vector<double> poses, trans, positions;
    for (const auto& m : motions) {
        poses.insert(poses.end(), m.poses.begin(), m.poses.end());
        trans.insert(trans.end(), m.trans.begin(), m.trans.end());
        positions.insert(positions.end(), m.positions.begin(), m.positions.end());
    }
    NpzFile f(path);
    f.set("format", NpyArray::scalar_string("vmdm.samples"));
    f.set("poses", NpyArray::convert(DType::Float32, {N, F, J, 3}, poses));
    f.set("trans", NpyArray::convert(DType::Float32, {N, F, 3}, trans));
    f.set("positions", NpyArray::convert(DType::Float32, {N, F, J, 3}, positions));
    f.set("fps", NpyArray::scalar(motions[0].fps));
    f.set("skeleton", NpyArray::scalar_string(skeleton));
    f.set("labels", NpyArray::scalar_string(nlohmann::json(motions[0].labels).dump()));
    f.set("settings", NpyArray::scalar_string(settings.dump()));
    write_npz(path, f);
}
}  // namespace

void add_sample_command(CLI::App& app) {
    auto a = std::make_shared<SampleArgs>();
    CLI::App* cmd = app.add_subcommand("sample", "Generate motions with a trained model (DDPM or DDIM, guidance, smoothing).");
    cmd->footer(
        "Output: FILE.npz (all motions: poses, trans, positions, fps, labels, settings) or FILE.bvh\n"
        "(SMPL skeleton; with --num > 1, FILE_000.bvh, FILE_001.bvh, ...).\n"
        "Example: vmdm sample --model runs/jp_v/checkpoint.pt --out walk.bvh --label content=walk --label style=tired");
    cmd->add_option("--model", a->model, "checkpoint (.pt)")->required()->check(CLI::ExistingFile);
    cmd->add_option("--out", a->out, "output .npz or .bvh")->required();
    cmd->add_option("--num", a->config.num, "number of motions")->capture_default_str();
    cmd->add_option("--sampler", a->config.sampler, "ddpm (1000 steps) or ddim")->capture_default_str();
    cmd->add_option("--steps", a->config.steps, "DDIM steps")->capture_default_str();
    cmd->add_option("--eta", a->config.eta, "DDIM eta (0 deterministic, 1 = DDPM-like)")->capture_default_str();
    cmd->add_option("--label", a->labels, "label as field=value (repeatable), e.g. --label content=walk");
    cmd->add_option("--guidance", a->config.guidance, "classifier-free guidance scale (1 = conditional only)")->capture_default_str();
    cmd->add_option("--seed", a->config.seed, "random seed (same seed, same motions)")->capture_default_str();
    cmd->add_option("--smooth", a->config.smooth_sigma, "Gaussian filter sigma in frames (0 = off)")->capture_default_str();
    cmd->add_option("--frames", a->config.frames, "frames per motion (default: the model's window)");
    cmd->add_option("--ik-refine", a->config.ik_refine_iterations, "jp models: gradient IK steps after the closed form");
    cmd->add_option("--precision", a->precision,
                    "fp32, or bf16: the network's matrix products in bfloat16 (fp32 accumulation), ~2x faster on CPUs "
                    "with AVX-512-BF16 or AMX")
        ->check(CLI::IsMember({"fp32", "bf16"}))
        ->capture_default_str();
    cmd->add_flag("--no-progress", a->no_progress, "no progress bar");
    cmd->callback([a] {
        configure_runtime();
        for (const auto& l : a->labels) {
            auto eq = l.find('=');
            if (eq == std::string::npos || eq == 0)
                throw std::invalid_argument("--label '" + l + "': expected field=value, e.g. content=walk");
            a->config.labels[l.substr(0, eq)] = l.substr(eq + 1);
        }
        const auto ext = fs::path(a->out).extension().string();
        if (ext != ".npz" && ext != ".bvh") throw std::invalid_argument("--out must end in .npz or .bvh, got '" + a->out + "'");
        auto model = MotionModel::load(a->model);
        auto t0 = std::chrono::steady_clock::now();
        std::unique_ptr<ProgressBar> bar;
        SampleProgress progress;
        if (!a->no_progress)
            progress = [&](int64_t done, int64_t total) {
                if (!bar) bar = std::make_unique<ProgressBar>("sample", total, "steps");
                bar->tick(done - bar->done());
            };
        a->config.precision = precision_from_name(a->precision);
        auto result = sample(*model, a->config, progress);
        bar.reset();
        nlohmann::json settings = {{"model", a->model}, {"sampler", a->config.sampler}, {"steps", a->config.steps},
                                   {"eta", a->config.eta}, {"guidance", a->config.guidance}, {"seed", a->config.seed}, {"precision", a->precision},
                                   {"smooth", a->config.smooth_sigma}, {"num", a->config.num},
                                   {"frames", result.motions[0].num_frames}, {"labels", a->config.labels},
                                   {"representation", representation_name(model->meta.representation)},
                                   {"objective", objective_name(model->meta.objective)}, {"ik_residual_m", result.ik_residual},
                                   {"command", command_line()}};
        std::vector<std::string> written;
        if (ext == ".npz") {
            write_samples_npz(a->out, result.motions, settings, model->meta.skeleton);
            written.push_back(a->out);
        } else {
            if (model->meta.skeleton != "smpl24") throw std::invalid_argument("BVH output needs an SMPL-24 model; use .npz");
            for (size_t i = 0; i < result.motions.size(); ++i) {
                std::string path = a->out;
                if (result.motions.size() > 1) {
                    char suffix[16];
                    std::snprintf(suffix, sizeof suffix, "_%03zu", i);
                    path = (fs::path(a->out).parent_path() / (fs::path(a->out).stem().string() + suffix + ".bvh")).string();
                }
                const auto& m = result.motions[i];
                write_bvh_smpl(path, m.poses, m.trans, m.fps);
                written.push_back(path);
            }
        }
        const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        std::cout << "generated " << result.motions.size() << " motion(s) of " << result.motions[0].num_frames << " frames in "
                  << el << " s";
        if (model->meta.representation == Representation::JP) std::cout << " (IK residual " << result.ik_residual * 1000 << " mm)";
        std::cout << "\n";
        for (const auto& w : written) std::cout << "wrote " << w << "\n";
    });
}

}  // namespace vmdm::cli
