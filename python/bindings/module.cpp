// vmdm._core: one module, one binding file per area.
#include <pybind11/pybind11.h>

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
    vmdm::configure_threads();
    m.def("configure_threads", &vmdm::configure_threads, py::arg("threads") = 0,
          "Sets the LibTorch and OpenBLAS thread pools (0: VMDM_NUM_THREADS or all available CPUs).");
    vmdm::py_bind::bind_geometry(m);
    vmdm::py_bind::bind_io(m);
    vmdm::py_bind::bind_npz(m);
    vmdm::py_bind::bind_data(m);
    vmdm::py_bind::bind_diffusion(m);
    vmdm::py_bind::bind_eval(m);
}
