// Forward kinematics and window canonicalisation on torch tensors (differentiable, any batch shape).
#pragma once
#include <ATen/ATen.h>

#include "vmdm/geometry/skeleton.h"

namespace vmdm {

struct FKResult {
    at::Tensor positions;         // (..., J, 3) world joint positions
    at::Tensor global_rotations;  // (..., J, 3, 3) joint frame -> world
};

// Local rotation matrices (..., J, 3, 3) + root (pelvis) world position (..., 3) -> FKResult.
// Joint j: G_j = G_parent R_j and p_j = p_parent + G_parent (rest_j - rest_parent); p_root = trans.
FKResult forward_kinematics(const at::Tensor& local_rotations, const at::Tensor& trans, const Skeleton& skeleton);
// The same from SMPL axis-angle poses (..., J, 3).
FKResult forward_kinematics_axis_angle(const at::Tensor& poses, const at::Tensor& trans, const Skeleton& skeleton);

// Rest-pose offsets (J, 3) of a skeleton as a tensor with the given options.
at::Tensor skeleton_offsets(const Skeleton& skeleton, const at::TensorOptions& options);

struct CanonicalMotion {
    at::Tensor poses;  // (..., F, J, 3) axis-angle, root rotation turned about Y
    at::Tensor trans;  // (..., F, 3)
};

// Canonicalises a window (SPEC §3): frame 0 pelvis at x = z = 0, frame 0 facing +Z (turned about Y
// only), floor at y = 0 (the lowest foot joint over the window). Facing is the horizontal direction
// perpendicular to (left_hip - right_hip) + (left_shoulder - right_shoulder). poses (..., F, J, 3),
// trans (..., F, 3); needs an SMPL-ordered skeleton (22 or 24 joints).
CanonicalMotion canonicalize(const at::Tensor& poses, const at::Tensor& trans, const Skeleton& skeleton);
// The same for joint positions alone (..., F, J, 3), e.g. HumanML3D's new_joints; returns positions.
at::Tensor canonicalize_positions(const at::Tensor& positions);
// Heading angle (about +Y, radians) of each frame's facing direction from positions (..., J, 3);
// 0 when facing +Z, pi/2 when facing +X.
at::Tensor facing_angle(const at::Tensor& positions);
// Rotation matrices about +Y by `angle` (...) -> (..., 3, 3).
at::Tensor rotation_about_y(const at::Tensor& angle);

}  // namespace vmdm
