#include "vmdm/runtime.h"

#include <ATen/Parallel.h>
#include <c10/core/CPUAllocator.h>
#include <c10/core/impl/alloc_cpu.h>
#include <c10/util/Exception.h>
#include <torch/cuda.h>
#include <torch/version.h>
#include <dlfcn.h>
#include <omp.h>
#include <pthread.h>
#include <sys/mman.h>
#include <sched.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <string>
#include <unordered_map>
#include <cstdlib>
#include <cstring>
#include <map>
#include <optional>
#include <mutex>
#include <thread>
#include <utility>
#include <vector>

namespace vmdm {

int available_cpus() {
    cpu_set_t set;
    if (sched_getaffinity(0, sizeof(set), &set) == 0) return CPU_COUNT(&set);
    return static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
}

int parse_int_setting(const char* name, const char* text, int min_value) {
    errno = 0;
    char* end = nullptr;
    const long long v = std::strtoll(text, &end, 10);
    if (end == text || *end != '\0' || errno == ERANGE || v < min_value || v > std::numeric_limits<int>::max())
        throw std::invalid_argument(std::string("environment variable ") + name + "='" + text + "': expected a whole number >= " +
                                    std::to_string(min_value) + " (or leave it unset)");
    return static_cast<int>(v);
}

int env_int(const char* name, int fallback, int min_value) {
    const char* v = std::getenv(name);
    return v && *v ? parse_int_setting(name, v, min_value) : fallback;
}

namespace {
// Blocks under 4 MiB start with a header (64 bytes, so the data keeps c10's 64-byte alignment) that
// records their capacity; the deleter finds it from the data pointer. Blocks of 4 MiB and more are
// whole 2 MiB pages with no header (one would push a 4 MiB tensor into a 6 MiB block): they are
// 2 MiB aligned, so the deleter looks only such pointers up in a table of them.
constexpr std::size_t kHeader = 64;
constexpr std::size_t kMinCached = std::size_t{1} << 16;
constexpr std::size_t kHugePage = std::size_t{2} << 20;
constexpr std::size_t kMinHuge = 2 * kHugePage;
std::size_t round_to(std::size_t n, std::size_t granule) { return (n + granule - 1) / granule * granule; }
// The data capacity a cached request of n bytes gets.
std::size_t capacity_for(std::size_t n) {
    const std::size_t c = round_to(n, n < (std::size_t{1} << 20) ? 4096 : (std::size_t{1} << 16));
    return c >= kMinHuge ? round_to(c, kHugePage) : c;
}
bool is_huge(std::size_t capacity) { return capacity >= kMinHuge; }
// What a block of that capacity takes from the system.
std::size_t block_bytes_of(std::size_t capacity) { return is_huge(capacity) ? capacity : capacity + kHeader; }
struct Header {
    std::size_t capacity;  // data bytes
    bool cached;
};

// c10::Allocator changed in LibTorch 2.3: allocate() is no longer const and copy_data() must be
// defined (Debian's 1.13 and PyPI's 2.x are both built against).
#if TORCH_VERSION_MAJOR > 2 || (TORCH_VERSION_MAJOR == 2 && TORCH_VERSION_MINOR >= 3)
#define VMDM_ALLOCATOR_2_3 1
#define VMDM_ALLOCATE_CONST
#else
#define VMDM_ALLOCATE_CONST const
#endif

class CachingCpuAllocator final : public c10::Allocator {
public:
    CachingCpuAllocator() {
        const long pages = sysconf(_SC_PHYS_PAGES), page = sysconf(_SC_PAGESIZE);
        const std::size_t ram = pages > 0 && page > 0 ? static_cast<std::size_t>(pages) * static_cast<std::size_t>(page) : (std::size_t{8} << 30);
        limit_ = std::min(ram / 4, std::size_t{4} << 30);
    }

    c10::DataPtr allocate(std::size_t n) VMDM_ALLOCATE_CONST override {
        void* data = acquire(n);
        return {data, data, &deleter, c10::Device(c10::DeviceType::CPU)};
    }
#ifdef VMDM_ALLOCATOR_2_3
    void copy_data(void* dest, const void* src, std::size_t count) const override { default_copy_data(dest, src, count); }
#endif
    c10::DeleterFnPtr raw_deleter() const override { return &deleter; }

    static CachingCpuAllocator& instance() {
        static auto* a = new CachingCpuAllocator();  // never destroyed: tensors may outlive static destructors
        return *a;
    }

    CpuAllocatorStats stats() const {
        std::lock_guard<std::mutex> lock(mutex_);
        CpuAllocatorStats s;
        s.cached_bytes = cached_;
        s.in_use_bytes = in_use_;
        s.hits = hits_;
        s.misses = misses_;
        s.cache_limit_bytes = limit_;
        return s;
    }

