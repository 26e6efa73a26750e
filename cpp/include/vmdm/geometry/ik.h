// Inverse kinematics: joint positions -> SMPL local rotations + root translation (batched, torch).
//
// Closed form, joint by joint from the root: a joint with several children with targets gets the
// rotation that best maps its rest child directions onto the target directions (Wahba/Kabsch,
// SVD); a joint with one such child gets the smallest rotation that swings its reference frame's
// child direction onto the target. The reference frame (which fixes the twist about the bone) is
// the orientation hint when one is given (retargeting passes the source joint's orientation), else
// the parent's frame, i.e. no twist relative to the parent: continuous over time (for the SMPL
// elbows and knees the parent's frame half-bent, so the swing's singularity lies at a
// hyper-extension).
// Joints without a child target (leaves) take the hint, or the parent's frame.
// Bone lengths of the targets need not match the skeleton's: directions are fitted, positions then
// follow the skeleton; `residual` reports the mean joint distance that remains.
#pragma once
#include <ATen/ATen.h>

#include <vector>

#include "vmdm/geometry/skeleton.h"

namespace vmdm {

struct IKOptions {
    int refine_iterations = 0;  // gradient steps through FK after the closed form (0 = none)
    // Without hints, treat the axis before the joints as time (positions (..., F, J, 3)) and keep each
    // single-child bone's twist continuous: frame by frame, the twist about the bone is set closest
    // to the previous frame's, decaying towards the swing-from-parent twist by `twist_return` per
    // frame (so it cannot drift). Positions are unaffected; it only removes twist flips.
    bool temporal_twist = true;
    double twist_return = 0.1;
    double refine_lr = 1e-2;
};

struct IKResult {
    at::Tensor local_rotations;  // (..., J, 3, 3)
    at::Tensor poses;            // (..., J, 3) axis-angle
    at::Tensor trans;            // (..., 3) = target root position
    at::Tensor positions;        // (..., J, 3) FK of the solution
    double residual = 0;         // mean |FK - target| over joints with targets, metres
};

// positions (..., J, 3) targets; has_target[j] = false marks joints whose position is unknown
// (empty = all known; the root must be known); hints (..., J, 3, 3) global orientations or undefined.
IKResult inverse_kinematics(const at::Tensor& positions, const Skeleton& skeleton,
                            const std::vector<bool>& has_target = {}, const at::Tensor& hints = {},
                            const IKOptions& options = {});

// Smallest rotation taking unit vectors a onto b, (..., 3) x (..., 3) -> (..., 3, 3); antiparallel
// inputs turn by pi about an axis perpendicular to a.
at::Tensor rotation_between(const at::Tensor& a, const at::Tensor& b);
// Rotation R minimising sum_k w_k |R u_k - v_k|^2: u, v (..., K, 3), weights (K) or undefined.
at::Tensor kabsch_rotation(const at::Tensor& u, const at::Tensor& v, const at::Tensor& weights = {});

}  // namespace vmdm
