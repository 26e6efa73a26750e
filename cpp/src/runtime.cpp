#include "vmdm/runtime.h"

#include <ATen/Parallel.h>
#include <dlfcn.h>
#include <sched.h>

#include <algorithm>
#include <cstdlib>
#include <thread>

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
}  // namespace

int configure_threads(int threads) {
    if (threads <= 0) threads = env_int("VMDM_NUM_THREADS", available_cpus());
    // Debian's LibTorch runs its element-wise kernels on an OpenMP pool and its matmuls through the
    // system BLAS, OpenBLAS, which has its own pthread pool. Both pools busy-wait, so with both sized
    // to the cores they steal each other's CPUs (measured: a training step 3-4x slower). The work
    // here is matmul-bound, so OpenBLAS gets the cores and LibTorch's pool one thread, unless
    // VMDM_TORCH_THREADS / VMDM_BLAS_THREADS say otherwise.
    const int torch_threads = env_int("VMDM_TORCH_THREADS", 1);
    const int blas_threads = env_int("VMDM_BLAS_THREADS", threads);
    if (at::get_num_threads() != torch_threads) at::set_num_threads(torch_threads);
    // OpenBLAS is found at run time (Debian's libblas.so.3 alternative), so look the setter up.
    using SetThreads = void (*)(int);
    if (auto fn = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) fn(blas_threads);
    return threads;
}

}  // namespace vmdm
