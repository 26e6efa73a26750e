// Left-right mirroring, for data augmentation (`vmdm train --mirror`): the reflection M = diag(-1,
// 1, 1) of the lateral axis X (SMPL's left joints sit at +X, the body faces +Z) with every left
// joint swapped for its right partner (names "left_*" <-> "right_*"). The labels of a mirrored walk
// stay those of the walk.
//   positions (..., J, 3) and trans (..., 3): x -> -x (positions with joints swapped);
//   local axis-angle rotations (..., J, 3): R -> M R M, i.e. (x, y, z) -> (x, -y, -z), joints swapped;
//   foot contacts (..., 4) in kFootJoints order: left and right swapped.
// Mirroring twice is the identity, exactly.
#pragma once
#include <ATen/ATen.h>

#include <cstdint>
#include <vector>

#include "vmdm/geometry/skeleton.h"

namespace vmdm {

// partner[j]: the joint j becomes (itself for the spine, head and pelvis). Throws when a left joint
// has no right partner.
std::vector<int64_t> mirror_partners(const Skeleton& skeleton);

at::Tensor mirror_positions(const at::Tensor& positions, const Skeleton& skeleton);
at::Tensor mirror_rotations(const at::Tensor& axis_angle, const Skeleton& skeleton);
at::Tensor mirror_trans(const at::Tensor& trans);
at::Tensor mirror_contacts(const at::Tensor& contacts);

}  // namespace vmdm
