// Bindings for cpp/include/vmdm/io: motion files in as dicts of numpy arrays, SMPL motions out as BVH.
// vmdm::MotionFileError -> vmdm._core.MotionFileError (a ValueError); std::invalid_argument -> ValueError.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include <cmath>
#include <filesystem>
#include <optional>

#include "vmdm/io/asf_amc.h"
#include "vmdm/io/bvh.h"

namespace vmdm::py_bind {
namespace py = pybind11;

namespace {

py::array_t<double> vectors_to_numpy(const std::vector<Eigen::Vector3d>& v, std::vector<py::ssize_t> shape) {
    py::array_t<double> out(shape);
    double* d = out.mutable_data();
    for (size_t i = 0; i < v.size(); ++i)
        for (int k = 0; k < 3; ++k) d[3 * i + k] = v[i][k];
    return out;
}

py::dict motion_to_dict(const SourceMotion& m) {
    const py::ssize_t F = m.num_frames, J = m.skeleton.num_joints();
    py::dict d;
    d["names"] = m.skeleton.names;
    d["parents"] = m.skeleton.parents;
    d["offsets"] = vectors_to_numpy(m.skeleton.offsets, {J, 3});
    d["end_sites"] = vectors_to_numpy(m.skeleton.end_sites, {J, 3});
    d["fps"] = m.fps;
    d["num_frames"] = m.num_frames;
    py::array_t<double> rot({F, J, py::ssize_t(3), py::ssize_t(3)});
    double* r = rot.mutable_data();
    for (size_t i = 0; i < m.local_rotations.size(); ++i)
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) r[9 * i + 3 * a + b] = m.local_rotations[i](a, b);  // row-major (..., 3, 3)
    d["local_rotations"] = rot;
    d["root_positions"] = vectors_to_numpy(m.root_positions, {F, 3});
    d["animated_offsets"] = m.animated_offsets.empty() ? py::object(py::none())
                                                       : py::object(vectors_to_numpy(m.animated_offsets, {F, J, 3}));
    d["world_positions"] = vectors_to_numpy(m.world_positions(), {F, J, 3});
    d["source_path"] = m.source_path;
    return d;
}

}  // namespace

void bind_io(py::module_& m) {
    py::register_exception<MotionFileError>(m, "MotionFileError", PyExc_ValueError);

    const char* motion_keys =
        "Returns a dict: names (list), parents (list, -1 for the root), offsets (J, 3) rest offsets in the parent's "
        "axes, end_sites (J, 3) (zero where none), fps, num_frames, local_rotations (F, J, 3, 3) joint -> parent, "
        "root_positions (F, 3), animated_offsets (F, J, 3) or None, world_positions (F, J, 3), source_path. "
        "Metres, Y up; the rest pose has identity joint orientations.";

    m.def(
        "read_bvh",
        [](const std::filesystem::path& path, std::optional<double> length_scale) {
            SourceMotion motion;
            {
                py::gil_scoped_release release;
                motion = read_bvh(path.string(), length_scale);
            }
            return motion_to_dict(motion);
        },
        py::arg("path"), py::arg("length_scale") = py::none(),
        (std::string("Reads a BVH file. length_scale: metres per file unit (0.01 for cm); None detects cm, m or mm "
                     "from the size of the body at frame 0. Raises MotionFileError (a ValueError) naming file and line. ") +
         motion_keys)
            .c_str());

    m.def(
        "read_asf_amc",
        [](const std::filesystem::path& asf, const std::filesystem::path& amc, double fps, std::optional<double> length_scale) {
            SourceMotion motion;
            {
                py::gil_scoped_release release;
                motion = read_asf_amc(asf.string(), amc.string(), fps, length_scale);
            }
            return motion_to_dict(motion);
        },
        py::arg("asf"), py::arg("amc"), py::arg("fps") = 120.0, py::arg("length_scale") = py::none(),
        (std::string("Reads a CMU/Acclaim ASF skeleton and AMC motion. fps: the capture rate (CMU: 120). "
                     "length_scale: metres per file unit; None uses 0.0254 / (:units length). Joints are the root and the "
                     "bones, each at the start of its bone. ") +
         motion_keys)
            .c_str());

    m.def(
        "write_bvh",
        [](const std::filesystem::path& path, py::array_t<double, py::array::c_style | py::array::forcecast> poses,
           py::array_t<double, py::array::c_style | py::array::forcecast> trans, double fps, double units_per_metre) {
            if (poses.ndim() != 3 || poses.shape(1) != 24 || poses.shape(2) != 3)
                throw py::value_error("write_bvh: poses must have shape (F, 24, 3) (SMPL axis-angle)");
            if (trans.ndim() != 2 || trans.shape(1) != 3 || trans.shape(0) != poses.shape(0))
                throw py::value_error("write_bvh: trans must have shape (F, 3) with the F of poses");
            std::vector<double> p(poses.data(), poses.data() + poses.size());
            std::vector<double> t(trans.data(), trans.data() + trans.size());
            for (const auto* v : {&p, &t})
                for (double x : *v)
                    if (!std::isfinite(x)) throw py::value_error("write_bvh: poses and trans must be finite, got NaN or infinity");
            std::string write_error;
            {
                py::gil_scoped_release release;
                try {
                    write_bvh_smpl(path.string(), p, t, fps, units_per_metre);
                } catch (const std::invalid_argument&) {
                    throw;
                } catch (const MotionFileError&) {
                    throw;
                } catch (const std::runtime_error& e) {  // the atomic write failed: unwritable path, a directory, disk full
                    write_error = e.what();
                }
            }
            if (!write_error.empty()) {
                PyErr_SetString(PyExc_OSError, write_error.c_str());
                throw py::error_already_set();
            }
        },
        py::arg("path"), py::arg("poses"), py::arg("trans"), py::arg("fps"), py::arg("units_per_metre") = 100.0,
        "Writes an SMPL-24 motion (poses (F, 24, 3) axis-angle, trans (F, 3) pelvis position in metres) as BVH, "
        "atomically. units_per_metre: 100 writes centimetres (default), 1 metres. Channels: pelvis XYZ position + "
        "ZYX rotation, other joints ZYX rotation; Blender's BVH importer reads it back to the same joint positions.");
}

}  // namespace vmdm::py_bind