    void release() const {
        std::vector<void*> huge, headed;
        {
            std::lock_guard<std::mutex> lock(mutex_);
            for (auto& [capacity, list] : free_)
                for (void* data : list) {
                    if (is_huge(capacity)) {
                        huge_.erase(data);
                        huge.push_back(data);
                    } else {
                        headed.push_back(header_of(data));
                    }
                }
            free_.clear();
            cached_ = 0;
        }
        for (void* b : huge) std::free(b);
        for (void* b : headed) c10::free_cpu(b);
    }

    std::size_t set_limit(std::size_t bytes) {
        std::lock_guard<std::mutex> lock(mutex_);
        return std::exchange(limit_, bytes);
    }

    static std::size_t block_bytes(std::size_t n) { return n >= kMinCached ? block_bytes_of(capacity_for(n)) : n + kHeader; }

private:
    static Header* header_of(void* data) { return reinterpret_cast<Header*>(static_cast<char*>(data) - kHeader); }

    void* acquire(std::size_t n) const {
        if (n < kMinCached) {
            void* base = c10::alloc_cpu(n + kHeader);
            *reinterpret_cast<Header*>(base) = Header{n, false};
            return static_cast<char*>(base) + kHeader;
        }
        const std::size_t capacity = capacity_for(n);
        {
            std::lock_guard<std::mutex> lock(mutex_);
            // The smallest idle block that fits and wastes at most an eighth.
            auto it = free_.lower_bound(capacity);
            if (it != free_.end() && it->first <= capacity + capacity / 8) {
                void* data = it->second.back();
                const std::size_t bytes = block_bytes_of(it->first);
                it->second.pop_back();
                if (it->second.empty()) free_.erase(it);
                cached_ -= bytes;
                in_use_ += bytes;
                ++hits_;
                return data;
            }
        }
        void* data = nullptr;
        if (is_huge(capacity)) {
            // 2 MiB aligned and marked for transparent huge pages: the first touch then faults once per
            // 2 MiB instead of once per 4 KiB (at batch 1000 the first sampling step touches ~3 GB).
            TORCH_CHECK_WITH(OutOfMemoryError, posix_memalign(&data, kHugePage, capacity) == 0 && data,
                             "vmdm CPU allocator: not enough memory: you tried to allocate ", capacity, " bytes");
            ::madvise(data, capacity, MADV_HUGEPAGE);  // advice only: ignored where THP is off
            std::lock_guard<std::mutex> lock(mutex_);
            huge_.emplace(data, capacity);
        } else {
            void* base = c10::alloc_cpu(capacity + kHeader);  // throws (c10's out-of-memory) before any counting
            *reinterpret_cast<Header*>(base) = Header{capacity, true};
            data = static_cast<char*>(base) + kHeader;
        }
        std::lock_guard<std::mutex> lock(mutex_);
        ++misses_;
        in_use_ += block_bytes_of(capacity);
        return data;
    }

    static void deleter(void* data) {
        if (!data) return;
        auto& self = instance();
        if (reinterpret_cast<std::uintptr_t>(data) % kHugePage == 0) {
            std::unique_lock<std::mutex> lock(self.mutex_);
            auto it = self.huge_.find(data);
            if (it != self.huge_.end()) {
                const std::size_t capacity = it->second;
                self.in_use_ -= capacity;
                if (self.cached_ + capacity <= self.limit_) {
                    self.cached_ += capacity;
                    self.free_[capacity].push_back(data);
                    return;
                }
                self.huge_.erase(it);
                lock.unlock();
                std::free(data);
                return;
            }
        }
        Header* h = header_of(data);  // a block under 4 MiB (its data may happen to be 2 MiB aligned)
        if (h->cached) {
            const std::size_t bytes = block_bytes_of(h->capacity);
            std::lock_guard<std::mutex> lock(self.mutex_);
            self.in_use_ -= bytes;
            if (self.cached_ + bytes <= self.limit_) {
                self.cached_ += bytes;
                self.free_[h->capacity].push_back(data);
                return;
            }
        }
        c10::free_cpu(h);
    }

