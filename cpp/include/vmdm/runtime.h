// Process-wide runtime settings: thread pools.
#pragma once

namespace vmdm {

// Sets LibTorch's intra-op pool (and OpenBLAS's pool, when OpenBLAS is the loaded BLAS) to `threads`
// threads; 0 means VMDM_NUM_THREADS if set, else the CPUs this process may run on. Debian's LibTorch
// otherwise starts with one thread on these VMs. Idempotent; returns the thread count in use.
int configure_threads(int threads = 0);

}  // namespace vmdm
