#include "vmdm/geometry/kinematics.h"

#include <stdexcept>

#include "vmdm/geometry/rotations.h"

namespace vmdm {

at::Tensor skeleton_offsets(const Skeleton& skeleton, const at::TensorOptions& options) {
    auto off = skeleton.offsets();
    return at::tensor(off, at::TensorOptions().dtype(at::kDouble)).view({skeleton.num_joints(), 3}).to(options);
}

FKResult forward_kinematics(const at::Tensor& local_rotations, const at::Tensor& trans, const Skeleton& skeleton) {
    const int64_t J = skeleton.num_joints();
    detail::check_rotation_input(local_rotations, {J, 3, 3}, "forward_kinematics(local_rotations)");
    detail::check_rotation_input(trans, {3}, "forward_kinematics(trans)");
    auto batch = local_rotations.sizes().slice(0, local_rotations.dim() - 3);
    if (trans.sizes().slice(0, trans.dim() - 1) != batch)
        throw std::invalid_argument("forward_kinematics: trans must have shape " +
                                    detail::shape_string(batch) + " + (3,), got " + detail::shape_string(trans.sizes()));
    auto R = local_rotations;
    auto t = trans.to(R.scalar_type());
    auto offsets = skeleton_offsets(skeleton, R.options());
    std::vector<at::Tensor> G(J), P(J);
    for (int64_t j = 0; j < J; ++j) {
        auto Rj = R.select(-3, j);
        const int p = skeleton.parents[j];
        if (p < 0) {
            G[j] = Rj;
            P[j] = t;
        } else {
            G[j] = at::matmul(G[p], Rj);
            P[j] = P[p] + at::matmul(G[p], offsets[j]);
        }
    }
    return {at::stack(P, -2), at::stack(G, -3)};
}

FKResult forward_kinematics_axis_angle(const at::Tensor& poses, const at::Tensor& trans, const Skeleton& skeleton) {
    detail::check_rotation_input(poses, {skeleton.num_joints(), 3}, "forward_kinematics(poses)");
    return forward_kinematics(axis_angle_to_matrix(poses), trans, skeleton);
}

at::Tensor rotation_about_y(const at::Tensor& angle) {
    auto c = at::cos(angle), s = at::sin(angle), z = at::zeros_like(angle), o = at::ones_like(angle);
    return at::stack({c, z, s, z, o, z, -s, z, c}, -1).unflatten(-1, {3, 3});
}

at::Tensor facing_angle(const at::Tensor& positions) {
    detail::check_rotation_input(positions, {-1, 3}, "facing_angle");
    if (positions.size(-2) <= kRightShoulder)
        throw std::invalid_argument("facing_angle: needs an SMPL-ordered skeleton with at least 18 joints, got " +
                                    std::to_string(positions.size(-2)));
    auto across = (positions.select(-2, kLeftHip) - positions.select(-2, kRightHip)) +
                  (positions.select(-2, kLeftShoulder) - positions.select(-2, kRightShoulder));
    // forward = across x up = (-across_z, 0, across_x)
    return at::atan2(-across.select(-1, 2), across.select(-1, 0));
}

namespace {
void check_window(const at::Tensor& x, const char* fn) {
    if (x.dim() < 2) throw std::invalid_argument(std::string(fn) + ": expected a window (..., F, ...), got " +
                                                 detail::shape_string(x.sizes()));
}
}  // namespace

CanonicalMotion canonicalize(const at::Tensor& poses, const at::Tensor& trans, const Skeleton& skeleton) {
    detail::check_rotation_input(poses, {skeleton.num_joints(), 3}, "canonicalize(poses)");
    check_window(trans, "canonicalize(trans)");
    auto fk = forward_kinematics_axis_angle(poses, trans, skeleton);
    auto heading = facing_angle(fk.positions.select(-3, 0).detach());  // (...)
    auto turn = rotation_about_y(-heading);                              // (..., 3, 3)
    const int64_t F = poses.size(-3);
    auto turn_f = turn.unsqueeze(-3).expand(fk.global_rotations.select(-3, 0).sizes());  // (..., F, 3, 3)
    auto root = axis_angle_to_matrix(poses.select(-2, 0));
    auto new_root = matrix_to_axis_angle(at::matmul(turn_f, root));
    auto new_poses = at::cat({new_root.unsqueeze(-2), poses.narrow(-2, 1, poses.size(-2) - 1)}, -2);
    auto origin = trans.select(-2, 0).clone();
    origin.select(-1, 1).zero_();
    auto centred = trans - origin.unsqueeze(-2);
    auto new_trans = at::matmul(turn.unsqueeze(-3), centred.unsqueeze(-1)).squeeze(-1);
    std::vector<int64_t> feet(kFootJoints.begin(), kFootJoints.end());
    auto foot_y = fk.positions.index_select(-2, at::tensor(feet, at::kLong).to(trans.device())).select(-1, 1);  // (..., F, 4)
    auto floor = foot_y.flatten(-2).amin(-1, true);                                             // (..., 1)
    auto lift = at::zeros_like(new_trans);
    lift.select(-1, 1).copy_(floor.expand(lift.select(-1, 1).sizes()));
    (void)F;
    return {new_poses, new_trans - lift};
}

at::Tensor canonicalize_positions(const at::Tensor& positions) {
    detail::check_rotation_input(positions, {-1, 3}, "canonicalize_positions");
    check_window(positions.select(-1, 0), "canonicalize_positions");
    auto heading = facing_angle(positions.select(-3, 0));
    auto turn = rotation_about_y(-heading);
    auto origin = positions.select(-3, 0).select(-2, 0).clone();  // pelvis of frame 0
    origin.select(-1, 1).zero_();
    auto p = positions - origin.unsqueeze(-2).unsqueeze(-2);
    p = at::matmul(turn.unsqueeze(-3).unsqueeze(-3), p.unsqueeze(-1)).squeeze(-1);
    std::vector<int64_t> feet(kFootJoints.begin(), kFootJoints.end());
    auto floor = p.index_select(-2, at::tensor(feet, at::kLong).to(p.device())).select(-1, 1).flatten(-2).amin(-1);  // (...)
    auto lift = at::zeros_like(p);
    lift.select(-1, 1).copy_(floor.unsqueeze(-1).unsqueeze(-1).expand(lift.select(-1, 1).sizes()));
    return p - lift;
}

}  // namespace vmdm
