// vmdm._core: one module, one binding file per area.
#include <c10/util/Exception.h>
#include <pybind11/pybind11.h>

#include "vmdm/diffusion/gemm.h"
#include "vmdm/runtime.h"

namespace py = pybind11;

namespace vmdm::py_bind {
void bind_geometry(py::module_& m);
void bind_io(py::module_& m);
void bind_npz(py::module_& m);
void bind_data(py::module_& m);
void bind_diffusion(py::module_& m);
void bind_eval(py::module_& m);
}

PYBIND11_MODULE(_core, m) {
    m.doc() = "vMDM core (C++): skeletons, rotations, forward kinematics, representations, smoothing";
    m.attr("__version__") = "0.1.0";
    vmdm::configure_runtime();
    // A LibTorch error that reaches Python is bad input the bindings did not catch earlier (a shape
    // or size the core did not anticipate): ValueError without the C++ backtrace; MemoryError when
    // an input asked for more memory than there is.
    py::register_local_exception_translator([](std::exception_ptr p) {
        try {
            if (p) std::rethrow_exception(p);
        } catch (const c10::OutOfMemoryError& e) {
            PyErr_SetString(PyExc_MemoryError, e.what_without_backtrace());
        } catch (const c10::Error& e) {
            PyErr_SetString(PyExc_ValueError, (std::string("invalid input: ") + e.what_without_backtrace()).c_str());
        }
    });
    m.def("configure_threads", &vmdm::configure_runtime, py::arg("threads") = 0,
          "Sets the LibTorch and OpenBLAS thread pools (0: VMDM_NUM_THREADS or all available CPUs).");
    m.def(
        "cpu_allocator_stats",
        [] {
            auto s = vmdm::cpu_allocator_stats();
            py::dict d;
            d["installed"] = s.installed;
            d["cached_bytes"] = s.cached_bytes;
            d["in_use_bytes"] = s.in_use_bytes;
            d["hits"] = s.hits;
            d["misses"] = s.misses;
            d["cache_limit_bytes"] = s.cache_limit_bytes;
            return d;
        },
        "The caching CPU allocator's counters (blocks of 64 KiB and more): installed, cached_bytes (idle), in_use_bytes, "
        "hits, misses, cache_limit_bytes. Byte counts are what the blocks take from the system. The bindings that "
        "compute give idle blocks back when they return, so cached_bytes is 0 between calls.");
    m.def("has_fast_bf16", &vmdm::gemm::has_fast_bf16,
          "True when this CPU has native bf16 products (AVX-512-BF16 or AMX), so precision='bf16' is available.");
    m.def("release_cached_memory", &vmdm::release_cached_memory, "Frees the caching CPU allocator's idle blocks.");
    vmdm::py_bind::bind_geometry(m);
    vmdm::py_bind::bind_io(m);
    vmdm::py_bind::bind_npz(m);
    vmdm::py_bind::bind_data(m);
    vmdm::py_bind::bind_diffusion(m);
    vmdm::py_bind::bind_eval(m);
}
