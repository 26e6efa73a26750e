#include "vmdm/bench.h"

#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <chrono>

#include "vmdm/diffusion/sampler.h"
#include "vmdm/diffusion/trainer.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/representations.h"

namespace vmdm {

namespace {
double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

template <class Fn>
double best_seconds(int repeats, Fn&& fn) {
    fn();  // warm-up
    double best = 1e30;
    for (int i = 0; i < repeats; ++i) {
        double t0 = now();
        fn();
        best = std::min(best, now() - t0);
    }
    return best;
}

std::unique_ptr<MotionModel> random_model(const std::string& preset, Representation rep, Objective objective) {
    ModelMeta meta;
    meta.representation = rep;
    meta.objective = objective;
    meta.net = DenoiserConfig::preset(preset);
    meta.net.feature_dim = feature_dim(rep, 24);
    meta.label_fields = {"content", "style"};
    meta.vocabularies = {std::vector<std::string>(10, "c"), std::vector<std::string>(7, "s")};
    meta.net.label_sizes = {10, 7};
    return std::make_unique<MotionModel>(meta, at::zeros({meta.net.feature_dim}), at::ones({meta.net.feature_dim}));
}
}  // namespace

double matmul_gflops(int64_t n, int repeats) {
    auto a = at::randn({n, n}), b = at::randn({n, n});
    double t = best_seconds(repeats, [&] { at::mm(a, b); });
    return 2.0 * n * n * n / t / 1e9;
}

nlohmann::json bench_fk(int64_t B, int64_t F, int repeats) {
    const int64_t frames = B * F;
    const auto& skel = Skeleton::smpl24();
    at::manual_seed(0);
    auto poses = at::randn({B, F, 24, 3}) * 0.5;
    auto trans = at::randn({B, F, 3});
    nlohmann::json out = {{"batch", B}, {"frames_per_window", F}, {"dtype", "float32"}, {"torch_threads", at::get_num_threads()}};
    out["fk_frames_per_s"] = frames / best_seconds(repeats, [&] { forward_kinematics_axis_angle(poses, trans, skel); });
    auto pr = poses.clone().requires_grad_(true);
    out["fk_forward_backward_frames_per_s"] = frames / best_seconds(repeats, [&] {
        forward_kinematics_axis_angle(pr, trans, skel).positions.sum().backward();
    });
    for (auto rep : all_representations()) {
        auto feats = encode(rep, poses, trans, skel);
        out["encode_frames_per_s"][representation_name(rep)] = frames / best_seconds(repeats, [&] { encode(rep, poses, trans, skel); });
        out["decode_frames_per_s"][representation_name(rep)] = frames / best_seconds(repeats, [&] { decode(rep, feats, skel); });
    }
    return out;
}

nlohmann::json bench_train(const std::vector<std::string>& presets, int64_t B, int warmup, int steps) {
    nlohmann::json out = {{"batch", B}, {"window", 64}, {"timed_steps", steps}, {"torch_threads", at::get_num_threads()}};
    const int64_t W = 64;
    for (const auto& preset : presets) {
        double jp_geo = 0;
        for (auto rep : all_representations()) {
            for (bool geo : {false, true}) {
                auto model = random_model(preset, rep, Objective::V);
                model->net->train(true);
                std::vector<at::Tensor> params = model->net->parameters();
                at::manual_seed(0);
                auto x0 = at::randn({B, W, model->meta.net.feature_dim});
                auto positions = at::randn({B, W, 24, 3});
                auto contacts = (at::rand({B, W, 4}) < 0.5).to(at::kFloat);
                auto labels = at::zeros({B, 2}, at::kLong);
                TrainConfig cfg;
                cfg.geo_loss = geo;
                // Plain SGD-like update (the optimizer's cost is the same for every representation).
                auto step = [&] {
                    auto t = at::randint(0, 1000, {B}, at::kLong);
                    auto eps = at::randn(x0.sizes());
                    auto terms = diffusion_loss(*model, x0, positions, contacts, labels, t, eps, cfg);
                    for (auto& p : params)
                        if (p.grad().defined()) p.mutable_grad().zero_();
                    terms["total"].backward();
                };
                for (int i = 0; i < warmup; ++i) step();
                double t0 = now();
                for (int i = 0; i < steps; ++i) step();
                const double sps = steps / (now() - t0);
                const std::string key = representation_name(rep) + (geo ? "+geo" : "");
                out[preset]["steps_per_s"][key] = sps;
                if (rep == Representation::JP && geo) jp_geo = sps;
                if (rep != Representation::JP && geo) out[preset]["step_time_ratio_vs_jp_geo"][representation_name(rep)] = jp_geo / sps;
            }
        }
    }
    return out;
}

nlohmann::json bench_sample(const std::vector<std::string>& presets, const std::vector<int64_t>& batches, int timed_steps) {
    nlohmann::json out = {{"timed_steps_per_run", timed_steps}, {"torch_threads", at::get_num_threads()},
                          {"note", "each run times `timed_steps` denoising steps and extrapolates to the full step count"}};
    out["matmul_peak_gflops"] = matmul_gflops();
    for (const auto& preset : presets) {
        auto model = random_model(preset, Representation::JP, Objective::V);
        model->net->train(false);
        for (int64_t B : batches) {
            for (const auto& [sampler, total_steps] : std::vector<std::pair<std::string, int64_t>>{{"ddpm", 1000}, {"ddim", 50}}) {
                at::NoGradGuard ng;
                auto x = at::randn({B, 64, model->meta.net.feature_dim});
                auto labels = at::zeros({B, 2}, at::kLong);
                auto t = at::full({B}, 500, at::kLong);
                model->net->forward(x, t, labels);  // warm-up
                double t0 = now();
                for (int i = 0; i < timed_steps; ++i) model->net->forward(x, t, labels);
                const double per_step = (now() - t0) / timed_steps;
                const double run = per_step * total_steps;
                const std::string key = sampler + std::to_string(total_steps) + "_batch" + std::to_string(B);
                out[preset][key] = {{"seconds_per_run", run},
                                    {"samples_per_s", B / run},
                                    {"gflops", model->net->forward_flops(B, 64) / per_step / 1e9}};
            }
        }
    }
    return out;
}

}  // namespace vmdm
