// The six motion representations of the paper (§3.1, App. A.1; SPEC §4).
//
//   jp     J x 3      joint positions
//   rp6jr  (J+1) x 6  6D joint rotations, then the root position zero-padded to 6
//   rpqjr  (J+1) x 4  quaternions (sign-continuous over time), then the root position padded to 4
//   rpajr  (J+1) x 3  axis-angle, then the root position
//   rpejr  (J+1) x 3  Euler XYZ, then the root position
//   rpmjr  (J+1) x 9  row-major 3x3 matrices, then the root position padded to 9
//
// The root-position slot comes last, as in the paper's x_i = [rot_i, pos_i^root].
// encode() does not canonicalise: call canonicalize() first for training windows.
#pragma once
#include <ATen/ATen.h>

#include <string>
#include <vector>

#include "vmdm/diffusion/model_meta.h"  // Representation and its names (torch-free)
#include "vmdm/geometry/rotations.h"
#include "vmdm/geometry/skeleton.h"

namespace vmdm {

// Representation, all_representations(), representation_name() and representation_from_name()
// are declared in vmdm/diffusion/model_meta.h.
bool is_rotation_representation(Representation rep);
// Rotation format of a rotation representation (throws for jp).
RotationFormat representation_rotation_format(Representation rep);
// Per-joint slot width: 3 for jp/rpajr/rpejr, 6, 4, 9.
int64_t representation_slot_width(Representation rep);
// Feature dimension per frame: J*3 for jp, (J+1)*slot for the others.
int64_t feature_dim(Representation rep, int64_t num_joints);

// poses (..., F, J, 3) axis-angle, trans (..., F, 3) -> features (..., F, D).
at::Tensor encode(Representation rep, const at::Tensor& poses, const at::Tensor& trans, const Skeleton& skeleton);

struct Decoded {
    at::Tensor positions;        // (..., F, J, 3)
    at::Tensor trans;            // (..., F, 3) root position
    at::Tensor local_rotations;  // (..., F, J, 3, 3); undefined for jp (positions only: use IK)
    at::Tensor poses;            // (..., F, J, 3) axis-angle; undefined for jp
};

// features (..., F, D) -> Decoded. Rotations are projected back onto SO(3) first (quaternions
// normalised, 6D by Gram-Schmidt, matrices by SVD), then FK gives the positions.
Decoded decode(Representation rep, const at::Tensor& features, const Skeleton& skeleton);

// Rotations and root position of a rotation representation's features without FK:
// features (..., F, D) -> local rotation matrices (..., F, J, 3, 3) and trans (..., F, 3).
// `project_matrices` = false skips the SVD for rpmjr (Gram-Schmidt on its first two rows instead),
// which keeps gradients well behaved for training losses.
std::pair<at::Tensor, at::Tensor> features_to_rotations(Representation rep, const at::Tensor& features,
                                                        int64_t num_joints, bool project_matrices = true);

}  // namespace vmdm
