// vmdm bench {fk,train,sample}: speed reports (JSON with --json). See vmdm/bench.h.
#include <netinet/in.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <fcntl.h>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <sstream>

#include "commands.h"
#include "vmdm/bench.h"
#include "vmdm/diffusion/distributed.h"
#include "vmdm/runtime.h"

namespace vmdm::cli {

namespace {
std::string self_executable() { return std::filesystem::read_symlink("/proc/self/exe").string(); }

extern "C" char** environ;

int free_port() {
    const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = 0;
    socklen_t len = sizeof(a);
    if (fd < 0 || ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) != 0 || ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0)
        throw std::runtime_error("bench train --distributed: no free TCP port on 127.0.0.1");
    ::close(fd);
    return ntohs(a.sin_port);
}

struct DistBenchOptions {
    std::vector<int> worlds{1, 2};
    std::string preset = "cpu";
    int64_t global_batch = 64;
    int64_t steps = 12;
};

// `vmdm train --distributed` run by `world` local processes (loopback, Gloo) on synthetic data;
// returns rank 0's --stats-json.
nlohmann::json run_distributed_case(const std::string& self, const std::filesystem::path& dir, const std::string& data, int world,
                                    bool overlap, const DistBenchOptions& o) {
    namespace fs = std::filesystem;
    const std::string name = "w" + std::to_string(world) + (overlap ? "" : "_no_overlap");
    const int port = free_port();
    const int threads = dist::threads_per_rank(world);
    std::vector<pid_t> pids;
    for (int rank = 0; rank < world; ++rank) {
        std::vector<std::string> args = {self, "train", "--distributed", "--data", data, "--out", (dir / name).string(), "--rep", "rp6jr",
                                         "--preset", o.preset, "--global-batch", std::to_string(o.global_batch), "--steps",
                                         std::to_string(o.steps), "--checkpoint-every", "0", "--no-progress", "--no-plot",
                                         "--stats-json", (dir / (name + "_rank" + std::to_string(rank) + ".json")).string()};
        if (!overlap) args.push_back("--no-overlap");
        std::vector<std::string> env;
        for (char** e = environ; *e; ++e) {
            const std::string kv = *e;
            const std::string key = kv.substr(0, kv.find('='));
            if (key != "MASTER_ADDR" && key != "MASTER_PORT" && key != "WORLD_SIZE" && key != "RANK" && key != "LOCAL_RANK" &&
                key != "LOCAL_WORLD_SIZE" && key != "VMDM_NUM_THREADS")
                env.push_back(kv);
        }
        for (const auto& kv : {std::string("MASTER_ADDR=127.0.0.1"), "MASTER_PORT=" + std::to_string(port), "WORLD_SIZE=" + std::to_string(world),
                               "RANK=" + std::to_string(rank), "LOCAL_RANK=" + std::to_string(rank),
                               "LOCAL_WORLD_SIZE=" + std::to_string(world), "VMDM_NUM_THREADS=" + std::to_string(threads)})
            env.push_back(kv);
        std::vector<char*> argv, envp;
        for (auto& a : args) argv.push_back(a.data());
        argv.push_back(nullptr);
        for (auto& e : env) envp.push_back(e.data());
        envp.push_back(nullptr);
        const std::string log = (dir / (name + "_rank" + std::to_string(rank) + ".log")).string();
        posix_spawn_file_actions_t fa;
        posix_spawn_file_actions_init(&fa);
        posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
        posix_spawn_file_actions_adddup2(&fa, 1, 2);
        pid_t pid = 0;
        const int rc = posix_spawn(&pid, self.c_str(), &fa, nullptr, argv.data(), envp.data());
        posix_spawn_file_actions_destroy(&fa);
        if (rc != 0) throw std::runtime_error("bench train --distributed: cannot start " + self);
        pids.push_back(pid);
    }
    bool ok = true;
    for (pid_t pid : pids) {
        int status = 0;
        waitpid(pid, &status, 0);
        ok = ok && WIFEXITED(status) && WEXITSTATUS(status) == 0;
    }
    if (!ok) {
        std::ifstream in(dir / (name + "_rank0.log"));
        std::stringstream ss;
        ss << in.rdbuf();
        throw std::runtime_error("bench train --distributed: a rank of the " + std::to_string(world) + "-process run failed:\n" + ss.str());
    }
    std::ifstream in(dir / (name + "_rank0.json"));
    auto j = nlohmann::json::parse(in);
    auto d = j["distributed"];
    d["threads_per_rank"] = threads;
    d["steps_per_s"] = d["median_step_s"].get<double>() > 0 ? 1.0 / d["median_step_s"].get<double>() : 0.0;
    return d;
}

nlohmann::json bench_train_distributed(const DistBenchOptions& o) {
    namespace fs = std::filesystem;
    const auto dir = fs::temp_directory_path() / ("vmdm-bench-" + std::to_string(::getpid()) + "-dist");
    fs::create_directories(dir);
    const auto data = synthetic_training_data(dir, 256);
    const std::string self = self_executable();
    nlohmann::json out = {{"case", "vmdm train --distributed, local processes over loopback (Gloo), rp6jr, v, geometric losses, "
                                    "synthetic data; the global batch stays fixed (strong scaling), the cores are split over the ranks"},
                          {"preset", o.preset}, {"global_batch", o.global_batch}, {"steps", o.steps},
                          {"cpus", available_cpus()}};
    try {
        for (int world : o.worlds) {
            out["runs"]["world" + std::to_string(world)] = run_distributed_case(self, dir, data, world, true, o);
            if (world > 1) out["runs"]["world" + std::to_string(world) + "_no_overlap"] = run_distributed_case(self, dir, data, world, false, o);
        }
    } catch (...) {
        fs::remove_all(dir);
        throw;
    }
    fs::remove_all(dir);
    auto& runs = out["runs"];
    if (runs.contains("world1"))
        for (auto& [k, v] : runs.items())
            if (k != "world1") out["speedup_vs_world1"][k] = v["steps_per_s"].get<double>() / runs["world1"]["steps_per_s"].get<double>();
    for (auto& [k, v] : runs.items()) {
        if (k.find("_no_overlap") == std::string::npos || !v.contains("exposed_allreduce_s_per_step")) continue;
        // Without overlap, the time in finish() is the whole all-reduce: its share of a step.
        out["allreduce_share_of_step"][k.substr(0, k.find("_no_overlap"))] = v["exposed_allreduce_s_per_step"].get<double>() / v["median_step_s"].get<double>();
    }
    return out;
}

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
    auto distributed = std::make_shared<bool>(false);
    auto dbo = std::make_shared<DistBenchOptions>();
    train->add_flag("--distributed", *distributed,
                    "steps/s of `vmdm train --distributed` with 1 vs 2 local processes (--worlds) and the all-reduce share of a step");
    train->add_option("--worlds", dbo->worlds, "--distributed: process counts")->capture_default_str();
    train->add_option("--dist-preset", dbo->preset, "--distributed: model preset")->capture_default_str();
    train->add_option("--global-batch", dbo->global_batch, "--distributed: windows per step over all ranks")->capture_default_str();
    train->add_option("--dist-steps", dbo->steps, "--distributed: steps per run (the median step is reported)")->capture_default_str();
    fk->callback([json] { configure_runtime(); print(bench_fk(), *json); });
    train->callback([=] {
        if (*distributed) {
            print(bench_train_distributed(*dbo), *json);
            return;
        }
        configure_runtime();
        to->reference = !*no_reference;
        print(bench_train(*to), *json);
    });
    sample->callback([=] {
        configure_runtime();
        so->reference = !*no_reference;
        so->cli = executable_dir() + "/vmdm";  // the launcher users type (vmdm-core is self)
        print(bench_sample(*so), *json);
    });
}

}  // namespace vmdm::cli
