// Diffusion: schedule identities, samplers against oracle denoisers, checkpoints, training.
#include <ATen/core/grad_mode.h>  // at::NoGradGuard (not reached through ATen.h in LibTorch 2.x)
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <nlohmann/json.hpp>
#include <torch/serialize/input-archive.h>
#include <torch/optim/adam.h>
#include <torch/serialize/output-archive.h>

#include "vmdm/data/prepare.h"
#include "vmdm/data/retarget.h"
#include "vmdm/diffusion/adam_step.h"
#include "vmdm/diffusion/model.h"
#include "vmdm/diffusion/noise.h"
#include "vmdm/diffusion/sampler.h"
#include "vmdm/diffusion/trainer.h"
#include "vmdm/geometry/contacts.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/mirror.h"
#include "vmdm/geometry/representations.h"
#include "vmdm/io/bvh.h"
#include "test_support.h"

namespace fs = std::filesystem;
using vmdm::test::shared_data;
using namespace vmdm;

TEST(Schedule, CosineShapeAndBounds) {
    CosineSchedule s(1000);
    const auto& ab = s.alpha_bar();
    EXPECT_NEAR(ab[0], 1.0 - s.betas()[0], 1e-15);
    EXPECT_GT(ab[0], 0.9999);
    EXPECT_LT(ab[999], 1e-4);
    for (int t = 1; t < 1000; ++t) {
        EXPECT_LT(ab[t], ab[t - 1]);
        EXPECT_LE(s.betas()[t], 0.999);
        EXPECT_NEAR(ab[t], ab[t - 1] * (1 - s.betas()[t]), 1e-15);
    }
    // The SPEC's closed form f(t)/f(0), at index t = continuous time t + 1.
    auto f = [](double t) { double c = std::cos((t / 1000 + 0.008) / 1.008 * M_PI / 2); return c * c; };
    EXPECT_NEAR(ab[499], f(500) / f(0), 1e-12);
    EXPECT_THROW(objective_from_name("score"), std::invalid_argument);
}

TEST(Schedule, WeightedVLossEqualsEpsLoss) {
    // alpha_bar_t |v - v_hat|^2 = |eps - eps_hat|^2 for any prediction, at every t.
    CosineSchedule s(1000);
    at::manual_seed(0);
    auto x0 = at::randn({16, 8, 5}, at::kDouble), eps = at::randn({16, 8, 5}, at::kDouble);
    auto t = at::randint(0, 1000, {16}, at::kLong);
    auto xt = s.q_sample(x0, t, eps);
    auto v_hat = at::randn({16, 8, 5}, at::kDouble);
    auto eps_hat = s.predict_eps(Objective::V, v_hat, xt, t);
    auto lhs = s.loss_weight(Objective::V, LossWeighting::Paper, t, x0.options()) *
               (s.target(Objective::V, x0, eps, t) - v_hat).square().sum({1, 2});
    auto rhs = (eps - eps_hat).square().sum({1, 2});
    EXPECT_LT((lhs - rhs).abs().max().item<double>(), 1e-9);
    // Each objective's prediction converts back consistently.
    for (auto o : {Objective::V, Objective::X0, Objective::Eps}) {
        auto target = s.target(o, x0, eps, t);
        EXPECT_LT((s.predict_x0(o, target, xt, t) - x0).abs().max().item<double>(), 1e-6) << objective_name(o);
        EXPECT_LT((s.predict_eps(o, target, xt, t) - eps).abs().max().item<double>(), 1e-5) << objective_name(o);
    }
}

TEST(Sampler, OracleDenoiserReturnsTheKnownSample) {
    CosineSchedule s(1000);
    at::manual_seed(1);
    auto x0 = at::randn({3, 16, 4});
    for (auto o : {Objective::V, Objective::X0, Objective::Eps}) {
        DenoiseFn oracle = [&](const at::Tensor& xt, const at::Tensor& t) {
            auto ab = s.alpha_bar_at(t, xt);
            auto eps = (xt - at::sqrt(ab) * x0) / at::sqrt(1 - ab);
            return s.target(o, x0, eps, t);
        };
        for (const char* name : {"ddpm", "ddim"}) {
            SampleConfig c;
            c.sampler = name;
            c.steps = 20;
            auto x = run_reverse_process(s, o, oracle, {3, 16, 4}, c, at::TensorOptions().dtype(at::kFloat));
            EXPECT_LT((x - x0).abs().max().item<double>(), 1e-3) << name << " " << objective_name(o);
        }
    }
}

// Philox4x32-10 against the published known-answer vectors (Random123's kat_vectors).
TEST(Noise, PhiloxKnownAnswers) {
    auto words = [](const Philox4x32& b) { return std::vector<uint32_t>(b.x, b.x + 4); };
    EXPECT_EQ(words(philox4x32_10(0, 0, 0)), (std::vector<uint32_t>{0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8}));
    EXPECT_EQ(words(philox4x32_10(~0ULL, ~0ULL, ~0ULL)), (std::vector<uint32_t>{0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd}));
    EXPECT_EQ(words(philox4x32_10(0x85a308d3243f6a88ULL, 0x0370734413198a2eULL, 0x299f31d0a4093822ULL)),
              (std::vector<uint32_t>{0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1}));
}

// Row r of seed s is the stream (s, r): standard normal, the same alone as in any batch, and
// unrelated to every other (seed, row), including (s + 1, r - 1), which "row i uses seed + i" shared.
TEST(Sampler, EachRowDrawsTheNoiseOfItsSeedAndRow) {
    std::vector<float> a(20000);
    RowNoise(5, 3).fill_standard_normal(a.data(), static_cast<int64_t>(a.size()));
    auto t = at::from_blob(a.data(), {static_cast<int64_t>(a.size())}, at::kFloat).to(at::kDouble);
    EXPECT_NEAR(t.mean().item<double>(), 0.0, 0.03);
    EXPECT_NEAR(t.std().item<double>(), 1.0, 0.03);
    EXPECT_NEAR((t.abs() > 1.96).to(at::kDouble).mean().item<double>(), 0.05, 0.01);

    CosineSchedule s(1000);
    // DDPM draws fresh noise every step; x_T's denoiser output is recorded per call.
    auto run = [&](uint64_t seed, uint64_t first_row, int64_t rows) {
        SampleConfig c;
        c.sampler = "ddim";
        c.steps = 3;
        c.eta = 1.0;
        c.seed = seed;
        c.first_row = first_row;
        DenoiseFn half = [](const at::Tensor& xt, const at::Tensor&) { return 0.5 * xt; };
        return run_reverse_process(s, Objective::X0, half, {rows, 8, 3}, c, at::TensorOptions().dtype(at::kFloat));
    };
    auto batch = run(1, 0, 6);
    for (int64_t r = 0; r < 6; ++r) EXPECT_TRUE(run(1, static_cast<uint64_t>(r), 1)[0].equal(batch[r])) << "row " << r;
    auto next_seed = run(2, 0, 6);
    for (int64_t i = 0; i < 6; ++i)
        for (int64_t j = 0; j < 6; ++j) EXPECT_GT((batch[i] - next_seed[j]).abs().max().item<double>(), 1e-2) << i << " vs " << j;
    EXPECT_GT((batch[0] - batch[1]).abs().max().item<double>(), 1e-2);
}

// DDIM always starts from pure noise (t = T-1): with one step it must not evaluate t = 0 on noise.
TEST(Sampler, DdimStartsAtTheLastTimestepForAnyStepCount) {
    CosineSchedule s(1000);
    for (int64_t steps : {1, 2, 7, 50}) {
        std::vector<int64_t> seen;
        DenoiseFn record = [&](const at::Tensor& xt, const at::Tensor& t) {
            seen.push_back(t[0].item<int64_t>());
            return at::zeros_like(xt);
        };
        SampleConfig c;
        c.sampler = "ddim";
        c.steps = steps;
        run_reverse_process(s, Objective::X0, record, {1, 4, 2}, c, at::TensorOptions().dtype(at::kFloat));
        ASSERT_EQ(static_cast<int64_t>(seen.size()), steps);
        EXPECT_EQ(seen.front(), 999) << steps << " steps";
        if (steps > 1) EXPECT_EQ(seen.back(), 0) << steps << " steps";
        for (size_t i = 1; i < seen.size(); ++i) EXPECT_LT(seen[i], seen[i - 1]);
    }
}

