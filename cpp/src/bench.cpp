#include "vmdm/bench.h"

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <thread>

#include "vmdm/data/prepare.h"
#include "vmdm/diffusion/gemm.h"
#include "vmdm/diffusion/sampler.h"
#include "vmdm/diffusion/trainer.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/representations.h"
#include "vmdm/runtime.h"

#ifndef VMDM_SOURCE_DIR_STR
#define VMDM_SOURCE_DIR_STR "."
#endif

namespace fs = std::filesystem;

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

double median(std::vector<double> v) {
    if (v.empty()) return 0;
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
}

// CPU seconds (user, system) of this process so far, and its peak RSS in MiB.
struct Usage {
    double user = 0, sys = 0, max_rss_mib = 0;
    static Usage now() {
        rusage r{};
        getrusage(RUSAGE_SELF, &r);
        return {r.ru_utime.tv_sec + r.ru_utime.tv_usec * 1e-6, r.ru_stime.tv_sec + r.ru_stime.tv_usec * 1e-6, r.ru_maxrss / 1024.0};
    }
};
nlohmann::json usage_between(const Usage& a, const Usage& b) {
    const double user = b.user - a.user, sys = b.sys - a.sys;
    return {{"user_cpu_s", user}, {"system_cpu_s", sys}, {"system_share", sys / std::max(1e-9, user + sys)},
            {"peak_rss_mib", b.max_rss_mib}};
}

// A randomly initialised model of the benchmark's shape: rp6jr (150 features, the paper's
// representation), v objective, two label fields (timing does not depend on the weights).
std::unique_ptr<MotionModel> random_model(const std::string& preset) {
    ModelMeta meta;
    meta.representation = Representation::RP6JR;
    meta.objective = Objective::V;
    meta.net = DenoiserConfig::preset(preset);
    meta.net.feature_dim = feature_dim(meta.representation, 24);
    meta.label_fields = {"content", "style"};
    meta.vocabularies = {std::vector<std::string>(10, "c"), std::vector<std::string>(7, "s")};
    for (int i = 0; i < 10; ++i) meta.vocabularies[0][i] += std::to_string(i);
    for (int i = 0; i < 7; ++i) meta.vocabularies[1][i] += std::to_string(i);
    meta.net.label_sizes = {10, 7};
    at::manual_seed(0);
    return std::make_unique<MotionModel>(meta, at::zeros({meta.net.feature_dim}), at::ones({meta.net.feature_dim}));
}

// Runs a shell command, returns its stdout (empty on failure) and exit status.
std::pair<std::string, int> run_command(const std::string& cmd) {
    std::string out;
    FILE* pipe = ::popen(cmd.c_str(), "r");
    if (!pipe) return {"", -1};
    std::array<char, 4096> buf{};
    while (size_t n = std::fread(buf.data(), 1, buf.size(), pipe)) out.append(buf.data(), n);
    const int status = ::pclose(pipe);
    return {out, status};
}

// One run of bench/reference_pytorch.py; its JSON or {"error": ...}.
nlohmann::json reference(const std::string& args, const std::string& wait_policy = "PASSIVE") {
    const std::string script = std::string(VMDM_SOURCE_DIR_STR) + "/bench/reference_pytorch.py";
    auto [out, status] = run_command("OMP_WAIT_POLICY=" + wait_policy + " /usr/bin/python3 '" + script + "' " + args + " 2>/dev/null");
    auto last = out.find_last_of('{');
    if (last == std::string::npos) return {{"error", "reference_pytorch.py " + args + " failed (status " + std::to_string(status) + ")"}};
    try {
        return nlohmann::json::parse(out.substr(last));
    } catch (...) {
        return {{"error", "reference_pytorch.py " + args + " printed no JSON"}};
    }
}

