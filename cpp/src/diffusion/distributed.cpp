// Data-parallel training on c10d: see vmdm/diffusion/distributed.h.
#include "vmdm/diffusion/distributed.h"

#include <ATen/core/grad_mode.h>  // at::NoGradGuard (not reached through ATen.h in LibTorch 2.x)
#include <ATen/CPUGeneratorImpl.h>
#include <arpa/inet.h>
#include <netdb.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <thread>

#include "vmdm/hash.h"
#include "vmdm/runtime.h"
#include "vmdm/io/atomic_file.h"

// Gloo (CPU, Debian's LibTorch) and NCCL (CUDA, PyPI's) are independent: a build may have either.
#if defined(VMDM_WITH_GLOO) || defined(VMDM_WITH_NCCL)
#define VMDM_WITH_C10D 1
#include <torch/csrc/distributed/c10d/ProcessGroup.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#include <torch/version.h>
#endif
#ifdef VMDM_WITH_GLOO
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#endif
#ifdef VMDM_WITH_NCCL
#if __has_include(<torch/csrc/distributed/c10d/nccl2/ProcessGroupNCCL.hpp>)  // LibTorch 2.16 moved it
#include <torch/csrc/distributed/c10d/nccl2/ProcessGroupNCCL.hpp>
namespace vmdm_c10d_nccl = c10d::nccl2;
#else
#include <torch/csrc/distributed/c10d/ProcessGroupNCCL.hpp>
namespace vmdm_c10d_nccl = c10d;
#endif
#endif

namespace fs = std::filesystem;

