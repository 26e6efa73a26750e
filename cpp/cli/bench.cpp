// vmdm bench {fk,train,sample}: speed reports (JSON with --json). See vmdm/bench.h.
#include <filesystem>
#include <iostream>
#include <memory>

#include "commands.h"
#include "vmdm/bench.h"
#include "vmdm/runtime.h"

namespace vmdm::cli {

namespace {
std::string self_executable() { return std::filesystem::read_symlink("/proc/self/exe").string(); }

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
    auto no_reference = std::make_shared<bool>(false);
    auto so = std::make_shared<BenchSampleOptions>();
    so->model = std::string(VMDM_SOURCE_DIR_STR) + "/models/default.pt";
    auto to = std::make_shared<BenchTrainOptions>();
    CLI::App* cmd = app.add_subcommand("bench", "Speed benchmarks: fk (FK + encode/decode), train (steps/s), sample (samples/s); "
                                                "train and sample run bench/reference_pytorch.py too (bench/README.md).");
    cmd->require_subcommand(1);
    auto fk = cmd->add_subcommand("fk", "FK and encode/decode throughput, 64 x 64 frames, all representations");
    auto train = cmd->add_subcommand("train", "steps/s of the real trainer (rp6jr, geometric losses, Adam), batch 64, vs the PyTorch reference");
    auto sample = cmd->add_subcommand("sample", "samples/s of the real sample() for presets x samplers x batches x precisions, vs the PyTorch reference");
    for (auto* c : {fk, train, sample}) c->add_flag("--json", *json, "print JSON");
    for (auto* c : {train, sample}) c->add_flag("--no-reference", *no_reference, "skip bench/reference_pytorch.py (needs python3-torch)");
    sample->add_option("--presets", so->presets, "model presets")->capture_default_str();
    sample->add_option("--batches", so->batches, "batch sizes")->capture_default_str();
    sample->add_option("--samplers", so->samplers, "ddimN and/or ddpm1000")->capture_default_str();
    sample->add_option("--precisions", so->precisions, "fp32 and/or bf16")->capture_default_str();
    sample->add_option("--timed-steps", so->timed_steps, "steps timed when a full run would exceed --budget")->capture_default_str();
    sample->add_option("--budget", so->full_run_budget_s, "seconds under which a run is timed whole")->capture_default_str();
    sample->add_option("--large-batch", so->large_batch, "batch for the kernel-time / peak-RSS case (0: skip)")->capture_default_str();
    sample->add_option("--model", so->model, "checkpoint for the CLI fixed-cost case ('' skips it)")->capture_default_str();
    sample->add_flag("--no-threads", [so](int64_t) { so->threads = false; }, "skip the 1-vs-all-threads case");
    train->add_option("--presets", to->presets, "model presets")->capture_default_str();
    train->add_option("--precisions", to->precisions, "fp32 and/or bf16")->capture_default_str();
    train->add_option("--steps", to->steps, "timed steps per configuration")->capture_default_str();
    train->add_option("--batch", to->batch, "windows per batch")->capture_default_str();
    fk->callback([json] { configure_runtime(); print(bench_fk(), *json); });
    train->callback([=] {
        configure_runtime();
        to->reference = !*no_reference;
        print(bench_train(*to), *json);
    });
    sample->callback([=] {
        configure_runtime();
        so->reference = !*no_reference;
        so->cli = self_executable();
        print(bench_sample(*so), *json);
    });
}

}  // namespace vmdm::cli