// The reference under autocast bf16 at its best settings: 1 and all threads, passive and active
// OpenMP waiting (passive helps its fp32 and hurts autocast), the fastest kept, its settings named.
nlohmann::json best_autocast_reference(const std::string& args, const std::string& rate_key) {
    nlohmann::json best;
    for (int threads : {1, at::get_num_threads()})
        for (const char* wait : {"PASSIVE", "ACTIVE"}) {
            auto r = reference(args + " --autocast bf16 --threads " + std::to_string(threads), wait);
            r["omp_wait_policy"] = wait;
            if (!r.contains(rate_key)) {
                if (best.is_null()) best = r;
                continue;
            }
            if (!best.contains(rate_key) || r[rate_key].get<double>() > best[rate_key].get<double>()) best = r;
            if (threads == 1 && at::get_num_threads() == 1) break;
        }
    return best;
}

struct SampleTiming {
    double seconds_per_run = 0;
    double seconds_per_step = 0;
    std::string timed;
};

// Times the real sample(): the per-step cost from `timed` steps (median; the run is cancelled
// after them), the fixed cost (set-up, smoothing, decoding) from a one-step run; the whole run
// is timed directly when the estimate is under `budget`.
SampleTiming time_sample(MotionModel& model, SampleConfig config, int timed, double budget) {
    const int64_t total = config.sampler == "ddpm" ? model.schedule.num_steps() : config.steps;
    std::vector<double> stamps;
    std::atomic<bool> cancel{false};
    auto progress = [&](int64_t done, int64_t) {
        stamps.push_back(now());
        if (static_cast<int64_t>(stamps.size()) > timed) cancel = true;
    };
    stamps.push_back(now());
    try {
        sample(model, config, progress, &cancel);
    } catch (const SamplingCancelled&) {
    }
    std::vector<double> steps;
    for (size_t i = 2; i < stamps.size(); ++i) steps.push_back(stamps[i] - stamps[i - 1]);  // the first step warms up
    SampleTiming r;
    r.seconds_per_step = median(steps);
    if (budget <= 0) return r;  // the per-step cost alone
    SampleConfig one = config;
    one.sampler = "ddim";
    one.steps = 1;
    double t0 = now();
    sample(model, one);
    const double fixed = std::max(0.0, now() - t0 - r.seconds_per_step);
    const double estimate = fixed + r.seconds_per_step * total;
    if (estimate <= budget) {
        // Best of 3 where they fit the budget, as the reference times its full runs: one run of a
        // 0.1 s case varies by 30-50% on a shared VM.
        const int repeats = estimate * 3 <= budget ? 3 : 1;
        r.seconds_per_run = best_seconds(repeats, [&] { sample(model, config); });
        r.timed = repeats > 1 ? "best of 3 full runs" : "full run";
    } else {
        r.seconds_per_run = estimate;
        r.timed = "median of " + std::to_string(steps.size()) + " steps x " + std::to_string(total) + " + fixed cost";
    }
    return r;
}

}  // namespace

// Synthetic training data of the SMPL-24 shape (random poses, FK positions, random contacts and
// labels), written where the real trainer reads it.
std::string synthetic_training_data(const fs::path& dir, int64_t windows) {
    const int64_t W = 64, J = 24;
    at::manual_seed(0);
    auto poses = at::randn({windows, W, J, 3}) * 0.3;
    auto trans = at::randn({windows, W, 3}).cumsum(1) * 0.01;
    auto positions = forward_kinematics_axis_angle(poses, trans, Skeleton::smpl24()).positions.contiguous();
    TrainingData d;
    d.num_windows = windows;
    d.window = static_cast<int>(W);
    d.num_joints = static_cast<int>(J);
    auto copy = [](const at::Tensor& t) {
        auto c = t.to(at::kFloat).contiguous();
        return std::vector<float>(c.data_ptr<float>(), c.data_ptr<float>() + c.numel());
    };
    d.poses = copy(poses);
    d.trans = copy(trans);
    d.positions = copy(positions);
    auto contacts = (at::rand({windows, W, 4}) < 0.5).to(at::kByte).contiguous();
    d.contacts.assign(contacts.data_ptr<uint8_t>(), contacts.data_ptr<uint8_t>() + contacts.numel());
    d.split.assign(windows, 0);
    d.clip.resize(windows);
    d.start.assign(windows, 0);
    for (int64_t i = 0; i < windows; ++i) d.clip[i] = static_cast<int32_t>(i);
    d.vocab["content"] = {"a", "b", "c", "d", "e", "f", "g", "h", "i", "j"};
    d.vocab["style"] = {"a", "b", "c", "d", "e", "f", "g"};
    for (const auto& [field, n] : std::vector<std::pair<std::string, int>>{{"content", 10}, {"style", 7}})
        for (int64_t i = 0; i < windows; ++i) d.labels[field].push_back(static_cast<int32_t>(i % n));
    for (int64_t i = 0; i < windows; ++i) d.clip_names.push_back("synthetic_" + std::to_string(i));
    d.clip_split.assign(windows, 0);
    d.meta = R"json({"source": "vmdm bench train (synthetic)"})json";
    fs::create_directories(dir);
    const std::string path = (dir / "data.npz").string();
    save_training_data(path, d);
    return path;
}