namespace vmdm::dist {

namespace {
const char* env(const char* name) {
    const char* v = std::getenv(name);
    return v && *v ? v : nullptr;
}

// A launcher variable (vmdm::env_int's check: a whole number >= min_value); `required` ones must be set.
int launcher_int(const char* name, int fallback, int min_value, bool required = false) {
    if (required && !env(name)) throw std::invalid_argument(std::string("vmdm train --distributed: ") + name + " is not set");
    return env_int(name, fallback, min_value);
}

// SLURM_NTASKS_PER_NODE may read "2(x3)" (2 tasks on each of 3 nodes): the leading number is the count.
int slurm_tasks_per_node() {
    const char* v = env("SLURM_NTASKS_PER_NODE");
    if (!v) return 1;
    std::string count = v;
    count = count.substr(0, count.find('('));
    return parse_int_setting("SLURM_NTASKS_PER_NODE", count.c_str(), 1);
}

// Ends the process if it is still alive `seconds` after a communication failure, so that no rank
// hangs in teardown (joining Gloo's threads, a destructor waiting on a dead peer).
void arm_exit_watchdog(int seconds) {
    static std::atomic<bool> armed{false};
    if (armed.exchange(true)) return;
    std::thread([seconds] {
        std::this_thread::sleep_for(std::chrono::seconds(seconds));
        std::fprintf(stderr, "vmdm train --distributed: still running %d s after a communication failure; exiting\n", seconds);
        std::fflush(stderr);
        std::_Exit(3);
    }).detach();
}

std::string short_what(const std::exception& e) {
    if (auto* c = dynamic_cast<const c10::Error*>(&e)) return c->what_without_backtrace();
    return e.what();
}
}  // namespace

LaunchEnv LaunchEnv::from_environment() {
    LaunchEnv e;
    if (env("WORLD_SIZE")) {
        e.from_launcher = true;
        e.world_size = launcher_int("WORLD_SIZE", 1, 1);
        e.rank = launcher_int("RANK", 0, 0, e.world_size > 1);
        e.local_rank = launcher_int("LOCAL_RANK", 0, 0);
        e.local_world_size = launcher_int("LOCAL_WORLD_SIZE", 1, 1);
    } else if (env("SLURM_NTASKS")) {  // srun without a torchrun-style wrapper
        e.from_launcher = true;
        e.world_size = launcher_int("SLURM_NTASKS", 1, 1);
        e.rank = launcher_int("SLURM_PROCID", 0, 0, true);
        e.local_rank = launcher_int("SLURM_LOCALID", 0, 0);
        e.local_world_size = slurm_tasks_per_node();
    }
    if (e.world_size < 1) throw std::invalid_argument("vmdm train --distributed: WORLD_SIZE must be >= 1");
    if (e.rank < 0 || e.rank >= e.world_size)
        throw std::invalid_argument("vmdm train --distributed: RANK=" + std::to_string(e.rank) + " is outside 0.." +
                                    std::to_string(e.world_size - 1) + " (WORLD_SIZE=" + std::to_string(e.world_size) + ")");
    if (e.world_size > 1) {
        if (!env("MASTER_ADDR")) throw std::invalid_argument("vmdm train --distributed: MASTER_ADDR (the host of rank 0) is not set");
        if (!env("MASTER_PORT")) throw std::invalid_argument("vmdm train --distributed: MASTER_PORT (a free TCP port on rank 0's host) is not set");
    }
    if (const char* a = env("MASTER_ADDR")) e.master_addr = a;
    e.master_port = launcher_int("MASTER_PORT", 29500, 1);
    if (e.master_port <= 0 || e.master_port > 65535) throw std::invalid_argument("vmdm train --distributed: MASTER_PORT must be 1..65535");
    e.local_world_size = std::max(1, e.local_world_size);
    return e;
}

std::string LaunchEnv::describe() const {
    return "rank " + std::to_string(rank) + " of " + std::to_string(world_size) + " (local rank " + std::to_string(local_rank) +
           "), master " + master_addr + ":" + std::to_string(master_port);
}

bool have_gloo() {
#ifdef VMDM_WITH_GLOO
    return true;
#else
    return false;
#endif
}

bool have_nccl() {
#ifdef VMDM_WITH_NCCL
    return true;
#else
    return false;
#endif
}

int threads_per_rank(int local_world_size) { return std::max(1, available_cpus() / std::max(1, local_world_size)); }

at::Tensor EpochSampler::positions(int64_t begin, int64_t count) {
    std::vector<at::Tensor> parts;
    int64_t p = begin;
    const int64_t end = begin + count;
    while (p < end) {
        const int64_t e = p / n_, off = p % n_, len = std::min(end - p, n_ - off);
        if (e != epoch_) {
            // (seed, epoch) mixed twice: neighbouring seeds and epochs give unrelated orders
            auto gen = at::make_generator<at::CPUGeneratorImpl>(splitmix64(splitmix64(seed_) + static_cast<uint64_t>(e)));
            perm_ = at::randperm(n_, gen, at::TensorOptions().dtype(at::kLong));
            epoch_ = e;
        }
        parts.push_back(perm_.narrow(0, off, len));
        p += len;
    }
    return parts.size() == 1 ? parts[0].clone() : at::cat(parts);
}

#ifdef VMDM_WITH_C10D

// What the collectives are called on: LibTorch 1.x's ProcessGroupGloo is a c10d::ProcessGroup;
// from 2.0 the Gloo and NCCL backends are c10d::Backends (a ProcessGroup dispatches to them).
#if TORCH_VERSION_MAJOR >= 2
using Collectives = c10d::Backend;
#else
using Collectives = c10d::ProcessGroup;
#endif

struct ProcessGroup::Impl {
    LaunchEnv env;
    Options options;
    std::string backend;
    c10::intrusive_ptr<c10d::Store> store;
    c10::intrusive_ptr<Collectives> pg;
    std::atomic<int64_t> step{0};

