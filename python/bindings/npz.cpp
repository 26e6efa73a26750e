// Bindings for the C++ .npz reader/writer: read_npz, write_npz, list_npz (numpy arrays in and out).
// numpy has its own np.load/np.savez; these exist so Python can check what the C++ side reads and
// writes (the tests do), and read vMDM files where numpy's reader is not at hand.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include "vmdm/io/npz.h"

namespace py = pybind11;

namespace vmdm::py_bind {
namespace {


py::array to_numpy_array(const NpyArray& a) {
    py::module_ np = py::module_::import("numpy");
    py::tuple shape(a.shape.size());
    for (size_t i = 0; i < a.shape.size(); ++i) shape[i] = a.shape[i];
    if (a.dtype == DType::Unicode) {
        py::list items;
        for (const auto& s : a.strings) items.append(py::str(s));
        return np.attr("array")(items, py::arg("dtype") = "U").attr("reshape")(shape);
    }
    std::vector<py::ssize_t> dims(a.shape.begin(), a.shape.end());
    return py::array(py::dtype(numeric_descr(a.dtype)), dims, a.bytes.data());  // copies
}

NpyArray from_numpy_array(const py::handle& value, const std::string& name) {
    py::module_ np = py::module_::import("numpy");
    py::array arr = np.attr("asarray")(value);
    std::vector<int64_t> shape(arr.shape(), arr.shape() + arr.ndim());
    char kind = arr.dtype().kind();
    if (kind == 'U') {
        std::vector<std::string> items;
        for (auto item : arr.attr("ravel")().attr("tolist")()) items.push_back(item.cast<std::string>());
        return NpyArray::from_strings(shape, std::move(items));
    }
    DType t;
    const auto size = arr.dtype().itemsize();
    if (kind == 'b') t = DType::Bool;
    else if (kind == 'u' && size == 1) t = DType::UInt8;
    else if (kind == 'u' && size == 2) t = DType::UInt16;
    else if (kind == 'u' && size == 4) t = DType::UInt32;
    else if (kind == 'u' && size == 8) t = DType::UInt64;
    else if (kind == 'i' && size == 1) t = DType::Int8;
    else if (kind == 'i' && size == 2) t = DType::Int16;
    else if (kind == 'i' && size == 4) t = DType::Int32;
    else if (kind == 'i' && size == 8) t = DType::Int64;
    else if (kind == 'f' && size == 4) t = DType::Float32;
    else if (kind == 'f' && size == 8) t = DType::Float64;
    else
        throw py::type_error("write_npz: entry '" + name + "' has dtype " + std::string(py::str(arr.dtype())) +
                             "; supported: bool, (u)int8-64, float32, float64, str");
    // C order, little-endian, as the .npy writer expects
    py::array c = np.attr("ascontiguousarray")(arr, py::arg("dtype") = numeric_descr(t));
    NpyArray out = NpyArray::empty(t, shape);
    if (!out.bytes.empty()) std::memcpy(out.bytes.data(), c.data(), out.bytes.size());
    return out;
}

}  // namespace

void bind_npz(py::module_& m) {
    m.def(
        "read_npz",
        [](const std::string& path, const std::vector<std::string>& keys) {
            NpzFile f;
            {
                py::gil_scoped_release release;
                f = read_npz(path, keys);
            }
            py::dict out;
            for (const auto& name : f.names()) out[py::str(name)] = to_numpy_array(f.at(name));
            return out;
        },
        py::arg("path"), py::arg("keys") = std::vector<std::string>{},
        "Reads an .npz (stored or deflated, as numpy writes) with vMDM's C++ reader -> dict of numpy arrays. "
        "Entries it cannot read (object arrays, ...) are left out; list_npz says why.");
    m.def(
        "write_npz",
        [](const std::string& path, const py::dict& arrays, bool compress) {
            NpzFile f(path);
            for (auto item : arrays) {
                if (!py::isinstance<py::str>(item.first))
                    throw py::type_error("write_npz: entry names must be str, got " +
                                         std::string(py::str(py::type::handle_of(item.first).attr("__name__"))));
                std::string name = item.first.cast<std::string>();
                f.set(name, from_numpy_array(item.second, name));
            }
            py::gil_scoped_release release;
            write_npz(path, f, NpzWriteOptions{compress});
        },
        py::arg("path"), py::arg("arrays"), py::arg("compress") = false,
        "Writes a dict of arrays as .npz with vMDM's C++ writer (atomic; stored, or deflated with compress=True).");
    m.def(
        "list_npz",
        [](const std::string& path) {
            py::list out;
            for (const auto& e : list_npz(path)) {
                py::dict d;
                d["name"] = e.name;
                d["descr"] = e.descr;
                d["shape"] = py::tuple(py::cast(e.shape));
                d["compressed"] = e.compressed;
                d["compressed_size"] = e.compressed_size;
                d["uncompressed_size"] = e.uncompressed_size;
                d["unreadable"] = e.unreadable;
                out.append(d);
            }
            return out;
        },
        py::arg("path"), "Entries of an .npz without loading them: name, descr, shape, sizes, unreadable reason.");
    py::register_exception<NpzError>(m, "NpzError", PyExc_ValueError);
}

}  // namespace vmdm::py_bind