// eps with the geometric losses: x0_hat = (x_t - sqrt(1-ab) eps_hat) / sqrt(ab) is ~2e4 x the eps
// error at t = 999; the geometric terms are weighted by ab so they stay of the order of the eps loss.
TEST(Trainer, EpsGeometricLossesStayBoundedAtHighNoise) {
    ModelMeta meta;
    meta.representation = Representation::JP;
    meta.objective = Objective::Eps;
    meta.net = DenoiserConfig::preset("tiny");
    meta.net.feature_dim = feature_dim(Representation::JP, 24);
    at::manual_seed(3);
    MotionModel model(meta, at::zeros({meta.net.feature_dim}), at::ones({meta.net.feature_dim}));
    const int64_t B = 4, W = 16;
    auto x0 = at::randn({B, W, meta.net.feature_dim});
    auto positions = x0.view({B, W, 24, 3});  // jp with mean 0, std 1: features are the positions
    auto contacts = at::ones({B, W, 4});
    TrainConfig c;
    for (int64_t t_value : {10, 500, 999}) {
        auto t = at::full({B}, t_value, at::kLong);
        auto terms = diffusion_loss(model, x0, positions, contacts, {}, t, at::randn_like(x0), c);
        for (const char* k : {"pos", "vel", "foot", "total"}) {
            const double v = terms[k].item<double>();
            EXPECT_TRUE(std::isfinite(v)) << k << " at t " << t_value;
            EXPECT_LT(v, 100.0) << k << " at t " << t_value << " (unweighted it would be ~1e8)";
        }
    }
}

// The std floor is relative: a near-constant feature is scaled like 1% of the typical spread,
// not divided by its own tiny spread (which would turn numerical noise into unit-variance noise).
TEST(Trainer, FeatureStdFloorIsRelativeToTheTypicalSpread) {
    at::manual_seed(0);
    auto f = at::randn({50, 8, 4});  // dims 0-1: std ~1
    f.select(2, 2).mul_(1e-5).add_(3.0);  // near-constant
    f.select(2, 3).zero_();               // constant (padding)
    auto split = at::zeros({50}, at::kLong);
    auto [mean, std] = feature_statistics(f, split);
    const double typical = std.narrow(0, 0, 2).mean().item<double>();
    EXPECT_NEAR(std[2].item<double>(), 1e-2 * (std[0].item<double>() + std[1].item<double>() + 1e-5) / 4, 1e-6);
    EXPECT_GT(std[2].item<double>(), 1e-3 * typical);  // not its own 1e-5 spread
    EXPECT_NEAR(std[3].item<double>(), std[2].item<double>(), 1e-9);
    auto normalized = (f - mean) / std;
    EXPECT_LT(normalized.select(2, 2).std().item<double>(), 0.01);  // the noise stays small
}

TEST(Sampler, InpaintingFeedsTheKnownValuesToTheDenoiser) {
    // A denoiser that predicts x0 = the mean over frames of its input's first frame (a stand-in for
    // a network that reads context): with frame 0 known, the whole result must follow that frame.
    CosineSchedule s(1000);
    at::manual_seed(2);
    auto known = at::zeros({2, 8, 3});
    known.select(1, 0).copy_(at::tensor({1.0f, -2.0f, 0.5f}).expand({2, 3}));
    auto mask = at::zeros({2, 8, 3});
    mask.select(1, 0).fill_(1.0);
    DenoiseFn copy_first = [&](const at::Tensor& xt, const at::Tensor& t) {
        auto ab = s.alpha_bar_at(t, xt);
        return (xt.select(1, 0) / at::sqrt(ab.select(1, 0))).unsqueeze(1).expand_as(xt).contiguous();  // x0 objective
    };
    for (const char* name : {"ddpm", "ddim"}) {
        for (int64_t resample : {1, 3}) {
            SampleConfig c;
            c.sampler = name;
            c.steps = 25;
            c.inpaint_resample = resample;
            auto x = run_reverse_process(s, Objective::X0, copy_first, {2, 8, 3}, c, at::TensorOptions().dtype(at::kFloat), {}, nullptr,
                                         known, mask);
            // every frame follows the known first frame (within the noise the first steps leave)
            auto expected = known.select(1, 0).unsqueeze(1).expand_as(x);
            EXPECT_LT((x - expected).abs().max().item<double>(), 0.1) << name << " resample " << resample;
        }
    }
    // Without the known values the same denoiser gives something else.
    SampleConfig c;
    auto free = run_reverse_process(s, Objective::X0, copy_first, {2, 8, 3}, c, at::TensorOptions().dtype(at::kFloat));
    EXPECT_GT((free.select(1, 0) - known.select(1, 0)).abs().max().item<double>(), 0.1);
}

TEST(Sampler, InpaintedKnownValuesCarryTheNoiseOfTheirStep) {
    // The test above would pass with the known values pasted in clean (the last steps, at almost no
    // noise, pull the result there anyway). What the denoiser must see at step t is the known part
    // noised to t: x_t = sqrt(ab_t) known + sqrt(1 - ab_t) eps, so (x_t - sqrt(ab_t) known) / sqrt(1 - ab_t)
    // is standard normal, per channel, at every intermediate step. A clean paste gives a residual
    // of the sign of `known` (mean ~1.5 here, spread far below 1).
    CosineSchedule s(1000);
    at::manual_seed(4);
    const int64_t B = 16;
    auto known_frame = at::tensor({3.0, -3.0, 1.5}, at::kDouble);
    auto known = at::zeros({B, 8, 3});
    known.select(1, 0).copy_(known_frame.to(at::kFloat).expand({B, 3}));
    auto mask = at::zeros({B, 8, 3});
    mask.select(1, 0).fill_(1.0);
    std::vector<at::Tensor> residuals;  // (B, 3) per denoiser call at an intermediate noise level
    DenoiseFn recording = [&](const at::Tensor& xt, const at::Tensor& t) {
        const double ab = s.alpha_bar()[t[0].item<int64_t>()];
        if (ab > 0.05 && ab < 0.95)
            residuals.push_back((xt.select(1, 0).to(at::kDouble) - std::sqrt(ab) * known_frame) / std::sqrt(1 - ab));
        auto ab_t = s.alpha_bar_at(t, xt);
        return (xt.select(1, 0) / at::sqrt(ab_t.select(1, 0))).unsqueeze(1).expand_as(xt).contiguous();  // x0 objective
    };
    for (const char* name : {"ddpm", "ddim"}) {
        for (int64_t resample : {1, 3}) {
            residuals.clear();
            SampleConfig c;
            c.sampler = name;
            c.steps = 25;
            c.inpaint_resample = resample;
            run_reverse_process(s, Objective::X0, recording, {B, 8, 3}, c, at::TensorOptions().dtype(at::kFloat), {}, nullptr,
                                known, mask);
            ASSERT_GE(residuals.size(), 10u) << name;
            auto r = at::cat(residuals, 0);  // (calls x B, 3)
            for (int64_t ch = 0; ch < 3; ++ch) {
                const double mean = r.select(1, ch).mean().item<double>(), sd = r.select(1, ch).std().item<double>();
                EXPECT_LT(std::abs(mean), 0.3) << name << " resample " << resample << " channel " << ch;
                EXPECT_GT(sd, 0.8) << name << " resample " << resample << " channel " << ch;
                EXPECT_LT(sd, 1.2) << name << " resample " << resample << " channel " << ch;
            }
        }
    }
}