    [[noreturn]] void fail(const std::string& what, const std::string& cause) {
        arm_exit_watchdog(10);
        const int64_t s = step.load();
        throw DistributedError("rank " + std::to_string(env.rank) + " of " + std::to_string(env.world_size) + " lost the process group during " +
                               what + (s > 0 ? " at step " + std::to_string(s) : std::string()) + ": " + cause +
                               ". Another rank probably died or the network failed, so this job stops; start every rank again with "
                               "--resume to continue from the last checkpoint");
    }
    void wait(const c10::intrusive_ptr<c10d::Work>& work, const std::string& what) {
        try {
            work->wait();
        } catch (const std::exception& e) {
            fail(what, short_what(e));
        }
    }
    template <typename F>
    c10::intrusive_ptr<c10d::Work> start(F&& f, const std::string& what) {
        try {
            return f();
        } catch (const std::exception& e) {
            fail(what, short_what(e));
        }
    }
};

#ifdef VMDM_WITH_GLOO
namespace {
// The address of this host's interface that reaches `host` (a UDP "connect" sends nothing), so Gloo
// listens where the other ranks can reach it: loopback for a local job, the cluster network otherwise.
std::string local_address_towards(const std::string& host, int port) {
    addrinfo hints{};
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_DGRAM;
    addrinfo* res = nullptr;
    if (getaddrinfo(host.c_str(), std::to_string(port).c_str(), &hints, &res) != 0 || !res) return "";
    std::string out;
    for (addrinfo* a = res; a && out.empty(); a = a->ai_next) {
        const int fd = ::socket(a->ai_family, SOCK_DGRAM, 0);
        if (fd < 0) continue;
        sockaddr_storage local{};
        socklen_t len = sizeof(local);
        if (::connect(fd, a->ai_addr, a->ai_addrlen) == 0 && ::getsockname(fd, reinterpret_cast<sockaddr*>(&local), &len) == 0) {
            char buf[INET6_ADDRSTRLEN] = {0};
            const void* src = local.ss_family == AF_INET ? static_cast<const void*>(&reinterpret_cast<sockaddr_in*>(&local)->sin_addr)
                                                         : static_cast<const void*>(&reinterpret_cast<sockaddr_in6*>(&local)->sin6_addr);
            if (inet_ntop(local.ss_family, src, buf, sizeof(buf))) out = buf;
        }
        ::close(fd);
    }
    freeaddrinfo(res);
    return out;
}

std::shared_ptr<gloo::transport::Device> gloo_device(const LaunchEnv& env) {
    if (const char* ifname = std::getenv("GLOO_SOCKET_IFNAME"); ifname && *ifname) {
        std::string name = ifname;
        name = name.substr(0, name.find(','));
        return c10d::ProcessGroupGloo::createDeviceForInterface(name);
    }
    const std::string local = local_address_towards(env.master_addr, env.master_port);
    if (!local.empty()) return c10d::ProcessGroupGloo::createDeviceForHostname(local);
    return c10d::ProcessGroupGloo::createDefaultDevice();
}
}  // namespace
#endif

ProcessGroup::ProcessGroup(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
ProcessGroup::~ProcessGroup() = default;

std::unique_ptr<ProcessGroup> ProcessGroup::create(const LaunchEnv& env, const Options& options, const at::Device& device) {
    auto impl = std::make_unique<Impl>();
    impl->env = env;
    impl->options = options;
    std::string backend = options.backend;
    if (backend == "auto") backend = device.is_cuda() && have_nccl() ? "nccl" : "gloo";
    if (backend != "gloo" && backend != "nccl") throw std::invalid_argument("--dist-backend must be auto, gloo or nccl, got '" + backend + "'");
    if (backend == "nccl" && !have_nccl())
        throw std::invalid_argument("--dist-backend nccl: this build has no NCCL (its LibTorch has no CUDA; Debian's is CPU-only). "
                                    "Build against a CUDA LibTorch (cmake -DTorch_DIR=...) or use gloo");
    if (backend == "nccl" && !device.is_cuda()) throw std::invalid_argument("--dist-backend nccl needs --device cuda");
    if (backend == "gloo" && !have_gloo())
        throw std::invalid_argument(std::string("--dist-backend ") + (options.backend == "auto" ? "auto" : "gloo") +
                                    " chose Gloo, which this build lacks (its LibTorch ships no gloo headers: PyPI's does not): "
                                    "train with --device cuda on NCCL, or build against Debian's LibTorch for CPU ranks");
    impl->backend = backend;
    using NamedSeconds = std::pair<const char*, double>;
    for (const auto& [name, seconds] : {NamedSeconds{"--dist-timeout", options.timeout_s}, NamedSeconds{"the rendezvous timeout", options.rendezvous_timeout_s}})
        if (!(seconds > 0 && seconds <= kMaxTimeoutSeconds))  // also NaN: the millisecond cast below would be undefined
            throw std::invalid_argument(std::string(name) + " must be a number of seconds in (0, 1e6], got " + std::to_string(seconds));
    const auto rdv = std::chrono::milliseconds(static_cast<int64_t>(options.rendezvous_timeout_s * 1000));
    const auto timeout = std::chrono::milliseconds(static_cast<int64_t>(options.timeout_s * 1000));
    c10d::TCPStoreOptions so;
    so.port = static_cast<uint16_t>(env.master_port);
    so.isServer = env.rank == 0;
    so.numWorkers = static_cast<size_t>(env.world_size);
    so.waitWorkers = true;
    so.timeout = rdv;
    const std::string where = env.master_addr + ":" + std::to_string(env.master_port);
    try {
        impl->store = c10::make_intrusive<c10d::TCPStore>(env.master_addr, so);
    } catch (const std::exception& e) {
        throw DistributedError(env.rank == 0 ? "rank 0 could not open the rendezvous store on " + where + " (is the port free?): " + short_what(e)
                                             : "rank " + std::to_string(env.rank) + " could not join the rendezvous store at " + where +
                                                   " within " + std::to_string(static_cast<int>(options.rendezvous_timeout_s)) +
                                                   " s (is rank 0 running, MASTER_ADDR/MASTER_PORT right?): " + short_what(e));
    }
    try {
        if (backend == "gloo") {
#ifdef VMDM_WITH_GLOO
            auto o = c10d::ProcessGroupGloo::Options::create(timeout);
            o->devices.push_back(gloo_device(env));
            impl->pg = c10::make_intrusive<c10d::ProcessGroupGloo>(impl->store, env.rank, env.world_size, o);
#endif
        } else {
#ifdef VMDM_WITH_NCCL
            using NcclGroup = vmdm_c10d_nccl::ProcessGroupNCCL;
            auto o = NcclGroup::Options::create();
            o->timeout = timeout;
            auto nccl = c10::make_intrusive<NcclGroup>(impl->store, env.rank, env.world_size, o);
#if TORCH_VERSION_MAJOR >= 2
            // 2.x makes the communicator when the backend is bound to its GPU (cuda:LOCAL_RANK)
            nccl->setBoundDeviceId(device.has_index() ? device : at::Device(at::kCUDA, static_cast<c10::DeviceIndex>(env.local_rank)));
#endif
            impl->pg = nccl;
#endif
        }
    } catch (const std::exception& e) {
        throw DistributedError("rank " + std::to_string(env.rank) + " could not connect the " + backend + " process group: " + short_what(e));
    }
    return std::unique_ptr<ProcessGroup>(new ProcessGroup(std::move(impl)));
}

int ProcessGroup::rank() const { return impl_->env.rank; }
int ProcessGroup::world_size() const { return impl_->env.world_size; }
const std::string& ProcessGroup::backend() const { return impl_->backend; }
void ProcessGroup::set_step(int64_t step) { impl_->step = step; }

void ProcessGroup::allreduce_sum(at::Tensor& t, const std::string& what) {
    std::vector<at::Tensor> v{t};
    impl_->wait(impl_->start([&] { return impl_->pg->allreduce(v); }, what), what);
}

void ProcessGroup::allreduce_max(at::Tensor& t, const std::string& what) {
    std::vector<at::Tensor> v{t};
    c10d::AllreduceOptions o;
    o.reduceOp = c10d::ReduceOp::MAX;
    impl_->wait(impl_->start([&] { return impl_->pg->allreduce(v, o); }, what), what);
}

void ProcessGroup::broadcast(at::Tensor& t, int root, const std::string& what) {
    std::vector<at::Tensor> v{t};
    c10d::BroadcastOptions o;
    o.rootRank = root;
    impl_->wait(impl_->start([&] { return impl_->pg->broadcast(v, o); }, what), what);
}

void ProcessGroup::barrier(const std::string& what) {
    impl_->wait(impl_->start([&] { return impl_->pg->barrier(); }, what), what);
}

// ---- bucketed gradient all-reduce ----

struct GradientSync::Impl {
    struct Bucket {
        at::Tensor flat;
        std::vector<size_t> params;
        int pending = 0;
        bool started = false;
        c10::intrusive_ptr<c10d::Work> work;
    };
    ProcessGroup* pg = nullptr;
    std::vector<at::Tensor> params;
    std::vector<int> bucket_of;
    std::vector<int64_t> offset_of;
    std::vector<char> got;
    std::vector<Bucket> buckets;
    std::vector<unsigned> hooks;
    size_t next = 0;
    bool overlap = true, in_backward = false;
    int started_in_backward = 0;
    std::mutex mutex;

    at::Tensor slice(size_t i) { return buckets[bucket_of[i]].flat.narrow(0, offset_of[i], params[i].numel()); }

    void start_ready() {  // strictly in bucket order, the same on every rank
        while (next < buckets.size() && buckets[next].pending == 0) {
            auto& b = buckets[next];
            std::vector<at::Tensor> v{b.flat};
            b.work = pg->impl().start([&] { return pg->impl().pg->allreduce(v); }, "the gradient all-reduce");
            b.started = true;
            if (in_backward) ++started_in_backward;
            ++next;
        }
    }

    void on_grad(size_t i, const at::Tensor& g) {
        std::lock_guard<std::mutex> lock(mutex);
        if (!in_backward) return;
        auto& b = buckets[bucket_of[i]];
        if (got[i]) {
            if (b.started) throw std::logic_error("GradientSync: a second gradient for a parameter whose bucket was already sent");
            slice(i).add_(g.reshape({-1}));
            return;
        }
        slice(i).copy_(g.reshape({-1}));
        got[i] = 1;
        --b.pending;
        if (overlap) start_ready();
    }
};

GradientSync::GradientSync(ProcessGroup& pg, std::vector<at::Tensor> params, double bucket_mb, bool overlap) : impl_(std::make_unique<Impl>()) {
    if (!(bucket_mb > 0 && bucket_mb <= kMaxBucketMiB))
        throw std::invalid_argument("--bucket-mb must be a size in MiB in (0, 1024], got " + std::to_string(bucket_mb));
    auto& m = *impl_;
    m.pg = &pg;
    m.overlap = overlap;
    for (auto& p : params)
        if (p.requires_grad()) m.params.push_back(p);
    const size_t P = m.params.size();
    m.bucket_of.assign(P, 0);
    m.offset_of.assign(P, 0);
    m.got.assign(P, 0);
    const int64_t cap = std::max<int64_t>(1, static_cast<int64_t>(bucket_mb * 1024 * 1024));
    // Reverse parameter order: backward produces the last layers' gradients first.
    std::vector<std::vector<size_t>> groups;
    int64_t bytes = cap;
    for (size_t k = P; k-- > 0;) {
        const auto& p = m.params[k];
        const int64_t nb = p.numel() * static_cast<int64_t>(p.element_size());
        const bool same_kind = !groups.empty() && m.params[groups.back().front()].scalar_type() == p.scalar_type() &&
                               m.params[groups.back().front()].device() == p.device();
        if (groups.empty() || bytes + nb > cap || !same_kind) {
            groups.emplace_back();
            bytes = 0;
        }
        groups.back().push_back(k);
        bytes += nb;
    }
    for (auto& g : groups) {
        Impl::Bucket b;
        int64_t n = 0;
        for (size_t k : g) {
            m.bucket_of[k] = static_cast<int>(m.buckets.size());
            m.offset_of[k] = n;
            n += m.params[k].numel();
        }
        b.flat = at::zeros({n}, m.params[g.front()].options().requires_grad(false));
        b.params = g;
        m.buckets.push_back(std::move(b));
    }
    if (overlap) {
        Impl* impl = impl_.get();
        for (size_t k = 0; k < P; ++k) m.hooks.push_back(m.params[k].register_hook([impl, k](const at::Tensor& g) { impl->on_grad(k, g); }));
    }
}

GradientSync::~GradientSync() {
    if (!impl_) return;
    for (size_t k = 0; k < impl_->hooks.size(); ++k) {
        try {
            impl_->params[k].remove_hook(impl_->hooks[k]);
        } catch (...) {
        }
    }
}

int GradientSync::num_buckets() const { return static_cast<int>(impl_->buckets.size()); }

int64_t GradientSync::bytes_per_step() const {
    int64_t n = 0;
    for (const auto& b : impl_->buckets) n += b.flat.numel() * static_cast<int64_t>(b.flat.element_size());
    return n;
}

void GradientSync::begin_step() {
    auto& m = *impl_;
    std::lock_guard<std::mutex> lock(m.mutex);
    std::fill(m.got.begin(), m.got.end(), 0);
    for (auto& b : m.buckets) {
        b.pending = static_cast<int>(b.params.size());
        b.started = false;
        b.work.reset();
    }
    m.next = 0;
    m.started_in_backward = 0;
    m.in_backward = true;
}

at::Tensor GradientSync::finish(const at::Tensor& extras) {
    auto& m = *impl_;
    const auto t0 = std::chrono::steady_clock::now();
    at::NoGradGuard no_grad;
    at::Tensor meta;
    {
        std::lock_guard<std::mutex> lock(m.mutex);
        m.in_backward = false;
        started_in_backward_ = m.started_in_backward;
        // Gradients that did not come through a hook: without overlap all of them, with it those of
        // parameters this rank's batch did not reach (their slices count as zero).
        for (size_t k = 0; k < m.params.size(); ++k) {
            if (m.got[k]) continue;
            auto& b = m.buckets[m.bucket_of[k]];
            const auto& g = m.params[k].grad();
            if (g.defined() && !m.overlap) {
                m.slice(k).copy_(g.reshape({-1}));
                m.got[k] = 1;
            } else {
                m.slice(k).zero_();
            }
            --b.pending;
        }
        m.start_ready();
        // Which parameters have a gradient on any rank, and the caller's values, in one small reduce.
        auto flags = at::tensor(std::vector<float>(m.got.begin(), m.got.end()), at::kFloat);
        meta = at::cat({flags, extras.detach().to(at::kFloat).cpu().flatten()});
        if (m.pg->backend() == "nccl") meta = meta.to(m.params.front().device());
    }
    std::vector<at::Tensor> v{meta};
    auto meta_work = m.pg->impl().start([&] { return m.pg->impl().pg->allreduce(v); }, "the loss all-reduce");
    for (auto& b : m.buckets) m.pg->impl().wait(b.work, "the gradient all-reduce");
    m.pg->impl().wait(meta_work, "the loss all-reduce");
    meta = meta.cpu();
    const double world = m.pg->world_size();
    const float* present = meta.data_ptr<float>();
    for (auto& b : m.buckets) b.flat.div_(world);
    for (size_t k = 0; k < m.params.size(); ++k) {
        if (present[k] <= 0) continue;  // no rank had a gradient: leave none, as one process would
        auto& p = m.params[k];
        auto avg = m.slice(k).view(p.sizes());
        if (p.grad().defined())
            p.mutable_grad().copy_(avg);
        else
            p.mutable_grad() = avg.clone();
    }
    const int64_t P = static_cast<int64_t>(m.params.size());
    auto out = meta.narrow(0, P, meta.size(0) - P) / world;
    exposed_s_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    ++steps_;
    return out;
}

std::unique_ptr<SharedFile> share_file_from_rank0(ProcessGroup& pg, const std::string& path) {
    auto out = std::make_unique<SharedFile>();
    auto size = at::full({1}, int64_t{-1}, at::kLong);
    if (pg.rank() == 0 && fs::exists(path)) size[0] = static_cast<int64_t>(fs::file_size(path));
    pg.broadcast(size, 0, "sharing the checkpoint size");
    const int64_t n = size[0].item<int64_t>();
    if (n < 0) return out;
    auto bytes = at::empty({std::max<int64_t>(n, 1)}, at::kByte);
    if (pg.rank() == 0) {
        std::ifstream in(path, std::ios::binary);
        in.read(reinterpret_cast<char*>(bytes.data_ptr<uint8_t>()), n);
        if (!in) throw std::runtime_error("cannot read " + path);
    }
    pg.broadcast(bytes, 0, "sharing the checkpoint");
    if (pg.rank() == 0) {
        out->path = path;
        return out;
    }
    out->folder = std::make_unique<TempFolder>("vmdm-resume");  // not a predictable name in the shared /tmp
    out->path = out->folder->file("checkpoint.pt");
    AtomicFile copy(out->path);
    copy.write(reinterpret_cast<const char*>(bytes.data_ptr<uint8_t>()), static_cast<std::size_t>(n));
    copy.commit();
    return out;
}

void broadcast_parameters(ProcessGroup& pg, const std::vector<at::Tensor>& params) {
    at::NoGradGuard no_grad;
    std::vector<at::Tensor> flat;
    for (const auto& p : params) flat.push_back(p.detach().reshape({-1}).to(at::kFloat));
    if (flat.empty()) return;
    auto all = at::cat(flat);
    if (pg.backend() != "nccl") all = all.cpu();
    pg.broadcast(all, 0, "sharing rank 0's weights");
    int64_t off = 0;
    for (const auto& p : params) {
        auto v = p.detach();
        v.copy_(all.narrow(0, off, p.numel()).view(p.sizes()));
        off += p.numel();
    }
}

void check_same_everywhere(ProcessGroup& pg, const Fingerprints& items) {
    // Each hash v and -v in one max-reduce: an item is the same everywhere when max(v) = v = min(v).
    const int64_t n = static_cast<int64_t>(items.size());
    std::vector<int64_t> values(2 * items.size());
    for (int64_t i = 0; i < n; ++i) {
        const int64_t v = static_cast<int64_t>(items[i].second & 0x3fffffffffffffffULL);
        values[i] = v;
        values[n + i] = -v;
    }
    auto t = at::tensor(values, at::kLong);
    pg.allreduce_max(t, "comparing settings");
    const int64_t* r = t.data_ptr<int64_t>();
    std::string differ;
    for (int64_t i = 0; i < n; ++i)
        if (r[i] != values[i] || -r[n + i] != values[i]) differ += (differ.empty() ? "" : ", ") + items[i].first;
    if (!differ.empty())
        throw DistributedError("rank " + std::to_string(pg.rank()) + ": the ranks were started with different " + differ +
                               "; start every rank with the same arguments and data");
}

#else  // neither Gloo nor NCCL at build time

struct ProcessGroup::Impl {};
ProcessGroup::ProcessGroup(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
ProcessGroup::~ProcessGroup() = default;
std::unique_ptr<ProcessGroup> ProcessGroup::create(const LaunchEnv&, const Options&, const at::Device&) {
    throw std::invalid_argument("this vmdm was built without c10d's Gloo (libgloo-dev was missing at build time): "
                                "run scripts/install_deps.sh and rebuild to use more than one process");
}
int ProcessGroup::rank() const { return 0; }
int ProcessGroup::world_size() const { return 1; }
const std::string& ProcessGroup::backend() const {
    static const std::string none = "none";
    return none;
}
void ProcessGroup::set_step(int64_t) {}
void ProcessGroup::allreduce_sum(at::Tensor&, const std::string&) {}
void ProcessGroup::allreduce_max(at::Tensor&, const std::string&) {}
void ProcessGroup::broadcast(at::Tensor&, int, const std::string&) {}
void ProcessGroup::barrier(const std::string&) {}
struct GradientSync::Impl {};
GradientSync::GradientSync(ProcessGroup&, std::vector<at::Tensor>, double, bool) { throw std::logic_error("no process group"); }
GradientSync::~GradientSync() = default;
int GradientSync::num_buckets() const { return 0; }
int64_t GradientSync::bytes_per_step() const { return 0; }
void GradientSync::begin_step() {}
at::Tensor GradientSync::finish(const at::Tensor& extras) { return extras; }
std::unique_ptr<SharedFile> share_file_from_rank0(ProcessGroup&, const std::string& path) {
    auto out = std::make_unique<SharedFile>();
    if (fs::exists(path)) out->path = path;
    return out;
}
void broadcast_parameters(ProcessGroup&, const std::vector<at::Tensor>&) {}
void check_same_everywhere(ProcessGroup&, const Fingerprints&) {}

#endif

}  // namespace vmdm::dist
