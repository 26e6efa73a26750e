// vmdm eval: sample a model and score it with every metric against the real test split, next to the
// real-vs-real floor (train split vs test split). See vmdm/eval/evaluate.h.
#include <chrono>
#include <cstdio>
#include <iostream>
#include <memory>

#include "commands.h"
#include "vmdm/eval/evaluate.h"
#include "vmdm/io/atomic_file.h"
#include "vmdm/runtime.h"

namespace vmdm::cli {

namespace {
struct EvalArgs {
    std::string model, evaluator, data, json, device = "cpu", precision = "fp32";
    EvalConfig config;
    bool no_progress = false;
    double smooth = -1;  // < 0: the model's own sigma
    bool no_root_follow = false;
    bool predicted_contacts = false;
};
}  // namespace

void add_eval_command(CLI::App& app) {
    auto a = std::make_shared<EvalArgs>();
    CLI::App* cmd = app.add_subcommand("eval", "Score a model: FID, KID, precision, recall, diversity, smoothness, foot skating, recognition accuracy.");
    cmd->footer(
        "Samples --num motions conditioned on labels drawn from the test split, and compares them with the\n"
        "test split; the same metrics for training windows vs the test split give the real-vs-real floor.\n"
        "Prints a table; --json writes everything (metrics, settings, seeds, timings).\n"
        "Example: vmdm eval --model runs/jp_v/checkpoint.pt --evaluator eval.pt --data bandai.npz --num 500 --json jp_v.json");
    cmd->add_option("--model", a->model, "model checkpoint (.pt)")->required()->check(CLI::ExistingFile);
    cmd->add_option("--evaluator", a->evaluator, "evaluator from `vmdm train-evaluator`")->required()->check(CLI::ExistingFile);
    cmd->add_option("--data", a->data, "training-data .npz (its test split is the reference)")->required()->check(CLI::ExistingFile);
    cmd->add_option("--num", a->config.num, "generated motions")->capture_default_str()->check(number_in(1));
    cmd->add_option("--sampler", a->config.sample.sampler, "ddpm (1000 steps) or ddim")->capture_default_str();
    cmd->add_option("--steps", a->config.sample.steps, "DDIM steps")->capture_default_str()->check(number_in(1));
    cmd->add_option("--eta", a->config.sample.eta, "DDIM eta")->capture_default_str()->check(number_in(0));
    cmd->add_option("--guidance", a->config.sample.guidance, "classifier-free guidance scale")->capture_default_str()->check(number_in(-1e6, 1e6));
    cmd->add_option("--smooth", a->smooth, "Gaussian filter sigma in frames (0 = off; default: the model's own)")->check(number_in(0, 1e4));
    cmd->add_option("--seed", a->config.sample.seed, "sampling seed (motion i draws the noise of (seed, i))")->capture_default_str();
    cmd->add_option("--metric-seed", a->config.seed, "seed of the label draws and of the metrics' random subsets")->capture_default_str();
    cmd->add_option("--batch", a->config.batch, "motions per sampler call")->capture_default_str()->check(number_in(1));
    cmd->add_option("--kid-subsets", a->config.kid_subsets, "KID: number of subset pairs averaged (1 with --kid-subset-size 0: full sets)")->capture_default_str()->check(number_in(1));
    cmd->add_option("--kid-subset-size", a->config.kid_subset_size, "KID: rows per subset (capped at the smaller set)")->capture_default_str();
    cmd->add_option("--k", a->config.k, "precision/recall: k of the k-NN radii")->capture_default_str()->check(number_in(1));
    cmd->add_option("--diversity-size", a->config.diversity_size, "diversity: subset size S_d")->capture_default_str()->check(number_in(1));
    cmd->add_option("--alpha", a->config.smoothness_alpha, "smoothness sensitivity alpha (eq. 16)")->capture_default_str()->check(number_in(0, 1e30, true));
    cmd->add_option("--contact-height", a->config.contact.max_height, "foot skating: a toe in contact is lower than this above the floor, m")
        ->capture_default_str();
    cmd->add_option("--contact-vertical-speed", a->config.contact.max_vertical_speed,
                    "foot skating: ... and moves vertically slower than this, m/s")
        ->capture_default_str();
    cmd->add_option("--skate-speed", a->config.contact.skate_speed, "skate ratio: a contact frame sliding faster than this skates, m/s")
        ->capture_default_str();
    cmd->add_option("--json", a->json, "write the report as JSON");
    cmd->add_option("--device", a->device, "cpu or cuda (where LibTorch has CUDA)")->capture_default_str();
    cmd->add_option("--precision", a->precision, "fp32 or bf16 (the sampler's matrix products)")
        ->check(CLI::IsMember({"fp32", "bf16"}))
        ->capture_default_str();
    cmd->add_flag("--foot-lock", a->config.sample.foot_lock,
                  "pin sliding feet after sampling, as `vmdm sample` does (default: score the network's motions as decoded)");
    cmd->add_flag("--no-root-follow", a->no_root_follow, "with --foot-lock: lock the legs alone, without moving the root first");
    cmd->add_flag("--predicted-contacts", a->predicted_contacts,
                  "with --foot-lock and a model with contact channels: lock on the contacts it predicted (default: found from the toes' height and speed)");
    cmd->add_flag("--no-progress", a->no_progress, "no progress line");
    cmd->callback([a] {
        configure_runtime();
        a->config.sample.precision = precision_from_name(a->precision);
        if (a->smooth >= 0) a->config.sample.smooth_sigma = a->smooth;
        a->config.sample.root_follow = !a->no_root_follow;
        a->config.sample.predicted_contacts = a->predicted_contacts;
        const at::Device device = parse_device(a->device);
        auto model = MotionModel::load(a->model, device);
        auto evaluator = Evaluator::load(a->evaluator, device);
        auto data = load_training_data(a->data);
        const auto t0 = std::chrono::steady_clock::now();
        EvalProgress progress;
        if (!a->no_progress)
            progress = [t0](int64_t done, int64_t total) {
                const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
                std::fprintf(stderr, "\rsampled %lld/%lld motions, %.1f s", static_cast<long long>(done), static_cast<long long>(total), el);
                if (done == total) std::fprintf(stderr, "\n");
            };
        auto report = evaluate_model(*model, *evaluator, data, a->config, progress);
        report["settings"]["model"] = a->model;
        report["settings"]["evaluator"] = a->evaluator;
        report["settings"]["data"] = a->data;
        report["settings"]["device"] = a->device;
        report["settings"]["command"] = command_line();
        std::cout << format_eval_table(report);
        if (!a->json.empty()) {
            const std::string text = report.dump(2) + "\n";
            AtomicFile out(a->json);  // a report is either complete or absent
            out.write(text.data(), text.size());
            out.commit();
            std::cout << "wrote " << a->json << "\n";
        }
    });
}

}  // namespace vmdm::cli