TEST(Sampler, DdimEtaOneMatchesDdpmOnGaussianMixture) {
    // Data: 0.3 N(-2, 0.25^2) + 0.7 N(1.5, 0.5^2); the exact posterior-mean denoiser in closed form.
    CosineSchedule s(1000);
    const double pi[2] = {0.3, 0.7}, mu[2] = {-2.0, 1.5}, sd[2] = {0.25, 0.5};
    DenoiseFn oracle = [&](const at::Tensor& xt_f, const at::Tensor& t) {
        auto xt = xt_f.to(at::kDouble);
        auto ab = s.alpha_bar_at(t, xt);
        std::vector<at::Tensor> logw, means;
        for (int k = 0; k < 2; ++k) {
            auto var = ab * sd[k] * sd[k] + (1 - ab);
            logw.push_back(std::log(pi[k]) - 0.5 * at::log(var) - 0.5 * (xt - at::sqrt(ab) * mu[k]).square() / var);
            means.push_back(mu[k] + at::sqrt(ab) * sd[k] * sd[k] / var * (xt - at::sqrt(ab) * mu[k]));
        }
        auto w = at::softmax(at::stack(logw), 0);
        return (w[0] * means[0] + w[1] * means[1]).to(xt_f.scalar_type());  // x0 objective
    };
    const double true_mean = pi[0] * mu[0] + pi[1] * mu[1];
    const double true_var = pi[0] * (sd[0] * sd[0] + mu[0] * mu[0]) + pi[1] * (sd[1] * sd[1] + mu[1] * mu[1]) - true_mean * true_mean;
    SampleConfig ddpm;
    ddpm.sampler = "ddpm";
    ddpm.seed = 3;
    SampleConfig ddim = ddpm;
    ddim.sampler = "ddim";
    ddim.steps = 1000;
    ddim.eta = 1.0;
    // Same seed: the two samplers draw the same noise, so their samples agree one by one when the
    // math agrees (DDIM's sigma at eta = 1 is the posterior std); and both match the data.
    auto opts = at::TensorOptions().dtype(at::kDouble);
    auto a = run_reverse_process(s, Objective::X0, oracle, {20000, 1, 1}, ddpm, opts);
    auto b = run_reverse_process(s, Objective::X0, oracle, {20000, 1, 1}, ddim, opts);
    EXPECT_NEAR(a.mean().item<double>(), b.mean().item<double>(), 0.02 * std::abs(a.mean().item<double>()));
    EXPECT_NEAR(a.var().item<double>(), b.var().item<double>(), 0.02 * a.var().item<double>());
    const double se_mean = std::sqrt(true_var / 20000);
    for (const auto& x : {a, b}) {
        EXPECT_NEAR(x.mean().item<double>(), true_mean, 4 * se_mean);
        EXPECT_NEAR(x.var().item<double>(), true_var, 0.03 * true_var);
        // Bimodal like the data: ~30% of the samples near the left mode.
        EXPECT_NEAR((x < 0).to(at::kDouble).mean().item<double>(), 0.3, 0.02);
    }
    // Deterministic for a seed.
    auto a2 = run_reverse_process(s, Objective::X0, oracle, {20000, 1, 1}, ddpm, opts);
    EXPECT_TRUE(a.equal(a2));
}

namespace {
// A few real Bandai-Namco windows as training data (or skip when the data is absent).
std::string bandai_windows(const fs::path& dir, double test_fraction = 0.0) {
    auto src = shared_data() / "bandai-namco" / "dataset-1" / "data";
    if (!fs::exists(src)) return "";
    std::vector<Motion> clips;
    int i = 0;
    for (const char* name : {"dataset-1_walk_normal_001.bvh", "dataset-1_run_active_001.bvh", "dataset-1_bow_active_001.bvh"}) {
        auto m = retarget_to_smpl(read_bvh((src / name).string()), "bandai-namco");
        m.labels = {{"content", i == 0 ? "walk" : i == 1 ? "run" : "bow"}, {"style", "normal"}};
        clips.push_back(m);
        ++i;
    }
    PrepareOptions opt;
    opt.stride = 32;
    opt.test_fraction = test_fraction;
    fs::create_directories(dir);
    auto path = (dir / "data.npz").string();
    save_training_data(path, prepare_training_data(clips, opt));
    return path;
}

// Every line of a run's log.jsonl, and its "total" loss per step.
std::vector<nlohmann::json> log_rows(const fs::path& log) {
    std::vector<nlohmann::json> rows;
    std::ifstream in(log);
    for (std::string line; std::getline(in, line);) rows.push_back(nlohmann::json::parse(line));
    return rows;
}

std::vector<double> log_losses(const fs::path& log) {
    std::vector<double> out;
    for (const auto& row : log_rows(log)) out.push_back(row["total"].get<double>());
    return out;
}

// A tiny rp6jr run on the bandai_windows data, batch 8, quiet (no progress bar, no plot).
TrainConfig tiny_run_config(const std::string& data) {
    TrainConfig c;
    c.data = data;
    c.representation = "rp6jr";
    c.preset = "tiny";
    c.batch = 8;
    c.progress = false;
    c.plot = false;
    return c;
}
}  // namespace

TEST(Trainer, ResumeReproducesTheUninterruptedLossCurve) {
    auto dir = fs::temp_directory_path() / "vmdm_test_resume";
    fs::remove_all(dir);
    auto data = bandai_windows(dir);
    if (data.empty()) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    TrainConfig c = tiny_run_config(data);
    c.steps = 12;
    c.checkpoint_every = 6;
    c.out_dir = (dir / "full").string();
    train(c);
    c.out_dir = (dir / "split").string();
    c.steps = 6;
    train(c);
    c.steps = 12;
    c.resume = true;
    auto r = train(c);
    EXPECT_EQ(r.steps_done, 6);
    auto full = log_losses(dir / "full" / "log.jsonl"), split = log_losses(dir / "split" / "log.jsonl");
    ASSERT_EQ(full.size(), 12u);
    ASSERT_EQ(split.size(), 12u);
    for (size_t i = 0; i < full.size(); ++i) EXPECT_DOUBLE_EQ(full[i], split[i]) << "step " << i + 1;
    // Same seed, same curve; the checkpoint carries everything a sampler needs.
    auto model = MotionModel::load((dir / "split" / "checkpoint.pt").string());
    EXPECT_EQ(model->meta.step, 12);
    EXPECT_EQ(model->meta.label_fields, (std::vector<std::string>{"content", "style"}));
    EXPECT_EQ(model->meta.vocabularies[0], (std::vector<std::string>{"bow", "run", "walk"}));
    EXPECT_EQ(model->meta.representation, Representation::RP6JR);
    fs::remove_all(dir);
}

