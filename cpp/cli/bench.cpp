// vmdm bench {fk,train,sample}: speed reports (JSON with --json). See vmdm/bench.h.
#include <iostream>
#include <memory>

#include "commands.h"
#include "vmdm/bench.h"
#include "vmdm/runtime.h"

namespace vmdm::cli {

namespace {
void print(const nlohmann::json& j, bool json) {
    if (json) {
        std::cout << j.dump(2) << "\n";
        return;
    }
    for (const auto& [k, v] : j.items()) std::cout << k << ": " << v.dump() << "\n";
}
}  // namespace

void add_bench_command(CLI::App& app) {
    auto json = std::make_shared<bool>(false);
    auto presets = std::make_shared<std::vector<std::string>>(std::vector<std::string>{"cpu", "paper"});
    auto batches = std::make_shared<std::vector<int64_t>>(std::vector<int64_t>{1, 64});
    auto steps = std::make_shared<int>(4);
    CLI::App* cmd = app.add_subcommand("bench", "Speed benchmarks: fk (FK + encode/decode), train (steps/s), sample (samples/s, GFLOP/s).");
    cmd->require_subcommand(1);
    auto fk = cmd->add_subcommand("fk", "FK and encode/decode throughput, 64 x 64 frames, all representations");
    auto train = cmd->add_subcommand("train", "training steps/s per representation, with and without geometric losses, batch 64");
    auto sample = cmd->add_subcommand("sample", "samples/s and GFLOP/s for ddpm 1000 / ddim 50 x batch sizes x presets");
    for (auto* c : {fk, train, sample}) c->add_flag("--json", *json, "print JSON");
    for (auto* c : {train, sample}) c->add_option("--presets", *presets, "model presets")->capture_default_str();
    train->add_option("--steps", *steps, "timed steps per configuration")->capture_default_str();
    sample->add_option("--batches", *batches, "batch sizes")->capture_default_str();
    sample->add_option("--steps", *steps, "timed denoising steps per run (the rest is extrapolated)")->capture_default_str();
    fk->callback([json] { configure_threads(); print(bench_fk(), *json); });
    train->callback([=] { configure_threads(); print(bench_train(*presets, 64, 2, *steps), *json); });
    sample->callback([=] { configure_threads(); print(bench_sample(*presets, *batches, *steps), *json); });
}

}  // namespace vmdm::cli
