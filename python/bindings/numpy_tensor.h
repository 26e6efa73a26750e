// numpy <-> at::Tensor for the bindings: float32/float64 arrays in, the same dtype out.
#pragma once
#include <ATen/ATen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace vmdm::py_bind {
namespace py = pybind11;

// What to_tensor accepts besides finite numbers.
enum class NonFinite { Reject, AllowNaN, Allow };

// Copies a numpy array (or anything numpy can turn into a numeric array: lists, scalars) into a
// C-contiguous tensor, so non-contiguous views, Fortran order and byte-swapped arrays are copied
// correctly. float32 stays float32, float64 stays float64, integer arrays become float64.
// Everything else is refused with an error that names the argument (`name`) and the expected form:
// TypeError for what is not a numeric array (None, str, object, ragged lists), ValueError for other
// dtypes (bool, complex, float16, ...) and, unless `nonfinite` allows them, NaN or infinite values.
inline at::Tensor to_tensor(const py::handle& obj, const std::string& name, NonFinite nonfinite = NonFinite::Reject) {
    const std::string expected = "expected a numpy array of float32 or float64";
    const std::string got_type = std::string(py::str(py::type::handle_of(obj).attr("__name__")));
    if (obj.is_none()) throw py::type_error(name + ": " + expected + ", got None");
    if (py::isinstance<py::str>(obj) || py::isinstance<py::bytes>(obj))
        throw py::type_error(name + ": " + expected + ", got " + got_type);
    py::array arr = py::array::ensure(obj);
    if (!arr) {
        PyErr_Clear();
        throw py::type_error(name + ": " + expected + ", got " + got_type + " (not convertible to a numeric array)");
    }
    const char kind = arr.dtype().kind();
    at::ScalarType type;
    if (kind == 'O' || kind == 'U' || kind == 'S' || kind == 'V')
        throw py::type_error(name + ": " + expected + ", got " + got_type + " of dtype " + std::string(py::str(arr.dtype())));
    if (kind == 'f' && arr.dtype().itemsize() == 4) type = at::kFloat;
    else if (kind == 'f' && arr.dtype().itemsize() == 8) type = at::kDouble;
    else if (kind == 'i' || kind == 'u') type = at::kDouble;
    else throw py::value_error(name + ": " + expected + ", got dtype " + std::string(py::str(arr.dtype())));
    // forcecast also converts non-native byte order; c_style copies non-contiguous views.
    if (type == at::kFloat) arr = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(arr);
    else arr = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(arr);
    if (!arr) throw py::value_error(name + ": " + expected + " (conversion failed)");
    std::vector<int64_t> shape(arr.shape(), arr.shape() + arr.ndim());
    auto t = at::from_blob(const_cast<void*>(arr.data()), shape, at::TensorOptions().dtype(type)).clone();
    if (nonfinite != NonFinite::Allow && t.numel() > 0) {
        const bool bad = nonfinite == NonFinite::Reject ? !at::isfinite(t).all().item<bool>()
                                                        : at::isinf(t).any().item<bool>();
        if (bad)
            throw py::value_error(name + ": expected finite values, got " +
                                  (nonfinite == NonFinite::Reject ? "NaN or infinity" : "infinity (NaN marks free entries)"));
    }
    return t;
}

// Refuses an empty array where a statistic of it would be NaN: `form` says the expected shape.
inline const at::Tensor& nonempty(const at::Tensor& t, const std::string& name, const std::string& form) {
    if (t.numel() == 0) throw py::value_error(name + ": expected a non-empty array of shape " + form);
    return t;
}

// Two arrays that the core combines (poses and trans, ...) in one dtype: float64 where they differ.
inline std::pair<at::Tensor, at::Tensor> same_dtype(at::Tensor a, at::Tensor b) {
    if (a.scalar_type() != b.scalar_type()) {
        a = a.to(at::kDouble);
        b = b.to(at::kDouble);
    }
    return {a, b};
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