// Warm-up, stable, decay: closed-form values, the lr each step of a run (and of its resume) logs,
// and the errors for a schedule that cannot be followed.
TEST(Trainer, LearningRateScheduleWarmsUpHoldsAndDecays) {
    TrainConfig c;
    c.lr = 1e-3;
    c.steps = 20;
    EXPECT_DOUBLE_EQ(learning_rate_at(c, 1), 1e-3);  // the paper's constant lr
    EXPECT_DOUBLE_EQ(learning_rate_at(c, 20), 1e-3);
    c.lr_final = 1e-4;  // decay over the whole run: lr at step 1, lr_final at the last
    EXPECT_DOUBLE_EQ(learning_rate_at(c, 1), 1e-3);
    EXPECT_NEAR(learning_rate_at(c, 11), 1e-3 + 10.0 / 19.0 * (1e-4 - 1e-3), 1e-15);
    EXPECT_NEAR(learning_rate_at(c, 20), 1e-4, 1e-15);
    c.warmup = 4;
    c.lr_decay_from = 12;
    EXPECT_DOUBLE_EQ(learning_rate_at(c, 1), 0.25e-3);
    EXPECT_DOUBLE_EQ(learning_rate_at(c, 3), 0.75e-3);
    EXPECT_DOUBLE_EQ(learning_rate_at(c, 4), 1e-3);
    EXPECT_DOUBLE_EQ(learning_rate_at(c, 12), 1e-3);
    EXPECT_NEAR(learning_rate_at(c, 16), 0.5 * (1e-3 + 1e-4), 1e-15);
    EXPECT_NEAR(learning_rate_at(c, 20), 1e-4, 1e-15);

    auto dir = fs::temp_directory_path() / "vmdm_test_lr_schedule";
    fs::remove_all(dir);
    auto data = bandai_windows(dir);
    if (data.empty()) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    TrainConfig t = tiny_run_config(data);
    t.lr = 2e-3;
    t.lr_final = 2e-4;
    t.warmup = 3;
    t.lr_decay_from = 5;
    t.steps = 4;
    t.checkpoint_every = 4;
    t.out_dir = (dir / "run").string();
    train(t);
    t.steps = 9;
    t.resume = true;  // the resumed steps follow the schedule of this command line, not the checkpoint's lr
    train(t);
    const auto rows = log_rows(dir / "run" / "log.jsonl");  // "lr": what Adam stepped with, read from it
    ASSERT_EQ(rows.size(), 9u);
    for (int64_t step = 1; step <= 9; ++step)
        EXPECT_DOUBLE_EQ(rows[step - 1]["lr"].get<double>(), learning_rate_at(t, step)) << "step " << step;
    EXPECT_DOUBLE_EQ(learning_rate_at(t, 9), 2e-4);

    TrainConfig bad = t;
    bad.resume = false;
    bad.lr_final = -1;  // a decay start without an lr to decay to
    bad.out_dir = (dir / "bad").string();
    EXPECT_THROW(
        {
            try {
                train(bad);
            } catch (const std::invalid_argument& e) {
                EXPECT_NE(std::string(e.what()).find("--lr-decay-from 5 needs --lr-final"), std::string::npos) << e.what();
                throw;
            }
        },
        std::invalid_argument);
    fs::remove_all(dir);
}

// The held-out loss: logged every heldout_every steps only, the same at a step whether the run was
// resumed or not (fixed windows, timesteps and noise), and it follows the weights as they train.
TEST(Trainer, HeldOutLossIsLoggedOnFixedWindows) {
    auto dir = fs::temp_directory_path() / "vmdm_test_heldout";
    fs::remove_all(dir);
    auto data = bandai_windows(dir, 0.3);
    if (data.empty()) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    TrainConfig c = tiny_run_config(data);
    c.lr = 3e-3;
    c.steps = 6;
    c.checkpoint_every = 3;
    c.heldout_every = 3;
    c.out_dir = (dir / "full").string();
    train(c);
    c.out_dir = (dir / "split").string();
    c.steps = 3;
    train(c);
    c.steps = 6;
    c.resume = true;
    train(c);
    c.resume = false;
    c.heldout_every = 0;  // the probe leaves training as it was
    c.out_dir = (dir / "unprobed").string();
    train(c);
    auto unprobed = log_losses(dir / "unprobed" / "log.jsonl"), probed_losses = log_losses(dir / "full" / "log.jsonl");
    ASSERT_EQ(unprobed.size(), 6u);
    for (size_t i = 0; i < unprobed.size(); ++i) EXPECT_DOUBLE_EQ(unprobed[i], probed_losses[i]) << "step " << i + 1;
    auto full = log_rows(dir / "full" / "log.jsonl"), split = log_rows(dir / "split" / "log.jsonl");
    ASSERT_EQ(full.size(), 6u);
    ASSERT_EQ(split.size(), 6u);
    for (size_t i = 0; i < full.size(); ++i) {
        const bool probed = (i + 1) % 3 == 0;
        EXPECT_EQ(full[i].contains("heldout_total"), probed) << "step " << i + 1;
        EXPECT_EQ(full[i].contains("fit_diffusion"), probed) << "step " << i + 1;
        if (!probed) continue;
        for (const char* key : {"heldout_total", "heldout_diffusion", "fit_total", "fit_diffusion"}) {
            EXPECT_TRUE(std::isfinite(full[i][key].get<double>()) && full[i][key].get<double>() > 0) << key;
            EXPECT_DOUBLE_EQ(full[i][key].get<double>(), split[i][key].get<double>()) << key << " at step " << i + 1;
        }
    }
    EXPECT_NE(full[2]["heldout_total"].get<double>(), full[5]["heldout_total"].get<double>());
    EXPECT_NE(full[5]["heldout_total"].get<double>(), full[5]["fit_total"].get<double>());  // different windows
    fs::remove_all(dir);
}

// A tiny x0 model on the bandai_windows data, quiet (no progress bar, no plot).
TrainConfig tiny_x0_config(const std::string& data, const std::string& representation) {
    TrainConfig c = tiny_run_config(data);
    c.representation = representation;
    c.objective = "x0";
    return c;
}

// The weight average: the optimizer's trajectory is the same with or without it (train_weights of
// an EMA run == the weights of a run without), the first update is decay (1+1)/(10+1) of the
// initial weights, and a run resumed from a checkpoint ends with the same average bit for bit.
TEST(Trainer, EmaUpdateAndResumeAreExact) {
    auto dir = fs::temp_directory_path() / "vmdm_test_ema";
    fs::remove_all(dir);
    auto data = bandai_windows(dir);
    if (data.empty()) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    TrainConfig c = tiny_x0_config(data, "rpmjr");
    c.checkpoint_every = 4;
    c.ema_also = {0.1, 0.999};  // 0.1 is below the warm-up's 2/11 at step 1, so its first update differs
    struct Saved {
        std::vector<at::Tensor> model, own;
        std::vector<WeightAverage> extra;
    };
    auto read = [](const fs::path& ckpt) {
        Saved s;
        auto m = MotionModel::load(ckpt.string(), at::kCPU, [&](torch::serialize::InputArchive& a) {
            s.own = read_train_weights(a);
            s.extra = read_extra_averages(a);
        });
        s.model = m->net->parameters();
        return s;
    };
    TrainResult last;
    auto run = [&](const std::string& name, int64_t steps, double decay, bool resume = false) {
        c.out_dir = (dir / name).string();
        c.steps = steps;
        c.ema_decay = decay;
        c.resume = resume;
        last = train(c);
        return read(dir / name / "checkpoint.pt");
    };
    const auto init = run("init", 0, 0.9995).model;  // step 0: the average is the initial weights
    const auto one = run("one", 1, 0.9995);
    ASSERT_EQ(one.own.size(), one.model.size());
    ASSERT_EQ(one.extra.size(), 2u);
    EXPECT_EQ(one.extra[0].decay, 0.1);
    EXPECT_EQ(one.extra[1].decay, 0.999);
    const auto expect_update = [&](const std::vector<at::Tensor>& average, double d, const std::string& what) {
        ASSERT_EQ(average.size(), init.size()) << what;
        for (size_t i = 0; i < average.size(); ++i)
            EXPECT_LT((average[i] - (d * init[i] + (1 - d) * one.own[i])).abs().max().item<double>(), 1e-6) << what << ", tensor " << i;
    };
    expect_update(one.model, 2.0 / 11.0, "main average");  // min(0.9995, (1 + 1) / (10 + 1))
    expect_update(one.extra[0].weights, 0.1, "ema_also 0.1");
    expect_update(one.extra[1].weights, 2.0 / 11.0, "ema_also 0.999");
    const auto plain = run("plain", 8, 0.0);
    EXPECT_TRUE(plain.own.empty());  // EMA off: no second set of weights
    const auto full = run("full", 8, 0.9995);
    EXPECT_EQ(last.fused_optimizer_steps, 7);  // every step after the first, which creates Adam's state, is fused
    double moved = 0, apart = 0;
    for (size_t i = 0; i < full.own.size(); ++i) {
        EXPECT_TRUE(full.own[i].equal(plain.model[i])) << "the optimizer's weights must not depend on the average (tensor " << i << ")";
        moved = std::max(moved, (full.model[i] - full.own[i]).abs().max().item<double>());
        apart = std::max(apart, (full.extra[0].weights[i] - full.model[i]).abs().max().item<double>());
    }
    EXPECT_GT(moved, 1e-5);  // the average is not the weights
    EXPECT_GT(apart, 1e-5);  // nor are two decays' averages the same
    run("split", 4, 0.9995);
    const auto resumed = run("split", 8, 0.9995, true);
    EXPECT_EQ(last.fused_optimizer_steps, 4);  // the loaded state is found: the resumed steps are all fused
    ASSERT_EQ(resumed.extra.size(), 2u);
    for (size_t i = 0; i < full.model.size(); ++i) {
        EXPECT_TRUE(resumed.model[i].equal(full.model[i])) << "average, tensor " << i;
        EXPECT_TRUE(resumed.own[i].equal(full.own[i])) << "weights, tensor " << i;
        for (size_t k = 0; k < 2; ++k) EXPECT_TRUE(resumed.extra[k].weights[i].equal(full.extra[k].weights[i])) << "ema_also " << k << ", tensor " << i;
    }
    fs::remove_all(dir);
}

