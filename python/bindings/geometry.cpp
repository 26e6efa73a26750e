// Bindings for cpp/include/vmdm/geometry: numpy in, numpy out; std::invalid_argument -> ValueError.
#include <pybind11/stl.h>

#include "idle_memory.h"
#include "numpy_tensor.h"
#include "vmdm/geometry/contacts.h"
#include "vmdm/geometry/foot_lock.h"
#include "vmdm/geometry/mirror.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/representations.h"
#include "vmdm/geometry/rotations.h"
#include "vmdm/geometry/skeleton.h"
#include "vmdm/geometry/smoothing.h"

namespace vmdm::py_bind {

namespace {
const Skeleton& skeleton_by_name(const std::string& name) { return Skeleton::by_name(name); }

using Unary = at::Tensor (*)(const at::Tensor&);
void def_conversion(py::module_& m, const char* name, Unary fn, const char* doc) {
    m.def(name, [fn, name](py::object x) { return to_numpy(fn(to_tensor(x, std::string(name) + "(x)"))); }, release_idle_memory(), py::arg("x"),
          doc);
}
}  // namespace

void bind_geometry(py::module_& m) {
    py::class_<Skeleton>(m, "Skeleton", "Joint names, parents and rest joint positions (metres, Y up, facing +Z).")
        .def_readonly("names", &Skeleton::names)
        .def_readonly("parents", &Skeleton::parents)
        .def_property_readonly("rest_joints",
                               [](const Skeleton& s) {
                                   py::array_t<double> out({s.num_joints(), 3});
                                   auto r = out.mutable_unchecked<2>();
                                   for (int i = 0; i < s.num_joints(); ++i)
                                       for (int k = 0; k < 3; ++k) r(i, k) = s.rest_joints[i][k];
                                   return out;
                               })
        .def_property_readonly("num_joints", &Skeleton::num_joints)
        .def("index", &Skeleton::index, py::arg("name"))
        .def("__len__", &Skeleton::num_joints)
        .def("__repr__", [](const Skeleton& s) { return "<vmdm.Skeleton with " + std::to_string(s.num_joints()) + " joints>"; });
    m.def("skeleton", &skeleton_by_name, py::arg("name") = "smpl24", py::return_value_policy::reference,
          "The built-in skeleton 'smpl24' or 'humanml22'.");
    m.attr("FOOT_JOINTS") = py::make_tuple(kFootJoints[0], kFootJoints[1], kFootJoints[2], kFootJoints[3]);

    // Rotation conversions: every pair of the five formats.
    def_conversion(m, "axis_angle_to_matrix", axis_angle_to_matrix, "(..., 3) -> (..., 3, 3)");
    def_conversion(m, "axis_angle_to_quaternion", axis_angle_to_quaternion, "(..., 3) -> (..., 4) wxyz, w >= 0");
    def_conversion(m, "axis_angle_to_rotation_6d", axis_angle_to_rotation_6d, "(..., 3) -> (..., 6)");
    def_conversion(m, "axis_angle_to_euler_xyz", axis_angle_to_euler_xyz, "(..., 3) -> (..., 3)");
    def_conversion(m, "quaternion_to_matrix", quaternion_to_matrix, "(..., 4) -> (..., 3, 3)");
    def_conversion(m, "quaternion_to_axis_angle", quaternion_to_axis_angle, "(..., 4) -> (..., 3)");
    def_conversion(m, "quaternion_to_rotation_6d", quaternion_to_rotation_6d, "(..., 4) -> (..., 6)");
    def_conversion(m, "quaternion_to_euler_xyz", quaternion_to_euler_xyz, "(..., 4) -> (..., 3)");
    def_conversion(m, "rotation_6d_to_matrix", rotation_6d_to_matrix, "(..., 6) -> (..., 3, 3)");
    def_conversion(m, "rotation_6d_to_axis_angle", rotation_6d_to_axis_angle, "(..., 6) -> (..., 3)");
    def_conversion(m, "rotation_6d_to_quaternion", rotation_6d_to_quaternion, "(..., 6) -> (..., 4)");
    def_conversion(m, "rotation_6d_to_euler_xyz", rotation_6d_to_euler_xyz, "(..., 6) -> (..., 3)");
    def_conversion(m, "matrix_to_axis_angle", matrix_to_axis_angle, "(..., 3, 3) -> (..., 3)");
    def_conversion(m, "matrix_to_quaternion", matrix_to_quaternion, "(..., 3, 3) -> (..., 4)");
    def_conversion(m, "matrix_to_rotation_6d", matrix_to_rotation_6d, "(..., 3, 3) -> (..., 6)");
    def_conversion(m, "matrix_to_euler_xyz", matrix_to_euler_xyz, "(..., 3, 3) -> (..., 3)");
    def_conversion(m, "euler_xyz_to_matrix", euler_xyz_to_matrix, "(..., 3) -> (..., 3, 3)");
    def_conversion(m, "euler_xyz_to_axis_angle", euler_xyz_to_axis_angle, "(..., 3) -> (..., 3)");
    def_conversion(m, "euler_xyz_to_quaternion", euler_xyz_to_quaternion, "(..., 3) -> (..., 4)");
    def_conversion(m, "euler_xyz_to_rotation_6d", euler_xyz_to_rotation_6d, "(..., 3) -> (..., 6)");
    def_conversion(m, "quaternion_normalize", quaternion_normalize, "(..., 4) -> (..., 4)");
    def_conversion(m, "matrix_project_to_rotation", matrix_project_to_rotation, "(..., 3, 3) -> (..., 3, 3), SVD");
    m.def("convert_rotation",
          [](py::object x, const std::string& from, const std::string& to) {
              return to_numpy(convert_rotation(to_tensor(x, "convert_rotation(x)"), rotation_format_from_name(from),
                                               rotation_format_from_name(to)));
          },
          release_idle_memory(), py::arg("x"), py::arg("src"), py::arg("dst"),
          "Converts between 'axis_angle', 'quaternion', 'rotation_6d', 'matrix', 'euler_xyz'.");
    m.def("quaternion_continuity",
          [](py::object q, int64_t time_dim) {
              return to_numpy(quaternion_continuity(to_tensor(q, "quaternion_continuity(q)"), time_dim));
          },
          release_idle_memory(), py::arg("q"), py::arg("time_dim") = -2, "Flips signs so consecutive quaternions along time_dim agree.");

    // Forward kinematics.
    m.def("fk",
          [](py::object poses, py::object trans, const std::string& skeleton) {
              auto [p, t] = same_dtype(to_tensor(poses, "fk(poses)"), to_tensor(trans, "fk(trans)"));
              auto r = forward_kinematics_axis_angle(p, t, skeleton_by_name(skeleton));
              return py::make_tuple(to_numpy(r.positions), to_numpy(r.global_rotations));
          },
          release_idle_memory(), py::arg("poses"), py::arg("trans"), py::arg("skeleton") = "smpl24",
          "poses (..., J, 3) axis-angle, trans (..., 3) -> (positions (..., J, 3), global rotations (..., J, 3, 3)).");
    m.def("fk_matrices",
          [](py::object rot, py::object trans, const std::string& skeleton) {
              auto [R, t] = same_dtype(to_tensor(rot, "fk_matrices(rotations)"), to_tensor(trans, "fk_matrices(trans)"));
              auto r = forward_kinematics(R, t, skeleton_by_name(skeleton));
              return py::make_tuple(to_numpy(r.positions), to_numpy(r.global_rotations));
          },
          release_idle_memory(), py::arg("rotations"), py::arg("trans"), py::arg("skeleton") = "smpl24");
    m.def("canonicalize",
          [](py::object poses, py::object trans, const std::string& skeleton) {
              auto [p, t] = same_dtype(to_tensor(poses, "canonicalize(poses)"), to_tensor(trans, "canonicalize(trans)"));
              auto r = canonicalize(p, t, skeleton_by_name(skeleton));
              return py::make_tuple(to_numpy(r.poses), to_numpy(r.trans));
          },
          release_idle_memory(), py::arg("poses"), py::arg("trans"), py::arg("skeleton") = "smpl24",
          "Window (..., F, J, 3), (..., F, 3) -> canonical (poses, trans): frame-0 pelvis at x=z=0 facing +Z, floor at y=0.");
    m.def("canonicalize_positions",
          [](py::object p) {
              auto t = to_tensor(p, "canonicalize_positions(positions)");
              if (t.dim() < 3 || t.size(-3) < 1)
                  throw py::value_error("canonicalize_positions(positions): expected shape (..., F, J, 3) with F >= 1");
              return to_numpy(canonicalize_positions(t));
          },
          release_idle_memory(), py::arg("positions"));

    // Representations.
    m.def("representations", [] {
        std::vector<std::string> names;
        for (auto r : all_representations()) names.push_back(representation_name(r));
        return names;
    });
    m.def("feature_dim",
          [](const std::string& rep, int64_t J) {
              if (J < 1) throw py::value_error("feature_dim: num_joints must be >= 1, got " + std::to_string(J));
              return feature_dim(representation_from_name(rep), J);
          },
          py::arg("rep"), py::arg("num_joints") = 24);
    m.def("encode",
          [](const std::string& rep, py::object poses, py::object trans, const std::string& skeleton) {
              auto [p, t] = same_dtype(to_tensor(poses, "encode(poses)"), to_tensor(trans, "encode(trans)"));
              return to_numpy(encode(representation_from_name(rep), p, t, skeleton_by_name(skeleton)));
          },
          release_idle_memory(), py::arg("rep"), py::arg("poses"), py::arg("trans"), py::arg("skeleton") = "smpl24",
          "poses (..., F, J, 3), trans (..., F, 3) -> features (..., F, D).");
    m.def("decode",
          [](const std::string& rep, py::object features, const std::string& skeleton) {
              auto d = decode(representation_from_name(rep), to_tensor(features, "decode(features)"),
                              skeleton_by_name(skeleton));
              py::dict out;
              out["positions"] = to_numpy(d.positions);
              out["trans"] = to_numpy(d.trans);
              if (d.poses.defined()) {
                  out["poses"] = to_numpy(d.poses);
                  out["local_rotations"] = to_numpy(d.local_rotations);
              }
              return out;
          },
          release_idle_memory(), py::arg("rep"), py::arg("features"), py::arg("skeleton") = "smpl24",
          "features (..., F, D) -> dict(positions, trans[, poses, local_rotations]).");

    // Smoothing.
    m.def("gaussian_smooth",
          [](py::object x, double sigma, int64_t dim) {
              // The kernel has 8 sigma + 1 taps: bound sigma so a typo cannot ask for gigabytes.
              if (!(sigma <= 1e5))
                  throw py::value_error("gaussian_smooth: sigma must be a finite number of frames <= 1e5, got " +
                                        std::to_string(sigma));
              return to_numpy(gaussian_smooth(to_tensor(x, "gaussian_smooth(x)"), sigma, dim));
          },
          release_idle_memory(), py::arg("x"), py::arg("sigma"), py::arg("dim") = -2, "Gaussian filter along frames (dim), sigma in frames.");
    m.def("smoothness",
          [](py::object x, double alpha) { return smoothness(nonempty(to_tensor(x, "smoothness(x)"), "smoothness(x)", "(N, T, M) or (T, M)"), alpha); }, release_idle_memory(), py::arg("x"),
          py::arg("alpha") = 1.0, "Paper eq. 16 on (N, T, M) or (T, M) features.");

    // Foot contacts: the one rule of the data, the metric and the lock (contacts.h).
    m.def("foot_contacts",
          [](py::object positions, double fps, double max_height, double max_vertical_speed) {
              FootContactRule rule;
              rule.max_height = max_height, rule.max_vertical_speed = max_vertical_speed;
              return to_numpy(foot_contacts(to_tensor(positions, "foot_contacts(positions)"), fps, rule));
          },
          release_idle_memory(), py::arg("positions"), py::arg("fps"), py::arg("max_height") = FootContactRule{}.max_height,
          py::arg("max_vertical_speed") = FootContactRule{}.max_vertical_speed,
          "positions (N, F, J, 3) or (F, J, 3) -> contacts (..., F, 4) bool for left/right ankle, left/right toe: low above "
          "the clip's floor and vertically still (the rule of vmdm prepare, the foot-skating metric and foot locking).");

    // Foot locking (foot contact IK) and the root correction before it.
    m.def("foot_lock",
          [](py::object poses, py::object trans, double fps, const std::string& skeleton, double max_height, double max_speed,
             int min_frames, int blend_frames, double max_vertical_speed, py::object contacts) {
              auto [p, t] = same_dtype(to_tensor(poses, "foot_lock(poses)"), to_tensor(trans, "foot_lock(trans)"));
              FootLockOptions o;
              o.contact.max_height = max_height, o.contact.max_vertical_speed = max_vertical_speed;
              o.max_speed = max_speed, o.min_frames = min_frames, o.blend_frames = blend_frames;
              at::Tensor c;
              if (!contacts.is_none()) c = to_tensor(contacts, "foot_lock(contacts)").to(at::kBool);
              const auto& s = skeleton_by_name(skeleton);
              FootLockResult r;
              {
                  py::gil_scoped_release release;
                  r = foot_lock(p, t, s, fps, o, c);
              }
              py::dict d;
              d["poses"] = to_numpy(r.poses);
              d["trans"] = to_numpy(r.trans);
              d["positions"] = to_numpy(r.positions);
              d["contact"] = to_numpy(r.contact);
              d["contacts"] = r.contacts;
              d["clamped_frames"] = r.clamped_frames;
              d["slide_before"] = r.mean_toe_slide_before;
              d["slide_after"] = r.mean_toe_slide_after;
              return d;
          },
          release_idle_memory(), py::arg("poses"), py::arg("trans"), py::arg("fps"), py::arg("skeleton") = "smpl24", py::arg("max_height") = 0.05,
          py::arg("max_speed") = 0.5, py::arg("min_frames") = 3, py::arg("blend_frames") = 4,
          py::arg("max_vertical_speed") = FootContactRule{}.max_vertical_speed, py::arg("contacts") = py::none(),
          "poses (N, F, J, 3) or (F, J, 3), trans (N, F, 3) or (F, 3) -> dict(poses, trans, positions, contact (..., F, 2) bool, "
          "contacts, clamped_frames, slide_before, slide_after (m/s over locked frames)).");
    m.def("root_follow_feet",
          [](py::object poses, py::object trans, double fps, const std::string& skeleton, py::object contacts, py::object weight,
             double max_height, double max_vertical_speed) {
              auto [p, t] = same_dtype(to_tensor(poses, "root_follow_feet(poses)"), to_tensor(trans, "root_follow_feet(trans)"));
              FootContactRule rule;
              rule.max_height = max_height, rule.max_vertical_speed = max_vertical_speed;
              at::Tensor c, w;
              if (!contacts.is_none()) c = to_tensor(contacts, "root_follow_feet(contacts)").to(at::kBool);
              if (!weight.is_none()) w = to_tensor(weight, "root_follow_feet(weight)");
              return to_numpy(root_follow_feet(p, t, skeleton_by_name(skeleton), fps, rule, c, w));
          },
          release_idle_memory(), py::arg("poses"), py::arg("trans"), py::arg("fps"), py::arg("skeleton") = "smpl24", py::arg("contacts") = py::none(),
          py::arg("weight") = py::none(), py::arg("max_height") = FootContactRule{}.max_height,
          py::arg("max_vertical_speed") = FootContactRule{}.max_vertical_speed,
          "The root's horizontal path moved so planted toes stay put (foot_lock.h); returns the new trans.");

    // Left-right mirroring (mirror.h).
    m.def("mirror_positions", [](py::object x, const std::string& skeleton) {
              return to_numpy(mirror_positions(to_tensor(x, "mirror_positions(positions)"), skeleton_by_name(skeleton)));
          }, release_idle_memory(), py::arg("positions"), py::arg("skeleton") = "smpl24", "x -> -x with left and right joints swapped.");
    m.def("mirror_rotations", [](py::object x, const std::string& skeleton) {
              return to_numpy(mirror_rotations(to_tensor(x, "mirror_rotations(poses)"), skeleton_by_name(skeleton)));
          }, release_idle_memory(), py::arg("poses"), py::arg("skeleton") = "smpl24", "Axis-angle (..., J, 3): M R M with M = diag(-1, 1, 1), joints swapped.");
    m.def("mirror_trans", [](py::object x) { return to_numpy(mirror_trans(to_tensor(x, "mirror_trans(trans)"))); }, release_idle_memory(), py::arg("trans"));
    m.def("mirror_contacts", [](py::object x) { return to_numpy(mirror_contacts(to_tensor(x, "mirror_contacts(contacts)"))); },
          release_idle_memory(), py::arg("contacts"), "(..., 4) in left/right ankle, left/right toe order: left and right swapped.");
}

}  // namespace vmdm::py_bind