namespace {

fs::path scratch_dir(const std::string& name) {
    auto dir = fs::temp_directory_path() / ("vmdm-bench-" + std::to_string(::getpid()) + "-" + name);
    fs::create_directories(dir);
    // private (700): `vmdm serve` refuses a socket in a folder others can enter, and the CLI case starts one here
    fs::permissions(dir, fs::perms::owner_all, fs::perm_options::replace);
    return dir;
}
}  // namespace

nlohmann::json gemm_peaks(const std::string& preset, int repeats) {
    const auto c = DenoiserConfig::preset(preset);
    const int64_t M = 64 * 65;
    const std::vector<std::array<int64_t, 2>> shapes{{c.latent, 3 * c.latent}, {c.latent, c.latent}, {c.latent, c.ffn}, {c.ffn, c.latent}};
    nlohmann::json out = {{"m", M}};
    double best_f32 = 0, best_bf16 = 0, best_blas = 0;
    for (const auto& [K, N] : shapes) {
        auto a = at::randn({M, K}), w = at::randn({N, K});
        auto a16 = a.to(at::kBFloat16), w16 = w.to(at::kBFloat16);
        const double flops = 2.0 * M * N * K;
        const double f32 = flops / best_seconds(repeats, [&] { gemm::linear(a, w); }) / 1e9;
        // Without native bf16 (AVX2 only) oneDNN makes no bf16 product: that peak is left out.
        const double bf16 = gemm::has_fast_bf16() ? flops / best_seconds(repeats, [&] { gemm::linear(a16, w16); }) / 1e9 : 0.0;
        const double blas = flops / best_seconds(repeats, [&] { at::mm(a, w.t()); }) / 1e9;
        const std::string key = std::to_string(M) + "x" + std::to_string(K) + "x" + std::to_string(N);
        out["shapes"][key] = {{"onednn_fp32", f32}, {"onednn_bf16", bf16}, {"openblas_fp32", blas}};
        best_f32 = std::max(best_f32, f32);
        best_bf16 = std::max(best_bf16, bf16);
        best_blas = std::max(best_blas, blas);
    }
    out["peak_gflops"] = {{"onednn_fp32", best_f32}, {"openblas_fp32", best_blas}};
    out["peak_gflops"]["onednn_bf16"] = best_bf16 > 0 ? nlohmann::json(best_bf16) : nlohmann::json(nullptr);
    // The machine's product peaks at these shapes: the best fp32 backend, and oneDNN's bf16.
    out["fp32_peak_gflops"] = std::max(best_f32, best_blas);
    out["bf16_peak_gflops"] = out["peak_gflops"]["onednn_bf16"];
    out["kernels"] = {{"fp32", gemm::kernel_name(M, c.latent, c.ffn, at::kFloat)},
                      {"bf16", gemm::has_fast_bf16() ? gemm::kernel_name(M, c.latent, c.ffn, at::kBFloat16) : "none (no native bf16)"}};
    return out;
}

// Achieved product GFLOP/s of a case and its fractions of the peaks gemm_peaks() measured in the
// same run (a bf16 fraction only where the CPU has bf16 products).
static void add_throughput(nlohmann::json& c, double flops_per_step, double seconds_per_step, const nlohmann::json& peaks) {
    const double gflops = flops_per_step / seconds_per_step / 1e9;
    c["gflop_per_step"] = flops_per_step / 1e9;
    c["network_gflops"] = gflops;
    c["fraction_of_fp32_peak"] = gflops / peaks["fp32_peak_gflops"].get<double>();
    c["fraction_of_bf16_peak"] = peaks["bf16_peak_gflops"].is_null()
                                     ? nlohmann::json(nullptr)
                                     : nlohmann::json(gflops / peaks["bf16_peak_gflops"].get<double>());
}