// The fused step against LibTorch's Adam over several steps (bias corrections, an lr change), on
// sizes that split unevenly over the threads' blocks and the vector width; the averages against
// their formula on the new weights.
TEST(Trainer, FusedAdamStepFollowsLibTorchsAdam) {
    at::manual_seed(3);
    const std::vector<int64_t> sizes = {1, 7, 37, 16384 + 5, 3 * 16384 + 129};
    const std::vector<double> decays = {0.9, 0.999};
    std::vector<at::Tensor> initial, reference, fused, m, v;
    std::vector<std::vector<at::Tensor>> averages(decays.size());
    for (auto n : sizes) {
        initial.push_back(at::randn({n}));
        reference.push_back(initial.back().clone().set_requires_grad(true));
        fused.push_back(initial.back().clone());
        m.push_back(at::zeros({n}));
        v.push_back(at::zeros({n}));
        for (auto& a : averages) a.push_back(initial.back().clone());
    }
    torch::optim::Adam adam(reference, torch::optim::AdamOptions(1e-3));
    for (int64_t step = 1; step <= 6; ++step) {
        const double lr = step >= 4 ? 2e-4 : 1e-3;
        static_cast<torch::optim::AdamOptions&>(adam.param_groups()[0].options()).lr(lr);
        for (size_t i = 0; i < sizes.size(); ++i) {
            auto g = at::randn({sizes[i]}) * static_cast<double>(i + 1);
            reference[i].mutable_grad() = g.clone();
            std::vector<at::Tensor> before;
            std::vector<at::Tensor*> mine;
            for (auto& a : averages) before.push_back(a[i].clone()), mine.push_back(&a[i]);
            AdamStepSettings s;
            s.lr = lr;
            s.step = step;
            adam_step_with_averages(fused[i], g, m[i], v[i], s, mine, decays);
            for (size_t k = 0; k < decays.size(); ++k)
                ASSERT_LT((averages[k][i] - (decays[k] * before[k] + (1 - decays[k]) * fused[i])).abs().max().item<double>(), 1e-6)
                    << "average " << k << ", size " << sizes[i] << ", step " << step;
        }
        adam.step();
        // Weights of magnitude up to ~4 agree to a few float roundings; a wrong bias correction or
        // moment would be off by ~lr.
        for (size_t i = 0; i < sizes.size(); ++i)
            ASSERT_LT((fused[i] - reference[i].detach()).abs().max().item<double>(), 1e-6) << "size " << sizes[i] << ", step " << step;
    }
    // The weights moved ~2000x the agreement bound (6 steps of up to lr each; one element alone can move less).
    for (size_t i = 2; i < sizes.size(); ++i) EXPECT_GT((fused[i] - initial[i]).abs().max().item<double>(), 2e-3) << "size " << sizes[i];
    auto w = at::zeros({4}), m4 = at::zeros({4}), v4 = at::zeros({4});
    auto wrong_type = at::zeros({4}, at::kDouble), wrong_size = at::zeros({3});
    EXPECT_THROW(adam_step_with_averages(w, wrong_type, m4, v4, AdamStepSettings{}, {}, {}), std::invalid_argument);
    EXPECT_THROW(adam_step_with_averages(w, wrong_size, m4, v4, AdamStepSettings{}, {}, {}), std::invalid_argument);
    EXPECT_NO_THROW(adam_step_with_averages(w, at::ones({4}), m4, v4, AdamStepSettings{}, {}, {}));
}

// A mirrored window of a label that names a side carries the other side's label (a mirrored
// sidestep to the left is one to the right); other labels, and the style, are kept.
TEST(Trainer, MirroringSwapsTheSideOfSidedLabels) {
    const std::vector<std::string> vocab{"bow", "left-right", "walk", "walk-left", "walk-right", "walk-turn-left", "walk-turn-right"};
    EXPECT_EQ(mirrored_label_ids(vocab), (std::vector<int32_t>{0, 1, 2, 4, 3, 6, 5}));
    EXPECT_EQ(mirrored_label_ids({"walk-left", "run"}), (std::vector<int32_t>{0, 1}));  // no mirror in the vocabulary
    auto src = shared_data() / "bandai-namco" / "dataset-1" / "data";
    if (!fs::exists(src)) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    std::vector<Motion> clips;
    for (const auto& [file, label] : std::vector<std::pair<std::string, std::string>>{
             {"dataset-1_walk-left_happy_001.bvh", "walk-left"}, {"dataset-1_walk-right_happy_001.bvh", "walk-right"},
             {"dataset-1_bow_active_001.bvh", "bow"}}) {
        auto m = retarget_to_smpl(read_bvh((src / file).string()), "bandai-namco");
        m.labels = {{"content", label}, {"style", "happy"}};
        clips.push_back(m);
    }
    PrepareOptions opt;
    opt.stride = 32;
    opt.test_fraction = 0.0;
    auto d = prepare_training_data(clips, opt);
    const int64_t N = d.num_windows;
    ASSERT_EQ(append_mirrored_training_windows(d), N);
    const auto& names = d.vocab.at("content");
    const auto& content = d.labels.at("content");
    int swapped = 0;
    for (int64_t n = 0; n < N; ++n) {
        const std::string before = names[static_cast<size_t>(content[static_cast<size_t>(n)])];
        const std::string after = names[static_cast<size_t>(content[static_cast<size_t>(N + n)])];
        const std::string expected = before == "walk-left" ? "walk-right" : before == "walk-right" ? "walk-left" : before;
        EXPECT_EQ(after, expected) << "window " << n;
        swapped += after != before;
        EXPECT_EQ(d.labels.at("style")[static_cast<size_t>(N + n)], d.labels.at("style")[static_cast<size_t>(n)]);
    }
    EXPECT_GT(swapped, 2);
}

// A tiny rpmjr model trained `steps` steps into dir/base; the config returned starts a run from it
// (--init).
TrainConfig init_from_a_tiny_model(const fs::path& dir, const std::string& data, int64_t steps) {
    TrainConfig c = tiny_x0_config(data, "rpmjr");
    c.checkpoint_every = 0;
    c.out_dir = (dir / "base").string();
    c.steps = steps;
    train(c);
    c.init = (dir / "base" / "checkpoint.pt").string();
    return c;
}

