// Control beyond one window: motions of any length, label schedules, keyframes, root paths and
// partial-body edits, all by one mechanism — sampling with known values (inpainting, sampler.h).
//
// The output (F frames) is generated window by window. Window w covers frames [s_w, s_w + W) with W
// the model's window (or F when F is shorter); s_0 = 0 and each later window starts `overlap` frames
// before the end of the previous one (the last window is pulled back to end at frame F). In a window:
//  * its frame s_w defines the window's canonical frame, as in training (SPEC §3): the pelvis of that
//    frame at x = z = 0, facing +Z. For s_0 that frame is the first keyframe's pose when frame 0 is
//    keyed, else the source motion's when the root is kept, else the path's start (facing along the
//    path), else the world itself. Heights are never shifted: the floor stays y = 0.
//  * known values, in that frame: every feature of the overlap frames (the previous window's last
//    `overlap` frames, already generated) and of keyed frames; the root's floor position (x, z) at
//    frames of the path; the kept joints' slots (and, with the root kept, the root rotation and
//    position) at every frame of the source. For `jp` a slot is a joint's 3 coordinates; for the
//    rotation representations a joint's rotation slot and the root-position slot.
//  * the sampler completes the rest; the window's new frames [s_w + overlap, s_w + W) are decoded
//    and turned back to the world. The overlap frames keep the previous window's values, so windows
//    join without a jump in the known frames.
// Labels: each window is conditioned on the schedule entry in force at its first new frame; the
// change between two entries happens inside the window that crosses it, continuing the overlap.
// Seeds: row i of window w draws the noise stream (seed, first_row + i + w * 2^32), so a result is
// reproducible and no two windows or rows share noise.
#pragma once
#include <ATen/ATen.h>

#include <atomic>
#include <map>
#include <string>
#include <vector>

#include "vmdm/data/motion.h"
#include "vmdm/diffusion/model.h"
#include "vmdm/diffusion/sampler.h"
#include "vmdm/geometry/foot_lock.h"

namespace vmdm {

struct LabelSegment {
    int64_t start_frame = 0;
    std::map<std::string, std::string> labels;  // fields left out are unconditioned
};
// A label schedule, "FRAME:field=value[;field=value],...", e.g. "0:content=walk,120:content=run;style=tired"
// -> segments. The rules (the CLI's --schedule, Python and the Blender panel alike): entries in
// strictly increasing order of frame, the first at frame 0, and, when `frames` > 0 (the motion's
// length), each before the motion's end; every entry names at least one field=value. With `fps` > 0
// the times are seconds (decimals allowed, as the Blender panel takes them), each rounded to the
// nearest frame at `fps`. Blank entries are skipped. Throws std::invalid_argument quoting the entry
// at fault and what was expected.
std::vector<LabelSegment> parse_label_schedule(const std::string& text, int64_t frames = 0, double fps = 0);
// The order and range rules above for a schedule made in code (`frames`: the motion's length).
void check_label_schedule(const std::vector<LabelSegment>& schedule, int64_t frames);

struct ControlConfig {
    SampleConfig sample;          // sampler, steps, guidance, seed, precision, smoothing; num = motions;
                                  // labels = the labels when `schedule` is empty
    int64_t frames = 0;           // output length; 0: the model's window, or enough for the keys,
                                  // the path and the source
    int64_t overlap = 16;         // frames each window continues from the previous one
    std::vector<LabelSegment> schedule;
    // Keyframes: poses (K, J, 3) axis-angle and pelvis positions (K, 3), world, at output frames
    // key_frames (K, increasing).
    at::Tensor key_poses, key_trans;
    std::vector<int64_t> key_frames;
    // Root path: (F_path, 2) world (x, z) of the pelvis per output frame; NaN rows are free.
    at::Tensor path;
    // Partial body: joints whose values come from `source` (world, SMPL-24) at every frame; joint 0
    // (pelvis) keeps the root rotation and the root position as well.
    Motion source;
    std::vector<int64_t> keep_joints;
    // Foot locking (vmdm/geometry/foot_lock.h) of long motions and path following, i.e. without
    // keys or kept joints (those stay exactly as given): a toe that stays low and vertically still but
    // slides slower than max_speed is pinned. A generated foot sliding up to 1 m/s is a planted foot
    // the sampler did not hold (the fixed root of a path makes it common); real swings skim faster.
    bool foot_lock = true;
    FootLockOptions foot_lock_options = kSampleFootLock;
};

struct ControlResult {
    std::vector<Motion> motions;          // world, FK positions
    std::vector<int64_t> window_starts;   // s_w
    std::vector<int64_t> seam_frames;     // first generated frame of each window after the first
};

// Progress: (windows done, windows).
ControlResult sample_controlled(MotionModel& model, const ControlConfig& config, const SampleProgress& progress = {},
                                const std::atomic<bool>* cancel = nullptr);

// Joint names of SMPL-24 ("left_knee", ...) or groups ("legs", "upper_body", "arms", "spine", "head")
// -> joint indices. Throws std::invalid_argument listing the valid names.
std::vector<int64_t> joints_from_names(const std::string& comma_separated);

}  // namespace vmdm
