// Process-wide runtime settings: thread pools, LibTorch's CPU allocator, and the two facts about the
// process every part reads the same way (its CPUs, integer settings from the environment).
#pragma once
#include <signal.h>

#include <c10/core/Device.h>

#include <cstddef>
#include <string>

namespace vmdm {

// The CPUs this process may run on: its affinity mask (what taskset, cgroups and SLURM grant),
// else every CPU of the machine.
int available_cpus();

// The integer in environment variable `name`; `fallback` when it is unset or empty. Anything else
// that is not a whole number >= min_value ("abc", "2x", "0" for a count) throws std::invalid_argument
// naming the variable, its value and what was expected, so a typo is never silently ignored.
int env_int(const char* name, int fallback, int min_value = 1);
// The same check for a value already read (`name` names where it came from, for the message).
int parse_int_setting(const char* name, const char* text, int min_value = 1);

// The device a --device option names ("cpu", "cuda", "cuda:N"), checked against this process: a
// name LibTorch does not know, CUDA from a CPU-only LibTorch (Debian's), CUDA where no GPU is
// visible, or a GPU index past the last each throw std::invalid_argument saying which and what to do.
c10::Device parse_device(const std::string& text, const std::string& option = "--device");

// Sets up the process for vMDM's work; idempotent, returns the thread count in use.
// - Threads: LibTorch's OpenMP pool gets `threads` threads (0: VMDM_NUM_THREADS if set, else the
//   CPUs this process may run on). The network's products run on oneDNN, on that same pool, so
//   OpenBLAS (used only for small products elsewhere) gets one thread and no second pool competes
//   for the cores. VMDM_TORCH_THREADS / VMDM_BLAS_THREADS override either.
// - Memory: installs the caching CPU allocator below as LibTorch's CPU allocator (unless
//   VMDM_CPU_ALLOCATOR=system). Only LibTorch's allocations go through it; malloc's settings are
//   not touched, so inside Blender the host's own memory behaves as before.
int configure_runtime(int threads = 0);

// LibTorch tensors of 64 KiB and more keep their memory when freed and hand it to the next tensor of
// (about) the same size. glibc's malloc would mmap and munmap the large blocks and trim its heap
// under the smaller ones, and the kernel would zero-fill every page again on first touch: at large
// batches that was half of the CPU time, and a quarter of a tiny model's training step. Idle
// memory is capped (a quarter of RAM, at most 4 GiB); sample() and train() give it back when they end.
struct CpuAllocatorStats {
    std::size_t cached_bytes = 0;   // idle, kept for reuse
    std::size_t in_use_bytes = 0;   // held by live tensors (blocks of 64 KiB and more)
    std::size_t hits = 0, misses = 0;
    std::size_t cache_limit_bytes = 0;  // the cap on cached_bytes
    bool installed = false;
};
// Both byte counts are what the blocks take from the system (data, header and rounding), so the
// cap bounds the idle memory that really stays resident.
CpuAllocatorStats cpu_allocator_stats();
void release_cached_memory();  // frees every idle block (no-op when the allocator is not installed)
// The bytes a tensor of `bytes` takes from the system through the allocator (for tests and stats).
std::size_t cpu_allocator_block_bytes(std::size_t bytes);
// Sets the cap on idle bytes (idle blocks beyond it are freed as they come back); returns the old one.
std::size_t set_cpu_allocator_cache_limit(std::size_t bytes);

// Debian's oneDNN 2.6 (the denoiser's products, and LibTorch's own convolutions) runs its generated
// GEMM kernels with the stack pointer aimed at a heap buffer, so a signal *handler* run on such a
// thread writes its frame into the heap: free() aborts later ("corrupted size vs. prev_size").
// oneDNN issue #4845, fixed in 3.11. It hit `vmdm serve` on SIGTERM, and would hit Python's Ctrl-C
// handler, Blender's or a profiler's. For its scope, DeferHandledSignals blocks on the calling thread
// the asynchronous signals that have a handler, and blocks them for good in the OpenMP workers (they
// only compute): such a signal then runs its handler on another thread, or here when the scope ends.
// Signals at their default action (Ctrl-C of a plain `vmdm` command) are left alone, so they still
// end the process at once. Nests; sample(), train() and the evaluator hold one.
class DeferHandledSignals {
public:
    DeferHandledSignals();
    ~DeferHandledSignals();
    DeferHandledSignals(const DeferHandledSignals&) = delete;
    DeferHandledSignals& operator=(const DeferHandledSignals&) = delete;

private:
    sigset_t saved_;
    bool blocked_ = false;
};

}  // namespace vmdm