// --init (fine-tuning): step 0 from a trained model is that model, weights and normalisation (which
// --mirror would otherwise change), a step moves the weights, and a model of another representation
// is refused by name.
TEST(Trainer, InitStartsFromTheModelAndKeepsItsNormalisation) {
    auto dir = fs::temp_directory_path() / "vmdm_test_init";
    fs::remove_all(dir);
    auto data = bandai_windows(dir);
    if (data.empty()) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    TrainConfig c = init_from_a_tiny_model(dir, data, 6);
    const std::string base_path = c.init;
    auto base = MotionModel::load(base_path);
    c.mirror = true;  // other feature statistics: the model's own must be kept
    c.out_dir = (dir / "zero").string();
    c.steps = 0;
    train(c);
    auto zero = MotionModel::load((dir / "zero" / "checkpoint.pt").string());
    EXPECT_EQ(zero->meta.step, 0);
    EXPECT_TRUE(zero->mean.equal(base->mean));
    EXPECT_TRUE(zero->std.equal(base->std));
    const auto p0 = zero->net->parameters(), pb = base->net->parameters();
    ASSERT_EQ(p0.size(), pb.size());
    for (size_t i = 0; i < p0.size(); ++i) EXPECT_TRUE(p0[i].equal(pb[i])) << "tensor " << i;
    c.out_dir = (dir / "tuned").string();
    c.steps = 3;
    c.ema_decay = 0;
    train(c);
    auto tuned = MotionModel::load((dir / "tuned" / "checkpoint.pt").string());
    EXPECT_TRUE(tuned->mean.equal(base->mean));
    double moved = 0;
    const auto pt = tuned->net->parameters();
    for (size_t i = 0; i < pt.size(); ++i) moved = std::max(moved, (pt[i] - pb[i]).abs().max().item<double>());
    EXPECT_GT(moved, 1e-7);
    EXPECT_LT(moved, 0.05);  // a few small steps from the model, not a fresh network
    c.representation = "rp6jr";
    c.out_dir = (dir / "other").string();
    try {
        train(c);
        ADD_FAILURE() << "an rpmjr model must not initialise an rp6jr run";
    } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find(base_path), std::string::npos) << e.what();
        EXPECT_NE(std::string(e.what()).find("rpmjr"), std::string::npos) << e.what();
    }
    fs::remove_all(dir);
}

// --init --contact-channels from a model without them: the widened network computes what the model
// computed (its representation part, whatever the new input channels hold; the new outputs are 0,
// the contacts' mean), keeps the model's normalisation for the old features, and then trains.
TEST(Trainer, InitGrowsContactChannelsKeepingWhatTheModelComputes) {
    auto dir = fs::temp_directory_path() / "vmdm_test_init_contacts";
    fs::remove_all(dir);
    auto data = bandai_windows(dir);
    if (data.empty()) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    TrainConfig c = init_from_a_tiny_model(dir, data, 4);
    auto base = MotionModel::load(c.init);
    c.contact_channels = true;
    c.out_dir = (dir / "grown").string();
    c.steps = 0;
    train(c);
    auto grown = MotionModel::load((dir / "grown" / "checkpoint.pt").string());
    const int64_t F = base->meta.net.feature_dim;
    ASSERT_EQ(grown->meta.contact_channels, 4);
    ASSERT_EQ(grown->meta.net.feature_dim, F + 4);
    EXPECT_TRUE(grown->mean.narrow(0, 0, F).equal(base->mean));
    EXPECT_TRUE(grown->std.narrow(0, 0, F).equal(base->std));
    const auto contact_mean = grown->mean.narrow(0, F, 4);
    EXPECT_TRUE((contact_mean > 0.05).all().item<bool>() && (contact_mean < 0.95).all().item<bool>()) << contact_mean;
    base->net->train(false);
    grown->net->train(false);
    at::manual_seed(3);
    const int64_t W = base->meta.window;
    auto x = at::randn({3, W, F + 4});
    auto t = at::tensor({10, 400, 900}, at::kLong);
    auto labels = at::zeros({3, static_cast<int64_t>(base->meta.label_fields.size())}, at::kLong);
    {
        at::NoGradGuard ng;
        auto before = base->net->forward(x.narrow(-1, 0, F), t, labels);
        auto after = grown->net->forward(x, t, labels);
        EXPECT_LT((after.narrow(-1, 0, F) - before).abs().max().item<double>(), 1e-5);
        EXPECT_EQ(after.narrow(-1, F, 4).abs().max().item<double>(), 0.0);
    }
    c.out_dir = (dir / "tuned").string();
    c.steps = 3;
    train(c);  // and it trains from there
    auto tuned = MotionModel::load((dir / "tuned" / "checkpoint.pt").string());
    EXPECT_EQ(tuned->meta.step, 3);
    tuned->net->train(false);
    EXPECT_GT(tuned->net->forward(x, t, labels).detach().narrow(-1, F, 4).abs().max().item<double>(), 0.0);
    c.init = (dir / "tuned" / "checkpoint.pt").string();  // a model with contacts cannot start a run without
    c.contact_channels = false;
    c.out_dir = (dir / "other").string();
    EXPECT_THROW(train(c), std::invalid_argument);
    fs::remove_all(dir);
}

// Mirroring on real clips: twice is the identity (bit for bit for poses and trans), the mirrored
// FK equals the mirrored positions to the SMPL rest skeleton's asymmetry, and the contact rule
// finds a left-foot contact of the clip as a right-foot contact of its mirror.
TEST(Trainer, MirroringRealClipsIsAnInvolutionThatSwapsFeet) {
    auto dir = fs::temp_directory_path() / "vmdm_test_mirror";
    fs::remove_all(dir);
    auto path = bandai_windows(dir);
    if (path.empty()) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    auto d = load_training_data(path);
    const int64_t N = d.num_windows, W = d.window, J = d.num_joints;
    const auto& skel = Skeleton::smpl24();
    auto poses = at::from_blob(d.poses.data(), {N, W, J, 3}, at::kFloat).clone();
    auto trans = at::from_blob(d.trans.data(), {N, W, 3}, at::kFloat).clone();
    auto positions = at::from_blob(d.positions.data(), {N, W, J, 3}, at::kFloat).clone();
    EXPECT_TRUE(mirror_rotations(mirror_rotations(poses, skel), skel).equal(poses));
    EXPECT_TRUE(mirror_trans(mirror_trans(trans)).equal(trans));
    EXPECT_TRUE(mirror_positions(mirror_positions(positions, skel), skel).equal(positions));

    ASSERT_EQ(append_mirrored_training_windows(d), N);  // every window is a training window here
    ASSERT_EQ(d.num_windows, 2 * N);
    auto mirrored = at::from_blob(d.positions.data(), {2 * N, W, J, 3}, at::kFloat).narrow(0, N, N);
    const double asym = (mirrored - mirror_positions(positions, skel)).norm(2, -1).max().item<double>();
    EXPECT_LT(asym, 0.02) << "metres";  // SMPL's neutral rest joints are symmetric to about a centimetre
    auto before = foot_contacts(positions, d.fps), after = foot_contacts(mirrored, d.fps);
    auto left_toe = before.select(2, 2), right_toe_of_mirror = after.select(2, 3);
    ASSERT_GT(left_toe.sum().item<int64_t>(), 100);  // the clips do stand on their left feet
    const double agree = left_toe.eq(right_toe_of_mirror).to(at::kDouble).mean().item<double>();
    EXPECT_GT(agree, 0.97);
    // the stored contacts are the swapped ones, and labels, clips and starts are copied
    auto stored = at::from_blob(d.contacts.data(), {2 * N, W, 4}, at::kByte);
    EXPECT_TRUE(stored.narrow(0, N, N).equal(mirror_contacts(stored.narrow(0, 0, N))));
    for (const auto& [field, ids] : d.labels)
        for (int64_t n = 0; n < N; ++n) EXPECT_EQ(ids[static_cast<size_t>(N + n)], ids[static_cast<size_t>(n)]) << field;
    fs::remove_all(dir);
}

