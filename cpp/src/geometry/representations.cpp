#include "vmdm/geometry/representations.h"

#include <algorithm>
#include <stdexcept>

#include "vmdm/geometry/kinematics.h"

namespace vmdm {

// all_representations(), representation_name() and representation_from_name(): diffusion/model_meta.cpp.

bool is_rotation_representation(Representation rep) { return rep != Representation::JP; }

RotationFormat representation_rotation_format(Representation rep) {
    switch (rep) {
        case Representation::RP6JR: return RotationFormat::Rotation6D;
        case Representation::RPQJR: return RotationFormat::Quaternion;
        case Representation::RPAJR: return RotationFormat::AxisAngle;
        case Representation::RPEJR: return RotationFormat::EulerXYZ;
        case Representation::RPMJR: return RotationFormat::Matrix;
        case Representation::JP: break;
    }
    throw std::invalid_argument("jp has no rotations");
}

int64_t representation_slot_width(Representation rep) {
    switch (rep) {
        case Representation::JP: return 3;
        case Representation::RP6JR: return 6;
        case Representation::RPQJR: return 4;
        case Representation::RPAJR: return 3;
        case Representation::RPEJR: return 3;
        case Representation::RPMJR: return 9;
    }
    return 0;
}

int64_t feature_dim(Representation rep, int64_t num_joints) {
    return rep == Representation::JP ? num_joints * 3 : (num_joints + 1) * representation_slot_width(rep);
}

at::Tensor encode(Representation rep, const at::Tensor& poses, const at::Tensor& trans, const Skeleton& skeleton) {
    const int64_t J = skeleton.num_joints();
    detail::check_rotation_input(poses, {J, 3}, "encode(poses)");
    if (poses.dim() < 3)
        throw std::invalid_argument("encode: poses must be (..., F, J, 3), got " + detail::shape_string(poses.sizes()));
    detail::check_rotation_input(trans, {3}, "encode(trans)");
    if (trans.sizes().slice(0, trans.dim() - 1) != poses.sizes().slice(0, poses.dim() - 2))
        throw std::invalid_argument("encode: trans must be " +
                                    detail::shape_string(poses.sizes().slice(0, poses.dim() - 2)) +
                                    " + (3,) to match poses " + detail::shape_string(poses.sizes()) + ", got " +
                                    detail::shape_string(trans.sizes()));
    auto t = trans.to(poses.scalar_type());
    if (rep == Representation::JP) return forward_kinematics_axis_angle(poses, t, skeleton).positions.flatten(-2);
    const auto format = representation_rotation_format(rep);
    auto rot = convert_rotation(poses, RotationFormat::AxisAngle, format);  // (..., F, J, k...)
    if (format == RotationFormat::Matrix) rot = rot.flatten(-2);
    if (format == RotationFormat::Quaternion) rot = quaternion_continuity(rot, -3);
    const int64_t k = representation_slot_width(rep);
    auto root = t.unsqueeze(-2);
    if (k > 3) root = at::constant_pad_nd(root, {0, k - 3});
    return at::cat({rot, root}, -2).flatten(-2);
}

std::pair<at::Tensor, at::Tensor> features_to_rotations(Representation rep, const at::Tensor& features,
                                                        int64_t num_joints, bool project_matrices) {
    if (!is_rotation_representation(rep))
        throw std::invalid_argument("features_to_rotations: jp features hold positions, not rotations");
    const int64_t k = representation_slot_width(rep);
    const int64_t D = feature_dim(rep, num_joints);
    detail::check_rotation_input(features, {D}, ("decode(" + representation_name(rep) + " features)").c_str());
    auto slots = features.unflatten(-1, {num_joints + 1, k});
    auto rot = slots.narrow(-2, 0, num_joints);
    auto trans = slots.select(-2, num_joints).narrow(-1, 0, 3);
    at::Tensor R;
    switch (representation_rotation_format(rep)) {
        case RotationFormat::Rotation6D: R = rotation_6d_to_matrix(rot); break;
        case RotationFormat::Quaternion: R = quaternion_to_matrix(rot); break;
        case RotationFormat::AxisAngle: R = axis_angle_to_matrix(rot); break;
        case RotationFormat::EulerXYZ: R = euler_xyz_to_matrix(rot); break;
        case RotationFormat::Matrix:
            R = project_matrices ? matrix_project_to_rotation(rot.unflatten(-1, {3, 3}))
                                 : rotation_6d_to_matrix(rot.narrow(-1, 0, 6));
            break;
    }
    return {R, trans};
}

Decoded decode(Representation rep, const at::Tensor& features, const Skeleton& skeleton) {
    const int64_t J = skeleton.num_joints();
    const int64_t D = feature_dim(rep, J);
    detail::check_rotation_input(features, {D}, ("decode(" + representation_name(rep) + " features)").c_str());
    Decoded out;
    if (rep == Representation::JP) {
        out.positions = features.unflatten(-1, {J, 3});
        out.trans = out.positions.select(-2, 0);
        return out;
    }
    auto [R, trans] = features_to_rotations(rep, features, J, true);
    auto fk = forward_kinematics(R, trans, skeleton);
    out.positions = fk.positions;
    out.trans = trans;
    out.local_rotations = R;
    out.poses = matrix_to_axis_angle(R);
    return out;
}

}  // namespace vmdm
