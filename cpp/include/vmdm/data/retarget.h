// Retargeting a motion on any skeleton (BVH, ASF/AMC) onto SMPL-24.
//
// Joint maps are data: presets/retarget/<name>.json maps every SMPL joint to a source joint
// ("Name"), a joint's End Site ("Name:end"), a point part-way between two joints
// ({"between": ["A", "B"], "t": 0.5}) or nothing (null). Unmapped joints with mapped neighbours
// above and below (spine joints) are interpolated at SMPL's rest proportions; unmapped leaves
// (hands) follow their parent.
//
// Method, independent of the source's rest pose and local axes (T-pose, A-pose, Bandai-Namco's
// bones-along-X): the mapped source joints give target joint positions per frame; the SMPL
// rotations are solved by inverse_kinematics (ik.h), matching world bone directions. The twist
// about each bone comes from the mapped source joint's world orientation, calibrated on the first
// frame (where the SMPL pose is the plain IK solution: no twist relative to the parent), so twists
// transfer as the source turns, nothing flips between frames, and the source's rest pose and
// joint axes never matter. The root trajectory is scaled by SMPL leg length / source leg
// length, and the height is set so the feet touch the floor where the source's feet do (5th
// percentile of the per-frame lowest foot joint, scaled).
#pragma once
#include <array>
#include <map>
#include <string>
#include <vector>

#include "vmdm/data/motion.h"
#include "vmdm/data/retarget_preset.h"
#include "vmdm/io/source_motion.h"

namespace vmdm {

// RetargetPreset, preset_directory() and preset_names() are declared in retarget_preset.h.

struct RetargetOptions {
    bool scale_root = true;   // scale the root trajectory by the leg-length ratio
    bool align_floor = true;  // put the feet on the floor where the source's are
    int ik_refine_iterations = 0;
};

// Throws std::invalid_argument when a preset joint is missing from the source (naming both).
Motion retarget_to_smpl(const SourceMotion& source, const RetargetPreset& preset, const RetargetOptions& options = {});
Motion retarget_to_smpl(const SourceMotion& source, const std::string& preset_name_or_path);

// How faithful a retarget is (for tests, `vmdm retarget` and the docs).
struct RetargetReport {
    // Mean angle between source and SMPL bone directions over all frames, degrees, per limb
    // (left_leg, right_leg, left_arm, right_arm, spine) and over all limb bones.
    std::map<std::string, double> limb_angle_deg;
    double mean_angle_deg = 0;
    // The same for the short bones out of branching joints (pelvis -> hips/spine1, spine3 -> neck/collars):
    // best fits, whose error reflects the different rest shapes of the two skeletons.
    std::map<std::string, double> girdle_angle_deg;
    double max_step_deg = 0;         // largest frame-to-frame change of any SMPL joint's world rotation
    double source_max_step_deg = 0;  // the same for the source joints (glitches in the data show here)
    double max_excess_step_deg = 0;  // max over joints and frames of (ours - source's): flips we added
    double contact_height_error_p95_m = 0;  // contact frames: |foot height above floor, ours - scaled source|
    double contact_fraction = 0;            // share of foot-frames counted as contact
    double scale = 1;                       // root scale applied (SMPL leg length / source leg length)
};
RetargetReport evaluate_retarget(const SourceMotion& source, const Motion& motion, const RetargetPreset& preset);

}  // namespace vmdm