// A model with contact channels trains, predicts contacts (N, F, 4) and returns features of the
// representation alone.
TEST(Trainer, ContactChannelsArePredictedAndStripped) {
    auto dir = fs::temp_directory_path() / "vmdm_test_contact_channels";
    fs::remove_all(dir);
    auto data = bandai_windows(dir);
    if (data.empty()) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    TrainConfig c = tiny_x0_config(data, "rp6jr");
    c.steps = 2;
    c.contact_channels = true;
    c.out_dir = (dir / "run").string();
    train(c);
    auto model = MotionModel::load((dir / "run" / "checkpoint.pt").string());
    EXPECT_EQ(model->meta.contact_channels, 4);
    EXPECT_EQ(model->meta.net.feature_dim, feature_dim(Representation::RP6JR, 24) + 4);
    SampleConfig sc;
    sc.num = 3;
    sc.steps = 2;
    sc.foot_lock = true;
    sc.predicted_contacts = true;
    auto r = sample(*model, sc);
    EXPECT_EQ(r.features.size(2), feature_dim(Representation::RP6JR, 24));
    ASSERT_TRUE(r.contacts.defined());
    EXPECT_EQ(r.contacts.sizes(), (at::IntArrayRef{3, 64, 4}));
    EXPECT_EQ(r.contacts.scalar_type(), at::kBool);
    ASSERT_EQ(r.motions.size(), 3u);
    // The motions are decoded with the predicted contacts: the same decoding with them gives the same
    // motions, and with no contact at all (nothing to lock or follow) the unlocked ones.
    const auto& m = model->meta;
    auto with = features_to_motions(r.features, m.representation, m.skeleton_ref(), m.fps, {}, 0, nullptr, true, true, r.contacts);
    auto none = features_to_motions(r.features, m.representation, m.skeleton_ref(), m.fps, {}, 0, nullptr, true, true,
                                    at::zeros_like(r.contacts));
    auto raw = features_to_motions(r.features, m.representation, m.skeleton_ref(), m.fps, {});
    for (size_t i = 0; i < 3; ++i) {
        EXPECT_EQ(with[i].trans, r.motions[i].trans);
        EXPECT_EQ(with[i].poses, r.motions[i].poses);
        EXPECT_EQ(none[i].trans, raw[i].trans);
        EXPECT_EQ(none[i].poses, raw[i].poses);
    }
    // and contacts everywhere move the root (it follows every toe step), so the contacts given do drive it
    auto all = features_to_motions(r.features, m.representation, m.skeleton_ref(), m.fps, {}, 0, nullptr, true, true,
                                   at::ones_like(r.contacts));
    EXPECT_NE(all[0].trans, raw[0].trans);
    // predicted_contacts = false (the default): the same noise, the contacts found from the toes instead
    // (as for a model without the channels), and the predicted ones still reported
    sc.predicted_contacts = SampleConfig{}.predicted_contacts;
    ASSERT_FALSE(sc.predicted_contacts);
    auto d = sample(*model, sc);
    ASSERT_TRUE(d.contacts.defined());
    EXPECT_TRUE(at::equal(d.contacts, r.contacts));
    auto detected = features_to_motions(r.features, m.representation, m.skeleton_ref(), m.fps, {}, 0, nullptr, true, true);
    bool differs = false;
    for (size_t i = 0; i < 3; ++i) {
        EXPECT_EQ(d.motions[i].trans, detected[i].trans);
        EXPECT_EQ(d.motions[i].poses, detected[i].poses);
        differs = differs || d.motions[i].trans != r.motions[i].trans;
    }
    EXPECT_TRUE(differs) << "the two contact sources gave the same motions: the switch was not used";
    fs::remove_all(dir);
}

TEST(Checkpoint, BadFilesGiveClearErrors) {
    auto dir = fs::temp_directory_path() / "vmdm_test_ckpt";
    fs::create_directories(dir);
    ModelMeta meta;
    meta.net = DenoiserConfig::preset("tiny");
    meta.net.feature_dim = 72;
    meta.label_fields = {"action"};
    meta.vocabularies = {{"jump", "walk"}};
    meta.net.label_sizes = {2};
    MotionModel model(meta, at::zeros({72}), at::ones({72}));
    auto good = (dir / "good.pt").string();
    model.save(good);
    EXPECT_EQ(MotionModel::load(good)->meta.vocabularies[0][1], "walk");
    EXPECT_EQ(MotionModel::read_meta(good).label_id("action", "jump"), 0);
    EXPECT_THROW(MotionModel::read_meta(good).label_id("action", "swim"), std::invalid_argument);
    // Truncated.
    auto size = fs::file_size(good);
    fs::copy_file(good, dir / "cut.pt", fs::copy_options::overwrite_existing);
    fs::resize_file(dir / "cut.pt", size / 2);
    EXPECT_THROW(MotionModel::load((dir / "cut.pt").string()), CheckpointError);
    // Not a checkpoint at all.
    std::ofstream(dir / "text.pt") << "hello";
    EXPECT_THROW(MotionModel::load((dir / "text.pt").string()), CheckpointError);
    EXPECT_THROW(MotionModel::load((dir / "missing.pt").string()), CheckpointError);
    fs::remove_all(dir);
}

// The checksum catches what the torch archive itself accepts: an entry rewritten with other values.
TEST(Checkpoint, EditedEntriesAreRefusedByTheChecksum) {
    auto dir = fs::temp_directory_path() / "vmdm_test_checksum";
    fs::create_directories(dir);
    ModelMeta meta;
    meta.net = DenoiserConfig::preset("tiny");
    meta.net.feature_dim = 72;
    MotionModel model(meta, at::zeros({72}), at::ones({72}));
    auto expect_refused = [&](const std::string& name, const std::function<void(torch::serialize::OutputArchive&)>& edit) {
        const auto path = (dir / name).string();
        model.save(path, edit);  // `edit` runs after the real entries: it overwrites one of them
        try {
            MotionModel::load(path);
            ADD_FAILURE() << name << ": an edited checkpoint loaded";
        } catch (const CheckpointError& e) {
            EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
            EXPECT_NE(std::string(e.what()).find("checksum mismatch"), std::string::npos) << e.what();
        }
    };
    expect_refused("mean.pt", [](torch::serialize::OutputArchive& a) { a.write("mean", at::full({72}, 0.5)); });
    auto edited = meta.to_json();
    edited["fps"] = 60.0;
    expect_refused("meta.pt", [&](torch::serialize::OutputArchive& a) { a.write("meta", c10::IValue(edited.dump())); });
    // Unedited, it loads, and the stored checksum is the content's.
    model.save((dir / "good.pt").string());
    EXPECT_NO_THROW(MotionModel::load((dir / "good.pt").string()));
    // A version-1 file (written before checksums) still loads.
    auto v1 = meta.to_json();
    v1["format_version"] = 1;
    model.save((dir / "v1.pt").string(), [&](torch::serialize::OutputArchive& a) {
        a.write("meta", c10::IValue(v1.dump()));
        a.write("mean", at::full({72}, 0.25));
    });
    auto v1_model = MotionModel::load((dir / "v1.pt").string());
    EXPECT_FLOAT_EQ(v1_model->mean[3].item<float>(), 0.25f);
    EXPECT_EQ(v1_model->file_format_version, 1);
    EXPECT_EQ(MotionModel::load((dir / "good.pt").string())->file_format_version, kCheckpointFormatVersion);
    // A flipped byte anywhere gives a CheckpointError (from the archive's CRC or ours), never a crash,
    // or, where it lands in the archive's alignment padding, a model with exactly the saved content.
    auto good_model = MotionModel::load((dir / "good.pt").string());
    std::string bytes;
    {
        std::ifstream in(dir / "good.pt", std::ios::binary);
        bytes.assign(std::istreambuf_iterator<char>(in), {});
    }
    for (size_t pos : {bytes.size() / 5, bytes.size() / 2, bytes.size() * 4 / 5}) {
        std::string bad = bytes;
        bad[pos] = static_cast<char>(bad[pos] ^ 0x5a);
        std::ofstream(dir / "flip.pt", std::ios::binary | std::ios::trunc) << bad;
        try {
            auto loaded = MotionModel::load((dir / "flip.pt").string());
            auto a = good_model->net->parameters(), b = loaded->net->parameters();
            ASSERT_EQ(a.size(), b.size());
            for (size_t k = 0; k < a.size(); ++k) EXPECT_TRUE(a[k].equal(b[k])) << "byte " << pos << " changed a weight silently";
            EXPECT_TRUE(loaded->mean.equal(good_model->mean));
        } catch (const CheckpointError&) {
        }
    }
    fs::remove_all(dir);
}