    mutable std::mutex mutex_;
    mutable std::map<std::size_t, std::vector<void*>> free_;  // capacity -> idle blocks (their data pointers)
    mutable std::unordered_map<void*, std::size_t> huge_;     // data pointer -> capacity of every live or idle 4 MiB+ block
    mutable std::size_t cached_ = 0, in_use_ = 0, hits_ = 0, misses_ = 0;  // cached_, in_use_: block bytes
    std::size_t limit_ = 0;
};

bool allocator_installed = false;
std::once_flag allocator_once;
}  // namespace

int configure_runtime(int threads) {
    if (threads <= 0) threads = env_int("VMDM_NUM_THREADS", available_cpus());
    const int torch_threads = env_int("VMDM_TORCH_THREADS", threads);
    const int blas_threads = env_int("VMDM_BLAS_THREADS", 1);
    if (at::get_num_threads() != torch_threads) at::set_num_threads(torch_threads);
    // OpenBLAS is found at run time (Debian's libblas.so.3 alternative), so look the setter up.
    using SetThreads = void (*)(int);
    if (auto fn = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) fn(blas_threads);
    std::call_once(allocator_once, [] {
        const char* choice = std::getenv("VMDM_CPU_ALLOCATOR");
        if (choice && std::strcmp(choice, "system") == 0) return;
        c10::SetCPUAllocator(&CachingCpuAllocator::instance(), /*priority=*/1);
        allocator_installed = true;
    });
    return threads;
}

CpuAllocatorStats cpu_allocator_stats() {
    auto s = CachingCpuAllocator::instance().stats();
    s.installed = allocator_installed;
    return s;
}

std::size_t cpu_allocator_block_bytes(std::size_t bytes) { return CachingCpuAllocator::block_bytes(bytes); }

std::size_t set_cpu_allocator_cache_limit(std::size_t bytes) { return CachingCpuAllocator::instance().set_limit(bytes); }

c10::Device parse_device(const std::string& text, const std::string& option) {
    const std::string what = option + " " + text;
    std::optional<c10::Device> parsed;
    try {
        parsed.emplace(text);
    } catch (const std::exception&) {
        throw std::invalid_argument(what + ": expected cpu, cuda or cuda:N");
    }
    const c10::Device device = *parsed;
    if (device.is_cpu()) return device;
    if (!device.is_cuda()) throw std::invalid_argument(what + ": vMDM runs on cpu or cuda[:N]");
#ifdef VMDM_TORCH_CUDA
    const int64_t gpus = static_cast<int64_t>(torch::cuda::device_count());
    if (gpus == 0)
        throw std::invalid_argument(what + ": no CUDA GPU is visible to this process (this build's LibTorch has CUDA; check nvidia-smi "
                                           "and CUDA_VISIBLE_DEVICES), or use " + option + " cpu");
    if (device.has_index() && device.index() >= gpus)
        throw std::invalid_argument(what + ": this process sees " + std::to_string(gpus) + " GPU(s), cuda:0 to cuda:" + std::to_string(gpus - 1));
#else
    throw std::invalid_argument(what + ": this build's LibTorch has no CUDA (Debian's is CPU-only; build against PyPI's, README "
                                       "\"CUDA\"), use " + option + " cpu");
#endif
    return device;
}

namespace {
// The signals a process may take at any moment from outside (kill, a terminal, a timer, a child,
// a profiler). Faults (SIGSEGV, SIGFPE, ...) happen where they happen and are not deferrable.
sigset_t handled_async_signals() {
    sigset_t set;
    sigemptyset(&set);
    static constexpr int kAsync[] = {SIGHUP, SIGINT, SIGQUIT, SIGTERM, SIGUSR1, SIGUSR2, SIGALRM, SIGCHLD, SIGCONT,
                                     SIGTSTP, SIGTTIN, SIGTTOU, SIGURG, SIGXCPU, SIGXFSZ, SIGVTALRM, SIGPROF, SIGWINCH, SIGIO, SIGPWR};
    auto add_if_handled = [&](int sig) {
        struct sigaction now {};
        if (::sigaction(sig, nullptr, &now) != 0) return;
        const bool has_handler = (now.sa_flags & SA_SIGINFO) ? now.sa_sigaction != nullptr
                                                             : (now.sa_handler != SIG_DFL && now.sa_handler != SIG_IGN);
        if (has_handler) sigaddset(&set, sig);
    };
    for (int sig : kAsync) add_if_handled(sig);
    for (int sig = SIGRTMIN; sig <= SIGRTMAX; ++sig) add_if_handled(sig);  // glibc keeps its own out of reach
    return set;
}
}  // namespace

DeferHandledSignals::DeferHandledSignals() {
    const sigset_t set = handled_async_signals();
    if (sigisemptyset(&set)) return;
    blocked_ = ::pthread_sigmask(SIG_BLOCK, &set, &saved_) == 0;
    // The OpenMP pool that runs oneDNN's kernels (libdnnl's #pragma omp, this thread's team), then
    // LibTorch's own intra-op pool (OpenMP or its native one, per build): one item per worker, so each
    // blocks them too (this thread's block is undone below). Workers made later by this thread
    // inherit its mask.
    const int team = std::max(omp_get_max_threads(), at::get_num_threads());
#pragma omp parallel num_threads(team)
    ::pthread_sigmask(SIG_BLOCK, &set, nullptr);
    at::parallel_for(0, at::get_num_threads(), 1, [&set](int64_t, int64_t) { ::pthread_sigmask(SIG_BLOCK, &set, nullptr); });
}

DeferHandledSignals::~DeferHandledSignals() {
    if (blocked_) ::pthread_sigmask(SIG_SETMASK, &saved_, nullptr);
}

void release_cached_memory() {
    if (allocator_installed) CachingCpuAllocator::instance().release();
}

}  // namespace vmdm
