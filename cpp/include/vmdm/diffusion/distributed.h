// Data-parallel training on LibTorch's c10d (`vmdm train --distributed`): rendezvous through a
// TCPStore, collectives through ProcessGroupGloo (CPU) or ProcessGroupNCCL (a CUDA LibTorch).
//
// Launch: every process reads the launcher environment, as torchrun, SLURM (srun) or a Kubernetes
// job sets it: MASTER_ADDR, MASTER_PORT, RANK, WORLD_SIZE, LOCAL_RANK (and LOCAL_WORLD_SIZE);
// under srun without RANK, SLURM_PROCID / SLURM_NTASKS / SLURM_LOCALID stand in. Rank 0 hosts the
// store at MASTER_ADDR:MASTER_PORT. Gloo talks over the interface that reaches MASTER_ADDR
// (GLOO_SOCKET_IFNAME picks one by name instead).
//
// Data: the global batch of step s is the window stream positions [(s-1)*G, s*G), G = per-rank batch
// x world size; the stream is the concatenation of one seeded permutation of the windows per epoch,
// so every window is used once per epoch. Rank r takes positions [r*b, (r+1)*b) of each global batch:
// the ranks' shards never overlap and their union is the batch a single process would take.
// Timesteps, noise, condition dropout and network dropout are drawn for the whole global batch on
// every rank (same seed) and each rank keeps its slice, so 1, 2 or 4 processes with the same global
// batch compute the same loss and gradient up to float rounding.
//
// Gradients: a GradientSync flattens the parameters' gradients into buckets of about bucket_mb MiB
// (in reverse parameter order, the order backward produces them), all-reduces (sums) each bucket as
// soon as its last gradient arrives, from autograd hooks, while backward continues, and divides by
// the world size. Buckets start strictly in order on every rank, so the collectives always match.
//
// Failure: a collective that fails (a rank died: its sockets close) or exceeds the timeout throws
// DistributedError naming the rank, the step and the cause; a watchdog ends the process if it is
// still alive some seconds later, so no rank hangs in teardown.
#pragma once
#include <ATen/ATen.h>

#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "vmdm/io/temp_folder.h"

namespace vmdm::dist {

struct LaunchEnv {
    std::string master_addr = "127.0.0.1";
    int master_port = 29500;
    int rank = 0, world_size = 1, local_rank = 0, local_world_size = 1;
    bool from_launcher = false;  // WORLD_SIZE (or SLURM_NTASKS) was set
    // Reads the environment; throws std::invalid_argument naming the variable that is missing or wrong.
    static LaunchEnv from_environment();
    std::string describe() const;
};

// Whether this build can run a process group (Gloo headers found at build time) and NCCL.
bool have_gloo();
bool have_nccl();

// Upper limits of the timeouts (--dist-timeout) and of --bucket-mb: beyond them the millisecond and
// byte counts they become would overflow (a NaN or 1e300 reached an undefined float-to-int cast).
constexpr double kMaxTimeoutSeconds = 1e6;  // 11.6 days
constexpr double kMaxBucketMiB = 1024;

struct Options {
    std::string backend = "auto";  // auto (nccl on CUDA where built, else gloo), gloo, nccl
    double timeout_s = 180;        // any collective waiting longer fails; (0, kMaxTimeoutSeconds]
    double rendezvous_timeout_s = 300;
};

class DistributedError : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

class ProcessGroup {
public:
    // Connects to the store and builds the group (every rank must call it).
    static std::unique_ptr<ProcessGroup> create(const LaunchEnv& env, const Options& options, const at::Device& device);
    ~ProcessGroup();
    int rank() const;
    int world_size() const;
    const std::string& backend() const;
    // Blocking collectives on `t` in place (sum / max / root's value / nothing); `what` names the
    // operation in error messages.
    void allreduce_sum(at::Tensor& t, const std::string& what);
    void allreduce_max(at::Tensor& t, const std::string& what);
    void broadcast(at::Tensor& t, int root, const std::string& what);
    void barrier(const std::string& what);
    // The step reported in error messages.
    void set_step(int64_t step);

    struct Impl;
    Impl& impl() { return *impl_; }

private:
    explicit ProcessGroup(std::unique_ptr<Impl> impl);
    std::unique_ptr<Impl> impl_;
};

// Rank 0's bytes of `path` on every rank ({} where rank 0 has no such file): the checkpoint to
// resume from, without a shared file system. Other ranks get them written (atomically) into a
// private temporary folder, whose file's path is returned (removed when the returned holder
// dies); rank 0 gets `path`.
struct SharedFile {
    std::string path;                     // "" when rank 0 has none
    std::unique_ptr<TempFolder> folder;   // other ranks: the folder holding the copy
};
std::unique_ptr<SharedFile> share_file_from_rank0(ProcessGroup& pg, const std::string& path);

// Copies rank 0's values of the tensors (the model's parameters) to every rank.
void broadcast_parameters(ProcessGroup& pg, const std::vector<at::Tensor>& params);

// What every rank of a job must share, each item a (description, hash) pair: "training settings
// (lr)" and the hash of that option's value, "training data (...)" and a checksum of the windows.
using Fingerprints = std::vector<std::pair<std::string, uint64_t>>;
// Fails on every rank with DistributedError "rank R: the ranks were started with different A, B;
// ..." naming each item whose hash is not the same on all ranks (every rank passes the same list).
void check_same_everywhere(ProcessGroup& pg, const Fingerprints& items);

// Bucketed gradient all-reduce (see the top of this file). Usage per step:
//   sync.begin_step(); loss.backward(); auto avg = sync.finish(extras); optimizer.step();
// finish() waits for every bucket, writes the averaged gradient into each parameter's .grad (a
// parameter without a gradient on every rank keeps none, as in one process) and returns `extras`
// (small values such as the loss terms) averaged over the ranks, all-reduced with the last bucket.
class GradientSync {
public:
    GradientSync(ProcessGroup& pg, std::vector<at::Tensor> params, double bucket_mb = 4, bool overlap = true);
    ~GradientSync();
    GradientSync(const GradientSync&) = delete;
    GradientSync& operator=(const GradientSync&) = delete;
    void begin_step();
    at::Tensor finish(const at::Tensor& extras);

    int num_buckets() const;
    int64_t bytes_per_step() const;
    // Seconds spent in finish() (communication not hidden behind backward), per step, summed.
    double exposed_seconds() const { return exposed_s_; }
    int64_t steps() const { return steps_; }
    int buckets_started_in_backward() const { return started_in_backward_; }  // last step's count

    struct Impl;

private:
    std::unique_ptr<Impl> impl_;
    double exposed_s_ = 0;
    int64_t steps_ = 0;
    int started_in_backward_ = 0;
};

// Window ids at stream positions [begin, begin + count): epoch e = position / n is a permutation
// of 0..n-1 seeded by (seed, e), independent of the global generator and of the world size.
class EpochSampler {
public:
    EpochSampler(int64_t n, uint64_t seed) : n_(n), seed_(seed) {}
    at::Tensor positions(int64_t begin, int64_t count);

private:
    int64_t n_;
    uint64_t seed_;
    int64_t epoch_ = -1;
    at::Tensor perm_;
};

// Torch threads for one rank when `local_world_size` ranks share this machine's CPUs (at least 1).
int threads_per_rank(int local_world_size);

}  // namespace vmdm::dist