TEST(Trainer, LabelDropoutDropsFieldsTogetherAndOnTheirOwn) {
    const int64_t B = 200000;
    auto labels = at::stack({at::full({B}, 3, at::kLong), at::full({B}, 5, at::kLong)}, 1);
    at::manual_seed(0);
    auto d = drop_labels(labels, 0.1, 0.2);
    auto gone = d.eq(-1).to(at::kDouble);
    // each field: 0.1 + 0.9 * 0.2 = 0.28; both: 0.1 + 0.9 * 0.04 = 0.136; style only kept: 0.9 * 0.2 * 0.8
    EXPECT_NEAR(gone.select(1, 0).mean().item<double>(), 0.28, 0.005);
    EXPECT_NEAR(gone.select(1, 1).mean().item<double>(), 0.28, 0.005);
    EXPECT_NEAR((gone.select(1, 0) * gone.select(1, 1)).mean().item<double>(), 0.136, 0.005);
    EXPECT_NEAR((gone.select(1, 0) * (1 - gone.select(1, 1))).mean().item<double>(), 0.144, 0.005);
    auto kept = d.ne(-1);
    EXPECT_TRUE(d.masked_select(kept).eq(labels.masked_select(kept)).all().item<bool>());  // kept ids are unchanged
    EXPECT_TRUE(drop_labels(labels, 0.0, 0.0).equal(labels));
    EXPECT_TRUE(drop_labels(labels, 1.0, 0.0).eq(-1).all().item<bool>());
}

TEST(Trainer, NoneLabelsTrainTheNoLabelEmbedding) {
    TrainingData d;
    d.num_windows = 3;
    d.window = 2;
    d.num_joints = 24;
    d.positions.assign(3 * 2 * 24 * 3, 0.f);
    d.poses.assign(3 * 2 * 24 * 3, 0.f);
    d.trans.assign(3 * 2 * 3, 0.f);
    d.contacts.assign(3 * 2 * 4, 0);
    d.split = {0, 0, 1};
    d.clip = {0, 1, 2};
    d.vocab["style"] = {"happy", "none", "tired"};
    d.labels["style"] = {2, 1, 0};
    auto enc = encode_training_data(d, Representation::RP6JR, {});
    EXPECT_EQ(enc.vocabularies, (std::vector<std::vector<std::string>>{{"happy", "tired"}}));  // "none" is not a class
    auto ids = enc.labels.select(1, 0);
    EXPECT_EQ(ids[0].item<int64_t>(), 1);   // tired
    EXPECT_EQ(ids[1].item<int64_t>(), -1);  // none -> no label
    EXPECT_EQ(ids[2].item<int64_t>(), 0);   // happy
    // and the sampler reads "none" as "no label" for that field
    ModelMeta meta;
    meta.label_fields = {"style"};
    meta.vocabularies = enc.vocabularies;
    EXPECT_EQ(meta.label_id("style", "none"), -1);
    EXPECT_EQ(meta.label_id("style", "tired"), 1);
    EXPECT_THROW(meta.label_id("style", "sad"), std::invalid_argument);
}

TEST(Trainer, EncodingInChunksEqualsEncodingAtOnce) {
    // encode_training_data works 512 windows at a time (memory); 1,100 windows cross two seams.
    at::manual_seed(4);
    const int64_t N = 1100, W = 3, J = 24;
    TrainingData d;
    d.num_windows = N;
    d.window = W;
    d.num_joints = J;
    auto poses = (at::rand({N, W, J, 3}) - 0.5) * 2.0, trans = at::randn({N, W, 3});
    auto pos = forward_kinematics_axis_angle(poses.to(at::kDouble), trans.to(at::kDouble), Skeleton::smpl24()).positions.to(at::kFloat);
    auto vec = [](const at::Tensor& t) { auto c = t.contiguous(); return std::vector<float>(c.data_ptr<float>(), c.data_ptr<float>() + c.numel()); };
    d.poses = vec(poses), d.trans = vec(trans), d.positions = vec(pos);
    d.contacts.assign(static_cast<size_t>(N * W * 4), 0);
    d.split.assign(static_cast<size_t>(N), 0);
    d.clip.assign(static_cast<size_t>(N), 0);
    for (auto rep : {Representation::RP6JR, Representation::RPMJR}) {
        auto whole = encode(rep, poses, trans, Skeleton::smpl24());
        auto enc = encode_training_data(d, rep, {});
        ASSERT_EQ(enc.features.sizes(), whole.sizes());
        EXPECT_TRUE(at::equal(enc.features, whole)) << representation_name(rep);
    }
    d.num_windows = 0;
    try {
        encode_training_data(d, Representation::RP6JR, {});
        FAIL() << "no windows accepted";
    } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find("no windows"), std::string::npos) << e.what();
    }
}

TEST(Trainer, TinyModelOverfitsEightRealWindows) {
    auto dir = fs::temp_directory_path() / "vmdm_test_overfit";
    fs::remove_all(dir);
    auto data = bandai_windows(dir);
    if (data.empty()) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    TrainConfig c;
    c.data = data;
    c.out_dir = (dir / "run").string();
    c.representation = "jp";
    c.objective = std::getenv("VMDM_OVERFIT_OBJECTIVE") ? std::getenv("VMDM_OVERFIT_OBJECTIVE") : "v";
    c.preset = "tiny";
    c.latent = 128;  // wider than the 72 features, so the input/output linears are no bottleneck
    c.ffn = 256;
    c.dropout = 0.0;
    c.cond_dropout = 0.0;
    c.field_dropout = 0.0;
    c.batch = 32;
    c.max_windows = 8;
    c.lr = std::getenv("VMDM_OVERFIT_LR") ? std::atof(std::getenv("VMDM_OVERFIT_LR")) : 2e-3;
    c.lr_final = c.lr * 0.01;  // decay: constant-lr Adam stalls at its gradient-noise floor (~3-5 cm here)
    // Geometric losses weigh x0 errors equally at every t, which slows memorisation at low noise;
    // this test is about the network and the objective (the geometric terms are tested below).
    c.geo_loss = false;
    c.steps = std::getenv("VMDM_OVERFIT_STEPS") ? std::atoi(std::getenv("VMDM_OVERFIT_STEPS")) : 2500;
    c.checkpoint_every = 0;
    c.progress = false;
    c.plot = false;
    c.ema_decay = 0;  // the optimizer's own weights: this is about what the network can memorise
    train(c);
    auto model = MotionModel::load((dir / "run" / "checkpoint.pt").string());
    auto d = load_training_data(data);
    auto enc = encode_training_data(d, Representation::JP, {});
    auto x0 = model->normalize(enc.features.narrow(0, 0, 8));
    at::manual_seed(5);
    auto t = at::full({8}, 100, at::kLong);
    auto eps = at::randn(x0.sizes());
    auto xt = model->schedule.q_sample(x0, t, eps);
    at::NoGradGuard ng;
    auto out = model->net->forward(xt, t, enc.labels.narrow(0, 0, 8));
    auto x0_hat = model->denormalize(model->schedule.predict_x0(model->meta.objective, out, xt, t));
    auto err = (x0_hat.unflatten(-1, {24, 3}) - enc.positions.narrow(0, 0, 8)).norm(2, -1).mean().item<double>();
    std::cout << "tiny model, 8 windows, " << c.steps << " steps: mean joint error of x0_hat at t=100: " << err * 100 << " cm\n";
    EXPECT_LT(err, 0.02);
    if (!std::getenv("VMDM_KEEP_TEST_RUNS")) fs::remove_all(dir);
}
