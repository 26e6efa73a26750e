// Benchmarks behind `vmdm bench {fk,train,sample}` and bench/: each returns a JSON report.
#pragma once
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace vmdm {

// FK and encode/decode throughput (frames/s) for batch x frames windows, all six representations.
nlohmann::json bench_fk(int64_t batch = 64, int64_t frames = 64, int repeats = 10);

// Training steps/s per representation, with and without geometric losses, for the given presets,
// on random data of the SMPL-24 shape (batch x 64 frames; timing does not depend on the values).
nlohmann::json bench_train(const std::vector<std::string>& presets, int64_t batch = 64, int warmup = 2, int steps = 4);

// Sampling speed for {ddpm 1000, ddim 50} x batches x presets with randomly initialised models
// (timing does not depend on the weights): `timed_steps` denoising steps are timed and the full
// run is extrapolated; also the achieved GFLOP/s and the measured float32 matmul peak.
nlohmann::json bench_sample(const std::vector<std::string>& presets, const std::vector<int64_t>& batches, int timed_steps = 5);

// Best-of-n float32 matmul throughput (n x n) in GFLOP/s.
double matmul_gflops(int64_t n = 1024, int repeats = 5);

}  // namespace vmdm
