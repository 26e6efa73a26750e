// Bindings for cpp/include/vmdm/eval/metrics.h: the evaluation metrics on numpy arrays
// (feature matrices (N, d); joint positions (N, F, J, 3)). Results are plain floats / tuples / dicts.
#include <pybind11/stl.h>

#include <cmath>

#include "idle_memory.h"
#include "numpy_tensor.h"
#include "vmdm/eval/evaluator.h"
#include "vmdm/eval/metrics.h"
#include "vmdm/geometry/rotations.h"

namespace vmdm::py_bind {

void bind_eval(py::module_& m) {
    // std::invalid_argument (bad shapes, too few rows) arrives in Python as ValueError.
    m.def(
        "fid", [](py::object real, py::object gen) { return fid(to_tensor(real, "fid(real)"), to_tensor(gen, "fid(gen)")); },
        release_idle_memory(), py::arg("real"), py::arg("gen"),
        "Frechet distance between Gaussians fitted to two feature sets (N, d) and (M, d) (paper eq. 13).");
    m.def(
        "kid",
        [](py::object real, py::object gen, int64_t subsets, int64_t subset_size, uint64_t seed) {
            auto r = kid(to_tensor(real, "kid(real)"), to_tensor(gen, "kid(gen)"), subsets, subset_size, seed);
            return py::make_tuple(r.mean, r.std);
        },
        release_idle_memory(), py::arg("real"), py::arg("gen"), py::arg("subsets") = 1, py::arg("subset_size") = 0, py::arg("seed") = 0,
        "Kernel Inception Distance: unbiased MMD^2 with k(x, y) = (x.y/d + 1)^3 -> (mean, std over subsets).\n"
        "subsets=1, subset_size=0: one estimate on the full sets.");
    m.def(
        "precision_recall",
        [](py::object real, py::object gen, int64_t k) {
            auto r = precision_recall(to_tensor(real, "precision_recall(real)"), to_tensor(gen, "precision_recall(gen)"), k);
            return py::make_tuple(r.precision, r.recall);
        },
        release_idle_memory(), py::arg("real"), py::arg("gen"), py::arg("k") = 3,
        "Improved precision and recall with k-NN manifolds (Kynkaanniemi et al. 2019) -> (precision, recall).");
    m.def(
        "diversity",
        [](py::object features, int64_t subset_size, uint64_t seed) {
            return diversity(to_tensor(features, "diversity(features)"), subset_size, seed);
        },
        release_idle_memory(), py::arg("features"), py::arg("subset_size") = 200, py::arg("seed") = 0,
        "Mean distance between two random subsets of subset_size rows of one feature set (paper eq. 15).");
    m.def(
        "foot_skating",
        [](py::object positions, double fps, double max_height, double max_vertical_speed, double skate_speed) {
            if (!std::isfinite(fps)) throw py::value_error("foot_skating: fps must be a finite number > 0");
            auto r = foot_skating(nonempty(to_tensor(positions, "foot_skating(positions)"), "foot_skating(positions)", "(N, F, J, 3)"), fps, {max_height, max_vertical_speed, skate_speed});
            py::dict d;
            d["speed"] = r.speed;
            d["ratio"] = r.ratio;
            d["contact_fraction"] = r.contact_fraction;
            return d;
        },
        release_idle_memory(), py::arg("positions"), py::arg("fps"), py::arg("max_height") = 0.05, py::arg("max_vertical_speed") = 0.10,
        py::arg("skate_speed") = 0.50,
        "Foot skating of positions (N, F, J, 3): toes (joints 10, 11) in contact are low AND vertically still;\n"
        "-> {'speed': their mean horizontal speed m/s, 'ratio': share sliding faster than skate_speed,\n"
        "'contact_fraction'}.");
    m.def(
        "stance_drift",
        [](py::object positions, double fps, double max_height, double max_vertical_speed, double min_pelvis_speed) {
            if (!std::isfinite(fps)) throw py::value_error("stance_drift: fps must be a finite number > 0");
            FootContactRule rule;
            rule.max_height = max_height, rule.max_vertical_speed = max_vertical_speed;
            auto r = stance_drift(nonempty(to_tensor(positions, "stance_drift(positions)"), "stance_drift(positions)", "(N, F, J, 3)"),
                                  fps, rule, min_pelvis_speed);
            py::dict d;
            d["forward"] = r.forward;
            d["events"] = r.events;
            return d;
        },
        release_idle_memory(), py::arg("positions"), py::arg("fps"), py::arg("max_height") = 0.05, py::arg("max_vertical_speed") = 0.10,
        py::arg("min_pelvis_speed") = 0.2,
        "Stance drift of positions (N, F, J, 3): over toe contacts (the foot-skating rule), the toe's velocity along\n"
        "the pelvis's direction of travel -> {'forward': m/s (positive: the planted foot slides forward), 'events'}.");
    m.def(
        "mean_acceleration",
        [](py::object positions, double fps) {
            return mean_acceleration(nonempty(to_tensor(positions, "mean_acceleration(positions)"), "mean_acceleration(positions)", "(N, F, J, 3)"), fps);
        },
        release_idle_memory(), py::arg("positions"), py::arg("fps"), "Mean joint acceleration |p[t+1] - 2 p[t] + p[t-1]| fps^2 over (N, F, J, 3), m/s^2.");
    m.def(
        "pelvis_speed",
        [](py::object positions, double fps) {
            if (!std::isfinite(fps)) throw py::value_error("pelvis_speed: fps must be a finite number > 0");
            return to_numpy(pelvis_speed(nonempty(to_tensor(positions, "pelvis_speed(positions)"), "pelvis_speed(positions)", "(N, F, J, 3)"), fps));
        },
        release_idle_memory(), py::arg("positions"), py::arg("fps"), "Mean horizontal pelvis speed of each window (N,), m/s.");
    m.def(
        "low_foot_speed",
        [](py::object positions, double fps, double contact_height) {
            if (!std::isfinite(fps)) throw py::value_error("low_foot_speed: fps must be a finite number > 0");
            auto r = low_foot_speed(nonempty(to_tensor(positions, "low_foot_speed(positions)"), "low_foot_speed(positions)", "(N, F, J, 3)"), fps, contact_height);
            py::dict d;
            d["speed"] = r.speed;
            d["low_fraction"] = r.low_fraction;
            return d;
        },
        release_idle_memory(), py::arg("positions"), py::arg("fps"), py::arg("contact_height") = 0.05,
        "The earlier measure: mean horizontal speed (m/s) of the foot joints 7, 8, 10, 11 in frames where they\n"
        "are low -> {'speed', 'low_fraction'}.");

    // The evaluator of `vmdm eval` as a classifier, to score motions made outside `vmdm eval` (edits,
    // long motions) with the same network.
    py::class_<Evaluator, std::unique_ptr<Evaluator>>(m, "Evaluator")
        .def_static(
            "load", [](const std::string& path) { return Evaluator::load(path); }, release_idle_memory(), py::arg("path"),
            "Loads an evaluator written by `vmdm train-evaluator` (CheckpointError naming the file when it is not one).")
        .def_property_readonly("window", [](const Evaluator& e) { return e.window; })
        .def_property_readonly("fps", [](const Evaluator& e) { return e.fps; })
        .def_property_readonly("heads",
                               [](const Evaluator& e) {
                                   py::dict d;
                                   for (const auto& h : e.heads) d[py::str(h.name())] = h.classes;
                                   return d;
                               })
        .def(
            "classify",
            [](Evaluator& e, py::object positions) {
                auto p = nonempty(to_tensor(positions, "classify(positions)"), "classify(positions)", "(N, W, J, 3)");
                if (p.dim() != 4 || p.size(1) != e.window || p.size(2) != e.num_joints || p.size(3) != 3)
                    throw py::value_error("classify: expected canonical windows (N, " + std::to_string(e.window) + ", " +
                                          std::to_string(e.num_joints) + ", 3) of joint positions, got " + vmdm::detail::shape_string(p.sizes()));
                Evaluator::Output out;
                {
                    py::gil_scoped_release release;
                    out = e.forward(p.to(at::kFloat));
                }
                py::dict d;
                for (size_t h = 0; h < e.heads.size(); ++h) {
                    auto ids = out.logits[h].argmax(1);
                    py::list names;
                    for (int64_t i = 0; i < ids.size(0); ++i) names.append(e.heads[h].classes[ids[i].item<int64_t>()]);
                    d[py::str(e.heads[h].name())] = names;
                }
                return d;
            },
            release_idle_memory(), py::arg("positions"),
            "Joint positions of canonical windows (N, window, J, 3) -> {head name: [predicted class per window]}.");
}

}  // namespace vmdm::py_bind
