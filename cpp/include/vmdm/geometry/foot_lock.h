// Foot locking ("foot contact IK"): the animation-tool clean-up for sliding feet.
//
// Per motion and foot (left: hip 1, knee 4, ankle 7, toe 10; right: 2, 5, 8, 11) it finds contact
// segments, frames where the toe is in contact by the project's one rule (geometry/contacts.h: low
// and vertically still, as the foot-skating metric counts it; or the contacts a model predicted,
// when given) and slower horizontally than max_speed (faster slides would need leg changes beyond
// a clean-up), at least min_frames long. Inside a segment the toe's
// horizontal position is pinned to the segment's weighted mean position (stiller frames weigh
// more), keeping its height; over blend_frames before and after the segment the pin fades out
// (smoothstep on the offset), so the locked frames themselves are still and nothing pops. The
// ankle target is the ankle moved by the toe's offset, reached by a two-bone IK hip-knee-ankle
// (new knee in the plane of hip, target and current knee; targets out of reach are clamped to the
// nearest reachable point and counted). The hip and knee rotations swing their child bones onto
// the new knee and ankle (keeping the twist about the bone); the ankle keeps its global
// orientation, so the foot does not tilt and the toe follows the ankle exactly.
// Only the local rotations of hips, knees and ankles change, and only on frames with an offset;
// trans and every other joint stay bit-for-bit as they were.
#pragma once
#include <ATen/ATen.h>

#include <cstdint>

#include "vmdm/geometry/contacts.h"
#include "vmdm/geometry/skeleton.h"

namespace vmdm {

struct FootLockOptions {
    FootContactRule contact;   // what a contact is (contacts.h); not used when contacts are given
    double max_speed = 0.5;    // m/s, horizontal toe speed (central difference) a locked contact may have
    int min_frames = 3;        // shorter contacts are left alone
    int blend_frames = 4;      // frames to fade the lock in before and out after a segment (0 = hard)
};

// What sampling applies to generated motions (SampleConfig.foot_lock, ControlConfig): 1 m/s rather
// than 0.5, since a generated stance foot slides faster than a captured one (README, "Control").
inline constexpr FootLockOptions kSampleFootLock{{}, 1.0, 3, 4};

struct FootLockResult {
    at::Tensor poses;      // (N, F, J, 3) axis-angle, same dtype and leading shape as the input
    at::Tensor trans;      // (N, F, 3), the input's
    at::Tensor positions;  // (N, F, J, 3) FK of the result
    at::Tensor contact;    // (N, F, 2) bool, left/right foot locked at that frame
    double mean_toe_slide_before = 0;  // m/s, mean horizontal toe speed between consecutive locked frames
    double mean_toe_slide_after = 0;   // the same after locking (0 when there are no contacts)
    int64_t contacts = 0;              // number of locked segments over motions and feet
    int64_t clamped_frames = 0;        // (motion, frame, foot) IK targets out of the leg's reach
};

// poses (N, F, J, 3) or (F, J, 3) local axis-angle, trans (N, F, 3) or (F, 3), float32/float64, on an
// SMPL-ordered skeleton (SMPL-24 or HumanML3D-22); fps > 0. Results keep the input's rank (an (F, J, 3)
// input gives (F, J, 3) poses and (F, 2) contact). Bad shapes, fps, options or skeletons throw
// std::invalid_argument naming what was expected. `contacts` (optional, (N, F, 4) or (F, 4) in
// kFootJoints order, e.g. predicted by the model) replaces the detection; its toe columns are used.
FootLockResult foot_lock(const at::Tensor& poses, const at::Tensor& trans, const Skeleton& skeleton, double fps,
                         const FootLockOptions& options = {}, const at::Tensor& contacts = {});

// Root follows the feet: the clean-up before foot locking in free generation. A generated walk's
// pelvis can travel further than its stance foot stays put (the legs step less than the root
// moves), and locking such a foot alone would have to stretch the leg beyond its reach. This moves
// the root instead: at each frame t the mean horizontal displacement of the toes in contact at t-1
// and at t (the one rule of contacts.h, or `contacts` as given, (N, F, 4) in kFootJoints order) is
// taken off the root's horizontal position from t on, times weight[t] (in [0, 1]; (F) or (N, F);
// undefined: 1). So a toe planted alone does not move at all; two planted toes that disagree keep
// the difference, which locking then removes. A path-following caller gives weight 0 where the
// path fixes the root. poses (N, F, J, 3) or (F, J, 3), trans (N, F, 3) or (F, 3) as foot_lock.
// Returns the new trans (same shape and dtype); the root's height and every rotation are unchanged.
at::Tensor root_follow_feet(const at::Tensor& poses, const at::Tensor& trans, const Skeleton& skeleton, double fps,
                            const FootContactRule& rule = {}, const at::Tensor& contacts = {}, const at::Tensor& weight = {});

}  // namespace vmdm
