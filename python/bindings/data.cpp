// Bindings for cpp/include/vmdm/data: retargeting.
#include <pybind11/stl.h>

#include <filesystem>

#include "idle_memory.h"
#include "numpy_tensor.h"
#include "vmdm/data/retarget.h"
#include "vmdm/io/asf_amc.h"
#include "vmdm/io/bvh.h"

namespace vmdm::py_bind {

namespace {
py::array vector_to_numpy(const std::vector<double>& v, std::vector<py::ssize_t> shape) {
    py::array_t<double> out(shape);
    std::copy(v.begin(), v.end(), out.mutable_data());
    return out;
}

py::dict motion_to_dict(const Motion& m) {
    py::dict d;
    const py::ssize_t F = m.num_frames, J = m.num_joints;
    d["poses"] = vector_to_numpy(m.poses, {F, J, 3});
    d["trans"] = vector_to_numpy(m.trans, {F, 3});
    if (!m.positions.empty()) d["positions"] = vector_to_numpy(m.positions, {F, J, 3});
    d["fps"] = m.fps;
    d["labels"] = m.labels;
    d["source"] = m.source;
    return d;
}

py::dict report_to_dict(const RetargetReport& r) {
    py::dict d;
    d["limb_angle_deg"] = r.limb_angle_deg;
    d["mean_angle_deg"] = r.mean_angle_deg;
    d["girdle_angle_deg"] = r.girdle_angle_deg;
    d["max_step_deg"] = r.max_step_deg;
    d["source_max_step_deg"] = r.source_max_step_deg;
    d["max_excess_step_deg"] = r.max_excess_step_deg;
    d["contact_height_error_p95_m"] = r.contact_height_error_p95_m;
    d["contact_fraction"] = r.contact_fraction;
    d["scale"] = r.scale;
    return d;
}
}  // namespace

void bind_data(py::module_& m) {
    m.def("retarget_presets", &preset_names, "Names of the built-in retarget presets.");
    m.def("preset_directory", &preset_directory);
    m.def(
        "retarget_file",
        [](const std::string& path, const std::string& preset_name, const std::string& asf, bool report) {
            auto preset = RetargetPreset::load(preset_name);
            SourceMotion src;
            {
                py::gil_scoped_release release;
                src = asf.empty() ? read_bvh(path) : read_asf_amc(asf, path);
            }
            Motion motion;
            RetargetReport r;
            {
                py::gil_scoped_release release;
                motion = retarget_to_smpl(src, preset);
                if (report) r = evaluate_retarget(src, motion, preset);
            }
            auto d = motion_to_dict(motion);
            if (report) d["report"] = report_to_dict(r);
            return d;
        },
        release_idle_memory(), py::arg("path"), py::arg("preset"), py::arg("asf") = "", py::arg("report") = false,
        "Reads a BVH (or an AMC with its ASF) and retargets it to SMPL-24 with a preset (name or .json path).\n"
        "Returns dict(poses (F,24,3), trans (F,3), positions (F,24,3), fps, labels, source[, report]).");
}

}  // namespace vmdm::py_bind