// speedup_vs_reference: vMDM fp32 over the reference's fp32, vMDM bf16 over the reference under
// autocast bf16 (what a PyTorch user gains), and speedup_vs_fp32_reference for bf16 over fp32.
static void add_speedups(nlohmann::json& out, const std::string& rkey, const std::vector<std::string>& precisions,
                         const std::string& rate, const nlohmann::json& ref, const nlohmann::json& ref_bf16) {
    for (const auto& precision : precisions) {
        const std::string key = rkey + "_" + precision;
        const double mine = out["cases"][key][rate].get<double>();
        if (ref.contains(rate)) {
            const double fp32_ratio = mine / ref[rate].get<double>();
            out[precision == "bf16" ? "speedup_vs_fp32_reference" : "speedup_vs_reference"][key] = fp32_ratio;
        }
        if (precision == "bf16" && ref_bf16.contains(rate)) out["speedup_vs_reference"][key] = mine / ref_bf16[rate].get<double>();
    }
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

nlohmann::json bench_sample(const BenchSampleOptions& o) {
    const int threads = at::get_num_threads();
    nlohmann::json out = {{"torch_threads", threads},
                          {"representation", "rp6jr (150 features), 64 frames, labels given, guidance 1, smoothing sigma 1"}};
    for (const auto& preset : o.presets) {
        out["gemm"][preset] = gemm_peaks(preset);
        auto model = random_model(preset);
        out["forward_gflop_per_sample"][preset] = model->net->forward_flops(1, 64) / 1e9;
        for (int64_t B : o.batches) {
            for (const auto& sampler : o.samplers) {
                const bool ddpm = sampler.rfind("ddpm", 0) == 0;
                const int64_t total = ddpm ? 1000 : std::stoll(sampler.substr(4));
                for (const auto& precision : o.precisions) {
                    SampleConfig c;
                    c.sampler = ddpm ? "ddpm" : "ddim";
                    c.steps = total;
                    c.num = B;
                    c.labels = {{"content", "c0"}, {"style", "s0"}};
                    c.precision = precision_from_name(precision);
                    auto r = time_sample(*model, c, o.timed_steps, o.full_run_budget_s);
                    const std::string key = preset + "_" + sampler + "_batch" + std::to_string(B) + "_" + precision;
                    out["cases"][key] = {{"seconds_per_run", r.seconds_per_run}, {"samples_per_s", B / r.seconds_per_run},
                                         {"seconds_per_step", r.seconds_per_step}, {"timed", r.timed}};
                    add_throughput(out["cases"][key], model->net->forward_flops(B, 64), r.seconds_per_step, out["gemm"][preset]);
                }
                if (o.reference) {
                    const bool whole = !ddpm && B <= 8;
                    std::string args = "sample --preset " + preset + " --batch " + std::to_string(B) + " --sampler " +
                                       (ddpm ? "ddpm" : "ddim") + " --total-steps " + std::to_string(total) +
                                       (whole ? " --repeats 3" : " --timed-steps " + std::to_string(o.timed_steps));
                    auto ref = reference(args);
                    const std::string rkey = preset + "_" + sampler + "_batch" + std::to_string(B);
                    out["reference"][rkey] = ref;
                    const bool bf16 = std::find(o.precisions.begin(), o.precisions.end(), "bf16") != o.precisions.end();
                    nlohmann::json ref_bf16;
                    if (bf16) out["reference"][rkey + "_autocast_bf16"] = ref_bf16 = best_autocast_reference(args, "samples_per_s");
                    add_speedups(out, rkey, o.precisions, "samples_per_s", ref, ref_bf16);
                }
            }
        }
    }
    if (o.threads && !o.presets.empty()) {
        // Same case on one thread and on all of them: does the second core pay?
        const std::string preset = o.presets.back();
        auto model = random_model(preset);
        SampleConfig c;
        c.num = 64;
        c.steps = 50;
        c.labels = {{"content", "c0"}};
        nlohmann::json t;
        for (const auto& precision : o.precisions) {
            c.precision = precision_from_name(precision);
            // 1, all, 1, all threads, each the median of 7 steps; the better of each pair. A
            // single 3-step sample of each moved the ratio by +-0.1 between runs on this VM.
            double one = 1e30, all = 1e30;
            for (int round = 0; round < 2; ++round) {
                configure_runtime(1);
                one = std::min(one, time_sample(*model, c, 8, 0).seconds_per_step);
                configure_runtime(threads);
                all = std::min(all, time_sample(*model, c, 8, 0).seconds_per_step);
            }
            t[preset + "_ddim50_batch64_" + precision] = {{"seconds_per_step_1_thread", one},
                                                         {"seconds_per_step_" + std::to_string(threads) + "_threads", all},
                                                         {"speedup", one / all}};
        }
        out["threads_scaling"] = t;
    }
    if (o.large_batch > 0 && !o.presets.empty()) {
        // Kernel share of CPU time and peak RSS at a large batch: the whole call as `vmdm sample` makes
        // it (its first step touches all the memory the batch needs; decoding and foot locking at the
        // end), the steps after the first, and the decoding alone.
        const std::string preset = o.presets.back();
        auto model = random_model(preset);
        SampleConfig c;
        c.num = o.large_batch;
        const int timed = 4;
        c.steps = timed;
        c.foot_lock = true;
        c.labels = {{"content", "c0"}};
        std::vector<Usage> marks{Usage::now()};
        std::vector<double> stamps{now()};
        sample(*model, c, [&](int64_t, int64_t) {
            marks.push_back(Usage::now());
            stamps.push_back(now());
        });
        marks.push_back(Usage::now());
        stamps.push_back(now());
        const size_t last_step = marks.size() - 2;
        nlohmann::json j = {{"preset", preset}, {"batch", o.large_batch}, {"steps", timed},
                            {"first_step_s", stamps[1] - stamps[0]},
                            {"seconds_per_step_after_first", (stamps[last_step] - stamps[1]) / (timed - 1)},
                            {"decode_and_foot_lock_s", stamps.back() - stamps[last_step]},
                            {"whole_call", usage_between(marks.front(), marks.back())},
                            {"after_first_step", usage_between(marks[1], marks[last_step])},
                            {"decode_and_foot_lock", usage_between(marks[last_step], marks.back())},
                            {"allocator", cpu_allocator_stats().installed ? "vmdm caching" : "system (VMDM_CPU_ALLOCATOR=system)"}};
        out["large_batch"] = j;
    }
    if (!o.model.empty() && !o.cli.empty() && fs::exists(o.model)) {
        // `vmdm sample --num 1 --steps 50` as a process, on its own (LibTorch starts in it) and handed
        // to a running `vmdm serve`, against the same call on a loaded, warmed-up model.
        auto model = MotionModel::load(o.model);
        SampleConfig c;
        // Medians on both sides (the process runs vary more than the in-process calls).
        std::vector<double> api_runs;
        sample(*model, c);  // warm-up
        for (int i = 0; i < 5; ++i) {
            const double t0 = now();
            sample(*model, c);
            api_runs.push_back(now() - t0);
        }
        const double api = median(api_runs);
        const auto dir = scratch_dir("cli");
        const auto out_file = dir / "one.npz";
        const std::string args = " sample --model '" + o.model + "' --out '" + out_file.string() + "' --no-progress >/dev/null 2>&1";
        auto median_of_runs = [&](const std::string& env) {
            std::vector<double> runs;
            for (int i = 0; i < 5; ++i) {
                const double t0 = now();
                run_command(env + " '" + o.cli + "'" + args);
                runs.push_back(now() - t0);
            }
            return median(runs);
        };
        const double alone = median_of_runs("VMDM_SERVER=off");
        nlohmann::json j = {{"model", o.model}, {"api_seconds", api}, {"cli_seconds", alone}, {"ratio", alone / api}};
        // The server: vmdm-core next to the launcher, on a socket of its own, warmed up with the model.
        const auto sock = dir / "serve.sock";
        const auto core = (fs::path(o.cli).parent_path() / "vmdm-core").string();
        const pid_t pid = ::fork();
        if (pid == 0) {
            const int null_fd = ::open("/dev/null", O_WRONLY);
            ::dup2(null_fd, 1);
            ::dup2(null_fd, 2);
            ::execl(core.c_str(), "vmdm", "serve", "--socket", sock.c_str(), "--warm-up", o.model.c_str(), "--idle-exit", "5",
                    static_cast<char*>(nullptr));
            ::_exit(127);
        }
        bool up = false;
        for (int i = 0; pid > 0 && i < 600 && !up; ++i) {  // up to 60 s
            std::this_thread::sleep_for(std::chrono::milliseconds(100));
            up = fs::exists(sock);
        }
        if (up) {
            const double served = median_of_runs("VMDM_SERVER='" + sock.string() + "'");
            j["served_cli_seconds"] = served;
            j["served_ratio"] = served / api;
        } else {
            j["served_error"] = "vmdm serve did not start";
        }
        if (pid > 0) {
            ::kill(pid, SIGTERM);
            ::waitpid(pid, nullptr, 0);
        }
        fs::remove_all(dir);
        out["cli_fixed_cost"] = j;
    }
    return out;
}

nlohmann::json bench_train(const BenchTrainOptions& o) {
    nlohmann::json out = {{"batch", o.batch}, {"torch_threads", at::get_num_threads()},
                          {"case", "real trainer: rp6jr, v objective, geometric losses (FK), Adam; synthetic data"}};
    const auto dir = scratch_dir("train");
    const auto data = synthetic_training_data(dir, 256);
    for (const auto& preset : o.presets) {
        out["gemm"][preset] = gemm_peaks(preset);
        // A training step's products: the forward pass and, in the backward pass, the gradients of
        // the inputs and of the weights, each as many FLOPs as the forward (3x in all).
        const double step_flops = 3 * random_model(preset)->net->forward_flops(o.batch, 64);
        out["optimizer_step"][preset] = time_optimizer_step(random_model(preset)->net->parameters(), 30);
        for (const auto& precision : o.precisions) {
            TrainConfig c;
            c.data = data;
            c.out_dir = (dir / (preset + "_" + precision)).string();
            c.representation = "rp6jr";
            c.objective = "v";
            c.preset = preset;
            c.batch = o.batch;
            c.steps = o.warmup + o.steps;
            c.checkpoint_every = 0;
            c.progress = false;
            c.plot = false;
            c.precision = precision;
            std::vector<double> stamps;
            Usage before;
            auto r = train(c, [&](int64_t step, const std::map<std::string, double>&) {
                if (step == o.warmup) before = Usage::now();
                stamps.push_back(now());
                return true;
            });
            std::vector<double> steps;
            for (size_t i = o.warmup; i < stamps.size(); ++i) steps.push_back(stamps[i] - stamps[i - 1]);
            const double per_step = median(steps);
            auto j = usage_between(before, Usage::now());
            j["seconds_per_step"] = per_step;
            j["steps_per_s"] = 1 / per_step;
            j["final_loss"] = r.last_losses["total"];
            add_throughput(j, step_flops, per_step, out["gemm"][preset]);
            out["cases"][preset + "_batch" + std::to_string(o.batch) + "_" + precision] = j;
        }
        if (o.reference) {
            const std::string args = "train --preset " + preset + " --batch " + std::to_string(o.batch) + " --steps " + std::to_string(o.steps);
            auto ref = reference(args);
            const std::string rkey = preset + "_batch" + std::to_string(o.batch);
            out["reference"][rkey] = ref;
            const bool bf16 = std::find(o.precisions.begin(), o.precisions.end(), "bf16") != o.precisions.end();
            nlohmann::json ref_bf16;
            if (bf16) out["reference"][rkey + "_autocast_bf16"] = ref_bf16 = best_autocast_reference(args, "steps_per_s");
            add_speedups(out, rkey, o.precisions, "steps_per_s", ref, ref_bf16);
        }
    }
    fs::remove_all(dir);
    return out;
}

}  // namespace vmdm
