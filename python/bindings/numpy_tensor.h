// numpy <-> at::Tensor for the bindings: float32/float64 arrays in, the same dtype out.
#pragma once
#include <ATen/ATen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <stdexcept>
#include <string>

namespace vmdm::py_bind {
namespace py = pybind11;

// Copies a numpy array into a tensor. Only float32 and float64 are accepted (ValueError otherwise);
// `name` names the argument in the message. Integer arrays are converted to float64.
inline at::Tensor to_tensor(const py::handle& obj, const std::string& name) {
    py::array arr = py::array::ensure(obj);
    if (!arr) throw py::value_error(name + ": expected a numpy array of float32 or float64");
    auto kind = arr.dtype().kind();
    at::ScalarType type;
    if (arr.dtype().is(py::dtype::of<float>())) type = at::kFloat;
    else if (arr.dtype().is(py::dtype::of<double>())) type = at::kDouble;
    else if (kind == 'i' || kind == 'u') { arr = py::array_t<double>::ensure(arr); type = at::kDouble; }
    else throw py::value_error(name + ": expected float32 or float64, got dtype " + std::string(py::str(arr.dtype())));
    if (type == at::kFloat) arr = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(arr);
    else arr = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(arr);
    std::vector<int64_t> shape(arr.shape(), arr.shape() + arr.ndim());
    return at::from_blob(const_cast<void*>(arr.data()), shape, at::TensorOptions().dtype(type)).clone();
}

// Copies a tensor into a new numpy array of the same dtype and shape.
inline py::array to_numpy(const at::Tensor& t_in) {
    auto t = t_in.detach().to(at::kCPU).contiguous();
    std::vector<py::ssize_t> shape(t.sizes().begin(), t.sizes().end());
    auto copy_out = [&](auto tag) {
        using T = decltype(tag);
        py::array_t<T> out(shape);
        std::memcpy(out.mutable_data(), t.data_ptr<T>(), sizeof(T) * t.numel());
        return py::array(out);
    };
    switch (t.scalar_type()) {
        case at::kFloat: return copy_out(float{});
        case at::kDouble: return copy_out(double{});
        case at::kLong: return copy_out(int64_t{});
        case at::kBool: return copy_out(bool{});
        default: throw std::runtime_error("to_numpy: unsupported dtype");
    }
}

}  // namespace vmdm::py_bind
