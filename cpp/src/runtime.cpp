#include "vmdm/runtime.h"

#include <ATen/Parallel.h>
#include <dlfcn.h>
#include <sched.h>

#include <cstdlib>
#include <thread>

namespace vmdm {

namespace {
int available_cpus() {
    cpu_set_t set;
    if (sched_getaffinity(0, sizeof(set), &set) == 0) return CPU_COUNT(&set);
    return static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
}
}  // namespace

int configure_threads(int threads) {
    if (threads <= 0) {
        if (const char* env = std::getenv("VMDM_NUM_THREADS")) threads = std::atoi(env);
        if (threads <= 0) threads = available_cpus();
    }
    if (at::get_num_threads() != threads) at::set_num_threads(threads);
    // OpenBLAS is found at run time (Debian's libblas.so.3 alternative), so look the setter up.
    using SetThreads = void (*)(int);
    if (auto fn = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) fn(threads);
    return threads;
}

}  // namespace vmdm
