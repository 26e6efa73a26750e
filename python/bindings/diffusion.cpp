// Bindings for cpp/include/vmdm/diffusion: loading a model and sampling (GIL released while sampling).
#include <pybind11/functional.h>
#include <pybind11/stl.h>

#include <atomic>
#include <memory>

#include "numpy_tensor.h"
#include "vmdm/diffusion/model.h"
#include "vmdm/diffusion/sampler.h"
#include "vmdm/geometry/ik.h"
#include "vmdm/geometry/skeleton.h"

namespace vmdm::py_bind {

namespace {
py::dict meta_to_dict(const ModelMeta& m) {
    py::dict d;
    d["representation"] = representation_name(m.representation);
    d["objective"] = objective_name(m.objective);
    d["loss_weighting"] = loss_weighting_name(m.weighting);
    d["skeleton"] = m.skeleton;
    d["window"] = m.window;
    d["fps"] = m.fps;
    d["step"] = m.step;
    py::dict vocab;
    for (size_t k = 0; k < m.label_fields.size(); ++k) vocab[py::str(m.label_fields[k])] = m.vocabularies[k];
    d["labels"] = vocab;
    d["net"] = py::str(m.net.to_json().dump());
    return d;
}

// A cancel flag the caller can set from another thread (the Blender modal operator does).
struct CancelToken {
    std::atomic<bool> flag{false};
};
}  // namespace

void bind_diffusion(py::module_& m) {
    py::register_exception<CheckpointError>(m, "CheckpointError", PyExc_ValueError);
    py::class_<CancelToken, std::shared_ptr<CancelToken>>(m, "CancelToken", "Set .cancel() from any thread to stop sampling.")
        .def(py::init<>())
        .def("cancel", [](CancelToken& t) { t.flag = true; })
        .def_property_readonly("cancelled", [](const CancelToken& t) { return t.flag.load(); });
    m.def("read_model_meta", [](const std::string& path) { return meta_to_dict(MotionModel::read_meta(path)); }, py::arg("path"),
          "The meta data of a checkpoint (representation, labels and their vocabularies, ...) without loading weights.");

    py::class_<MotionModel, std::shared_ptr<MotionModel>>(m, "CoreModel")
        .def_static(
            "load",
            [](const std::string& path) {
                std::unique_ptr<MotionModel> model;
                {
                    py::gil_scoped_release release;
                    model = MotionModel::load(path);
                }
                return std::shared_ptr<MotionModel>(std::move(model));
            },
            py::arg("path"))
        .def_property_readonly("meta", [](const MotionModel& self) { return meta_to_dict(self.meta); })
        .def(
            "sample",
            [](MotionModel& self, int64_t num, const std::map<std::string, std::string>& labels, const std::string& sampler,
               int64_t steps, double eta, double guidance, uint64_t seed, double smooth, int64_t frames, int ik_refine,
               const std::function<void(int64_t, int64_t)>& progress, std::shared_ptr<CancelToken> cancel,
               const std::string& precision) {
                SampleConfig c;
                c.num = num;
                c.labels = labels;
                c.sampler = sampler;
                c.steps = steps;
                c.eta = eta;
                c.guidance = guidance;
                c.seed = seed;
                c.smooth_sigma = smooth;
                c.frames = frames;
                c.ik_refine_iterations = ik_refine;
                c.precision = precision_from_name(precision);
                SampleProgress cb;
                if (progress)
                    cb = [&progress](int64_t done, int64_t total) {
                        py::gil_scoped_acquire acquire;
                        progress(done, total);
                    };
                SampleResult r;
                {
                    py::gil_scoped_release release;
                    r = vmdm::sample(self, c, cb, cancel ? &cancel->flag : nullptr);
                }
                py::list out;
                for (const auto& mo : r.motions) {
                    py::dict d;
                    const py::ssize_t F = mo.num_frames, J = mo.num_joints;
                    py::array_t<double> poses({F, J, py::ssize_t(3)}), trans({F, py::ssize_t(3)}), pos({F, J, py::ssize_t(3)});
                    std::copy(mo.poses.begin(), mo.poses.end(), poses.mutable_data());
                    std::copy(mo.trans.begin(), mo.trans.end(), trans.mutable_data());
                    std::copy(mo.positions.begin(), mo.positions.end(), pos.mutable_data());
                    d["poses"] = poses;
                    d["trans"] = trans;
                    d["positions"] = pos;
                    d["fps"] = mo.fps;
                    d["labels"] = mo.labels;
                    out.append(d);
                }
                py::dict result;
                result["motions"] = out;
                result["features"] = to_numpy(r.features);
                result["ik_residual"] = r.ik_residual;
                return result;
            },
            py::arg("num") = 1, py::arg("labels") = std::map<std::string, std::string>{}, py::arg("sampler") = "ddim",
            py::arg("steps") = 50, py::arg("eta") = 0.0, py::arg("guidance") = 1.0, py::arg("seed") = 0, py::arg("smooth") = 1.0,
            py::arg("frames") = 0, py::arg("ik_refine") = 0, py::arg("progress") = nullptr, py::arg("cancel") = nullptr,
            py::arg("precision") = "fp32");
    py::register_exception<SamplingCancelled>(m, "SamplingCancelled", PyExc_RuntimeError);

    m.def(
        "ik",
        [](py::object positions, const std::string& skeleton, int refine) {
            const auto& s = skeleton == "humanml22" ? Skeleton::humanml22() : Skeleton::smpl24();
            auto p = to_tensor(positions, "ik(positions)").to(at::kDouble);
            IKOptions o;
            o.refine_iterations = refine;
            IKResult r;
            {
                py::gil_scoped_release release;
                r = inverse_kinematics(p, s, {}, {}, o);
            }
            py::dict d;
            d["poses"] = to_numpy(r.poses);
            d["trans"] = to_numpy(r.trans);
            d["positions"] = to_numpy(r.positions);
            d["residual"] = r.residual;
            return d;
        },
        py::arg("positions"), py::arg("skeleton") = "smpl24", py::arg("refine") = 0,
        "Joint positions (..., J, 3) -> dict(poses (..., J, 3) axis-angle, trans, positions = FK of the solution, residual).");
}

}  // namespace vmdm::py_bind
