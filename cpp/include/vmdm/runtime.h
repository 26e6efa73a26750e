// Process-wide runtime settings: thread pools and LibTorch's CPU allocator.
#pragma once
#include <cstddef>

namespace vmdm {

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
    bool installed = false;
};
CpuAllocatorStats cpu_allocator_stats();
void release_cached_memory();  // frees every idle block (no-op when the allocator is not installed)

}  // namespace vmdm
