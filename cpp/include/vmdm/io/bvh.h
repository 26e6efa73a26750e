// BVH (Biovision hierarchy) reader into the SourceMotion normal form, and a BVH writer for SMPL motions.
//
// Reading: any hierarchy under one ROOT, 0-6 channels per joint in any order (e.g. `Zrotation
// Xrotation Yrotation`, `Yrotation Xrotation Zrotation`, position channels before or after the
// rotations), End Sites, LF / CRLF / CR line ends, tabs, scientific notation, keywords in any case.
// Joint names that contain spaces are joined with '_' (as Blender's importer does).
//
// Semantics (chosen to match Blender's own importer, io_anim_bvh, joint for joint):
//  - the local rotation of a joint is the product of its rotation channels in the order they are
//    listed: `Zrotation Xrotation Yrotation` gives Rz * Rx * Ry (column vectors), degrees;
//  - a joint with position channels (the root, and every joint of a 6-channel file such as
//    Bandai-Namco's) is placed, in each frame, at the channel translation in its parent's frame,
//    which *replaces* its OFFSET (a missing position channel counts as 0, as in Blender). For the
//    root this is the world position; for other joints the per-frame offsets go to
//    SourceMotion::animated_offsets (the file's OFFSETs stay the rest pose);
//  - a root without position channels stays at its OFFSET;
//  - End Site offsets go to skeleton.end_sites[joint] (zero for joints without one). A joint has at
//    most one End Site.
//
// Units: `length_scale` multiplies every length in the file to give metres (0.01 for centimetres).
// std::nullopt means auto-detect (detect_bvh_length_scale): the body's size is the largest extent of
// the bounding box of every joint and End Site except the root, posed at frame 0 (the rest pose
// when there are no frames); the root is left out because it may sit on the floor or far from the
// body (Bandai-Namco's `joint_Root`). size < 10 -> metres (1), 10 <= size < 1000 -> centimetres
// (0.01), size >= 1000 -> millimetres (0.001). A human is ~1.7 units tall in metres and ~170 in
// centimetres, so the bands leave an order of magnitude either side. Inches and other units cannot
// be told apart from these: pass length_scale (0.0254 for inches).
//
// The frame rate is 1 / Frame Time, snapped to the nearest integer when within 1e-5 of it, relative
// (files store 0.0333333 for 30 fps and 0.0083333 for 120 fps).
//
// Malformed input throws MotionFileError "<file>:<line>: expected ..., got ...": truncated files,
// missing or extra braces, unknown keywords, bad CHANNELS lines, duplicate joint names, several
// ROOTs, motion lines with the wrong number of values, non-numbers, NaN/inf, a frame count above
// kMaxBvhFrames or different from the number of motion lines present. Memory grows with the frames
// actually present, never with the declared count.
//
// Size limits (so that a short file cannot ask for gigabytes): at most 10,000 joints, a hierarchy at
// most 1,000 deep, and at most 65,536 + 4 x (file size in bytes) joint-frames (joints x frames),
// checked as the frames are read; a file over a limit throws MotionFileError naming the line.
#pragma once
#include <optional>
#include <string>
#include <vector>

#include "vmdm/io/errors.h"
#include "vmdm/io/source_motion.h"

namespace vmdm {

inline constexpr long long kMaxBvhFrames = 10'000'000;

// Reads a BVH file. length_scale: metres per file unit, or std::nullopt to detect it (see above).
// Throws MotionFileError for unreadable or malformed files, std::invalid_argument for a bad length_scale.
SourceMotion read_bvh(const std::string& path, std::optional<double> length_scale = std::nullopt);
// The same from the text of a file; `name` stands for the file name in messages.
SourceMotion read_bvh_string(const std::string& text, const std::string& name = "<string>",
                             std::optional<double> length_scale = std::nullopt);

// The auto-detection rule above, applied to a motion still in file units: returns 1, 0.01 or 0.001.
double detect_bvh_length_scale(const SourceMotion& motion_in_file_units);

// Writes an SMPL-24 motion as BVH on the skeleton of Skeleton::smpl24().
//  poses: F x 24 x 3 local axis-angle (SMPL joint order), row-major; trans: F x 3 pelvis world
//  position in metres (Y up); fps > 0. units_per_metre: 100 writes centimetres (the default, the
//  unit of most BVH data; import into Blender with scale 0.01), 1 writes metres.
// Hierarchy: the SMPL joints under ROOT pelvis, in depth-first order (children by SMPL index), with
// rest OFFSETs from the SMPL rest joints (T-pose, identity rotations). Channels: pelvis
// `Xposition Yposition Zposition Zrotation Yrotation Xrotation`, every other joint `Zrotation
// Yrotation Xrotation` (R = Rz Ry Rx, Blender's 'XYZ' Euler); Euler angles are kept continuous
// over frames. The pelvis position channels hold trans (they replace the root OFFSET, which holds
// the rest pelvis position). Leaf joints (head, hands, feet) get an End Site at half their own
// offset from their parent, continuing the bone, so that Blender's importer gives them non-zero
// bones. The file is written to a temporary file beside `path` and renamed over it, so readers never
// see a partial file. Throws std::invalid_argument for bad shapes, non-finite values or fps, and
// std::runtime_error when the file cannot be written.
void write_bvh_smpl(const std::string& path, const std::vector<double>& poses, const std::vector<double>& trans,
                    double fps, double units_per_metre = 100.0);
// The text write_bvh_smpl writes.
std::string bvh_smpl_to_string(const std::vector<double>& poses, const std::vector<double>& trans, double fps,
                               double units_per_metre = 100.0);

}  // namespace vmdm
