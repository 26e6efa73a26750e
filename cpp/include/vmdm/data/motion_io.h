// Motion <-> .npz, and small helpers every Motion producer shares.
//
// A motion file (one clip) holds these keys (numpy reads it with np.load):
//   format     ()          str      "vmdm.motion"
//   poses      (F, J, 3)   float32  local axis-angle, SMPL joint order; (F, 0, 3) for position-only
//                                   motions (HumanML3D joints), which have no rotations
//   trans      (F, 3)      float32  pelvis world position, metres, Y up
//   positions  (F, J, 3)   float32  joint world positions (FK of poses and trans when the motion
//                                   carries none)
//   fps        ()          float64
//   skeleton   ()          str      "smpl24" (J = 24) or "humanml22" (J = 22)
//   labels     ()          str      JSON object of label fields, e.g. {"content": "walk", "style": "tired"}
//   source     ()          str      the file the motion came from
//
// A motion collection (several clips, e.g. HumanAct12 converted by python -m vmdm.datasets) holds:
//   format "vmdm.motions"; lengths (C,) int64 frames per clip; fps (C,) float64; poses (sum F, J, 3)
//   float32 (J = 0 when position-only); trans (sum F, 3) float32; positions (sum F, J, 3) float32
//   (optional: computed by FK when absent); labels (C,) str JSON objects; sources (C,) str;
//   skeleton () str.
// Clips are concatenated along the first axis in order.
#pragma once
#include <string>
#include <vector>

#include "vmdm/data/motion.h"
#include "vmdm/geometry/skeleton.h"

namespace vmdm {

// The skeleton of a motion by joint count: 24 -> smpl24, 22 -> humanml22 (std::invalid_argument otherwise).
const Skeleton& motion_skeleton(int num_joints);
std::string motion_skeleton_name(int num_joints);

// True when the motion has joint rotations (poses), false for position-only motions.
inline bool has_rotations(const Motion& m) { return !m.poses.empty(); }

// Throws std::invalid_argument (naming m.source) unless the arrays agree with num_frames and
// num_joints, at least poses or positions are present, every value is finite and fps > 0.
void check_motion(const Motion& m);

// Fills m.positions by forward kinematics when the motion has poses (recomputes them if `force`).
void compute_positions(Motion& m, bool force = false);

// Saves one motion (keys above); positions are computed first when missing. Atomic write.
void save_motion_npz(const std::string& path, const Motion& motion);
// Loads a motion file written by save_motion_npz. Throws NpzError / std::invalid_argument naming the file.
Motion load_motion_npz(const std::string& path);

// Several clips in one file (keys above). load_motions_npz also reads a single-motion file (one clip).
void save_motions_npz(const std::string& path, const std::vector<Motion>& motions);
std::vector<Motion> load_motions_npz(const std::string& path);

}  // namespace vmdm
