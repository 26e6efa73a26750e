// Benchmarks behind `vmdm bench {fk,train,sample}`: each returns a JSON report (bench/README.md
// explains every number). Sampling and training are timed through the real code paths, sample()
// and train(), and compared with bench/reference_pytorch.py run in the same invocation.
#pragma once
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace vmdm {

// FK and encode/decode throughput (frames/s) for batch x frames windows, all six representations.
nlohmann::json bench_fk(int64_t batch = 64, int64_t frames = 64, int repeats = 10);

struct BenchSampleOptions {
    std::vector<std::string> presets{"cpu", "paper"};
    std::vector<int64_t> batches{1, 64};
    std::vector<std::string> samplers{"ddim50", "ddpm1000"};
    std::vector<std::string> precisions{"fp32", "bf16"};
    int timed_steps = 6;           // steps timed when a full run would take longer than full_run_budget_s
    double full_run_budget_s = 15;  // runs estimated below this are timed whole
    bool reference = true;         // run bench/reference_pytorch.py for the same cases
    int64_t large_batch = 1000;    // also time this batch (kernel share of CPU time, peak RSS); 0: skip
    bool threads = true;           // 1 vs all threads at batch 64
    std::string model;             // a checkpoint for the CLI fixed-cost case ("" skips it)
    std::string cli;               // the vmdm executable for that case
};
nlohmann::json bench_sample(const BenchSampleOptions& options);

struct BenchTrainOptions {
    std::vector<std::string> presets{"cpu", "paper"};
    std::vector<std::string> precisions{"fp32", "bf16"};
    int64_t batch = 64;
    int warmup = 2, steps = 4;
    bool reference = true;
};
// Steps/s of the real trainer (rp6jr, v objective, geometric losses, Adam) on synthetic data of
// the SMPL-24 shape, the CPU time spent in the kernel, peak RSS, and the reference's x0-MSE step.
nlohmann::json bench_train(const BenchTrainOptions& options);

// Synthetic training data of the SMPL-24 shape (random poses, FK positions, contacts, two label
// fields): writes DIR/data.npz and returns its path.
std::string synthetic_training_data(const std::filesystem::path& dir, int64_t windows);

// GFLOP/s of the network's own products (batch 64 x 65 tokens) per backend: oneDNN fp32 and bf16
// (what the denoiser uses) and OpenBLAS fp32 through at::mm; best of `repeats` per shape.
nlohmann::json gemm_peaks(const std::string& preset, int repeats = 5);

}  // namespace vmdm
