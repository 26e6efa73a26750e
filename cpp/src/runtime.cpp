#include "vmdm/runtime.h"

#include <ATen/Parallel.h>
#include <c10/core/CPUAllocator.h>
#include <c10/core/impl/alloc_cpu.h>
#include <dlfcn.h>
#include <sys/mman.h>
#include <sched.h>
#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <map>
#include <mutex>
#include <thread>
#include <vector>

namespace vmdm {

namespace {
int available_cpus() {
    cpu_set_t set;
    if (sched_getaffinity(0, sizeof(set), &set) == 0) return CPU_COUNT(&set);
    return static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
}

int env_int(const char* name, int fallback) {
    const char* v = std::getenv(name);
    return v && std::atoi(v) > 0 ? std::atoi(v) : fallback;
}

// Every block starts with a header (64 bytes, so the data keeps c10's 64-byte alignment) that
// records its capacity; the data pointer is the tensor's, the deleter finds the header from it.
constexpr std::size_t kHeader = 64;
constexpr std::size_t kMinCached = std::size_t{1} << 16;
std::size_t round_up(std::size_t n) {
    const std::size_t granule = n < (std::size_t{1} << 20) ? 4096 : (std::size_t{1} << 16);
    return (n + granule - 1) / granule * granule;
}
struct Header {
    std::size_t capacity;  // data bytes
    bool cached;
};

class CachingCpuAllocator final : public c10::Allocator {
public:
    CachingCpuAllocator() {
        const long pages = sysconf(_SC_PHYS_PAGES), page = sysconf(_SC_PAGESIZE);
        const std::size_t ram = pages > 0 && page > 0 ? static_cast<std::size_t>(pages) * static_cast<std::size_t>(page) : (std::size_t{8} << 30);
        limit_ = std::min(ram / 4, std::size_t{4} << 30);
    }

    c10::DataPtr allocate(std::size_t n) const override {
        void* data = acquire(n);
        return {data, data, &deleter, c10::Device(c10::DeviceType::CPU)};
    }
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
        return s;
    }

    void release() const {
        std::vector<void*> blocks;
        {
            std::lock_guard<std::mutex> lock(mutex_);
            for (auto& [size, list] : free_)
                for (void* b : list) blocks.push_back(b);
            free_.clear();
            cached_ = 0;
        }
        for (void* b : blocks) c10::free_cpu(b);
    }

private:
    // Blocks of 4 MiB and more are 2 MiB aligned and marked for transparent huge pages: their first
    // touch then faults once per 2 MiB instead of once per 4 KiB (at batch 1000 the first sampling
    // step touches ~3 GB). Others come from c10 (malloc, 64-byte aligned).
    static void* allocate_block(std::size_t bytes) {
        constexpr std::size_t kHuge = std::size_t{2} << 20;
        if (bytes < 2 * kHuge) return c10::alloc_cpu(bytes);
        const std::size_t size = (bytes + kHuge - 1) / kHuge * kHuge;
        void* base = nullptr;
        if (posix_memalign(&base, kHuge, size) != 0 || !base) return c10::alloc_cpu(bytes);  // c10 reports the failure
        ::madvise(base, size, MADV_HUGEPAGE);  // advice only: ignored where THP is off
        return base;
    }

    static Header* header_of(void* data) { return reinterpret_cast<Header*>(static_cast<char*>(data) - kHeader); }

    void* acquire(std::size_t n) const {
        const bool cached = n >= kMinCached;
        const std::size_t capacity = cached ? round_up(n) : n;
        if (cached) {
            std::lock_guard<std::mutex> lock(mutex_);
            // The smallest idle block that fits and wastes at most an eighth.
            auto it = free_.lower_bound(capacity);
            if (it != free_.end() && it->first <= capacity + capacity / 8) {
                void* base = it->second.back();
                it->second.pop_back();
                if (it->second.empty()) free_.erase(it);
                cached_ -= reinterpret_cast<Header*>(base)->capacity;
                in_use_ += reinterpret_cast<Header*>(base)->capacity;
                ++hits_;
                return static_cast<char*>(base) + kHeader;
            }
        }
        void* base = allocate_block(capacity + kHeader);  // throws (c10's out-of-memory) before any counting
        auto* h = reinterpret_cast<Header*>(base);
        h->capacity = capacity;
        h->cached = cached;
        if (cached) {
            std::lock_guard<std::mutex> lock(mutex_);
            ++misses_;
            in_use_ += capacity;
        }
        return static_cast<char*>(base) + kHeader;
    }

    static void deleter(void* data) {
        if (!data) return;
        Header* h = header_of(data);
        if (h->cached) {
            auto& self = instance();
            std::lock_guard<std::mutex> lock(self.mutex_);
            self.in_use_ -= h->capacity;
            if (self.cached_ + h->capacity <= self.limit_) {
                self.cached_ += h->capacity;
                self.free_[h->capacity].push_back(h);
                return;
            }
        }
        c10::free_cpu(h);
    }

    mutable std::mutex mutex_;
    mutable std::map<std::size_t, std::vector<void*>> free_;  // capacity -> idle blocks (their headers)
    mutable std::size_t cached_ = 0, in_use_ = 0, hits_ = 0, misses_ = 0;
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

void release_cached_memory() {
    if (allocator_installed) CachingCpuAllocator::instance().release();
}

}  // namespace vmdm
