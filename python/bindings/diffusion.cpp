// Bindings for cpp/include/vmdm/diffusion: loading a model and sampling (GIL released while sampling).
#include <pybind11/functional.h>
#include <pybind11/stl.h>

#include <atomic>
#include <memory>

#include "idle_memory.h"
#include "numpy_tensor.h"
#include "vmdm/diffusion/control.h"
#include "vmdm/diffusion/model.h"
#include "vmdm/diffusion/sampler.h"
#include "vmdm/geometry/ik.h"
#include "vmdm/geometry/skeleton.h"

namespace vmdm::py_bind {

namespace {
// Motions -> a list of {"poses", "trans", "positions", "fps", "labels"} dicts of numpy arrays.
py::list motions_to_list(const std::vector<Motion>& motions) {
    py::list out;
    for (const auto& mo : motions) {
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
    return out;
}
}  // namespace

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
    d["smooth_sigma"] = m.smooth_sigma;
    d["contact_channels"] = m.contact_channels;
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
            release_idle_memory(), py::arg("path"))
        .def_property_readonly("meta", [](const MotionModel& self) { return meta_to_dict(self.meta); })
        .def(
            "sample",
            [](MotionModel& self, int64_t num, const std::map<std::string, std::string>& labels, const std::string& sampler,
               int64_t steps, double eta, double guidance, uint64_t seed, std::optional<double> smooth, int64_t frames, int ik_refine,
               const std::function<void(int64_t, int64_t)>& progress, std::shared_ptr<CancelToken> cancel,
               const std::string& precision, bool foot_lock, uint64_t first_row, bool root_follow, bool predicted_contacts) {
                SampleConfig c;
                c.first_row = first_row;
                c.root_follow = root_follow;
                c.predicted_contacts = predicted_contacts;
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
                c.foot_lock = foot_lock;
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
                py::dict result;
                result["motions"] = motions_to_list(r.motions);
                result["features"] = to_numpy(r.features);
                result["contacts"] = r.contacts.defined() ? py::object(to_numpy(r.contacts)) : py::object(py::none());
                result["ik_residual"] = r.ik_residual;
                return result;
            },
            release_idle_memory(), py::arg("num") = 1, py::arg("labels") = std::map<std::string, std::string>{}, py::arg("sampler") = "ddim",
            py::arg("steps") = 50, py::arg("eta") = 0.0, py::arg("guidance") = 1.0, py::arg("seed") = 0, py::arg("smooth") = py::none(),
            py::arg("frames") = 0, py::arg("ik_refine") = 0, py::arg("progress") = nullptr, py::arg("cancel") = nullptr,
            py::arg("precision") = "fp32", py::arg("foot_lock") = false, py::arg("first_row") = 0, py::arg("root_follow") = true,
            py::arg("predicted_contacts") = false)
        .def(
            "sample_controlled",
            [](MotionModel& self, int64_t num, const std::map<std::string, std::string>& labels, const std::string& sampler,
               int64_t steps, double eta, double guidance, uint64_t seed, std::optional<double> smooth, const std::string& precision,
               int64_t frames, int64_t overlap, const std::string& schedule, const std::vector<int64_t>& key_frames,
               py::object key_poses, py::object key_trans, py::object path, const std::vector<int64_t>& keep_joints,
               py::object source_poses, py::object source_trans, double source_fps, int64_t resample, bool foot_lock,
               const std::function<void(int64_t, int64_t)>& progress, std::shared_ptr<CancelToken> cancel, uint64_t first_row,
               bool root_follow) {
                ControlConfig c;
                c.sample.first_row = first_row;
                c.sample.root_follow = root_follow;
                c.sample.num = num;
                c.sample.labels = labels;
                c.sample.sampler = sampler;
                c.sample.steps = steps;
                c.sample.eta = eta;
                c.sample.guidance = guidance;
                c.sample.seed = seed;
                c.sample.smooth_sigma = smooth;
                c.sample.precision = precision_from_name(precision);
                c.sample.inpaint_resample = resample;
                c.frames = frames;
                c.overlap = overlap;
                c.foot_lock = foot_lock;
                if (!schedule.empty()) c.schedule = parse_label_schedule(schedule, frames);
                c.key_frames = key_frames;
                if (!key_poses.is_none()) c.key_poses = to_tensor(key_poses, "key_poses").to(at::kDouble);
                if (!key_trans.is_none()) c.key_trans = to_tensor(key_trans, "key_trans").to(at::kDouble);
                if (!path.is_none()) c.path = to_tensor(path, "path", NonFinite::AllowNaN).to(at::kDouble);
                c.keep_joints = keep_joints;
                if (!source_poses.is_none()) {
                    auto p = to_tensor(source_poses, "source poses").to(at::kDouble).contiguous();
                    if (source_trans.is_none()) throw py::value_error("source: trans (F, 3) is required with poses");
                    auto t = to_tensor(source_trans, "source trans").to(at::kDouble).contiguous();
                    if (p.dim() != 3 || p.size(2) != 3 || t.dim() != 2 || t.size(0) != p.size(0) || t.size(1) != 3)
                        throw std::invalid_argument("source: expected poses (F, J, 3) and trans (F, 3)");
                    c.source.num_frames = static_cast<int>(p.size(0));
                    c.source.num_joints = static_cast<int>(p.size(1));
                    c.source.fps = source_fps > 0 ? source_fps : self.meta.fps;  // checked against the model's by the core
                    c.source.poses.assign(p.data_ptr<double>(), p.data_ptr<double>() + p.numel());
                    c.source.trans.assign(t.data_ptr<double>(), t.data_ptr<double>() + t.numel());
                }
                SampleProgress cb;
                if (progress)
                    cb = [&progress](int64_t done, int64_t total) {
                        py::gil_scoped_acquire acquire;
                        progress(done, total);
                    };
                ControlResult r;
                {
                    py::gil_scoped_release release;
                    r = sample_controlled(self, c, cb, cancel ? &cancel->flag : nullptr);
                }
                py::dict result;
                result["motions"] = motions_to_list(r.motions);
                result["window_starts"] = r.window_starts;
                result["seam_frames"] = r.seam_frames;
                return result;
            },
            release_idle_memory(), py::arg("num"), py::arg("labels"), py::arg("sampler"), py::arg("steps"), py::arg("eta"), py::arg("guidance"),
            py::arg("seed"), py::arg("smooth"), py::arg("precision"), py::arg("frames"), py::arg("overlap"), py::arg("schedule"),
            py::arg("key_frames"), py::arg("key_poses"), py::arg("key_trans"), py::arg("path"), py::arg("keep_joints"),
            py::arg("source_poses"), py::arg("source_trans"), py::arg("source_fps") = 0.0, py::arg("resample") = 1, py::arg("foot_lock") = true, py::arg("progress") = nullptr,
            py::arg("cancel") = nullptr, py::arg("first_row") = 0, py::arg("root_follow") = true);
    m.def(
        "parse_label_schedule",
        [](const std::string& text, int64_t frames, double fps) {
            py::list out;
            for (const auto& seg : parse_label_schedule(text, frames, fps)) {
                py::dict labels;
                for (const auto& [field, value] : seg.labels) labels[py::str(field)] = value;
                out.append(py::make_tuple(seg.start_frame, labels));
            }
            return out;
        },
        py::arg("text"), py::arg("frames") = 0, py::arg("fps") = 0.0,
        "A label schedule 'FRAME:field=value[;field=value],...' -> [(frame, {field: value})], as `vmdm sample "
        "--schedule` reads it: strictly increasing frames from 0, each before `frames` when it is > 0. fps > 0: "
        "the times are seconds (the Blender panel's form), rounded to frames at fps. ValueError names the entry.");
    m.def("joints_from_names", &joints_from_names, py::arg("names"),
          "SMPL-24 joint names or groups (legs, upper_body, arms, spine, head), comma-separated -> joint indices.");
    py::register_exception<SamplingCancelled>(m, "SamplingCancelled", PyExc_RuntimeError);

    m.def(
        "ik",
        [](py::object positions, const std::string& skeleton, int refine) {
            const auto& s = Skeleton::by_name(skeleton);
            auto p = nonempty(to_tensor(positions, "ik(positions)"), "ik(positions)", "(..., J, 3)").to(at::kDouble);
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
        release_idle_memory(), py::arg("positions"), py::arg("skeleton") = "smpl24", py::arg("refine") = 0,
        "Joint positions (..., J, 3) -> dict(poses (..., J, 3) axis-angle, trans, positions = FK of the solution, residual).");
}

}  // namespace vmdm::py_bind
