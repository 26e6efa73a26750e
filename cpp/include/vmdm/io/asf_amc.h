// Acclaim ASF/AMC reader (the CMU motion-capture format) into the SourceMotion normal form.
//
// ASF: `:units` (mass, length, angle deg|rad), `:root` (order, axis, position, orientation),
// `:bonedata` (begin/end blocks with id, name, direction, length, axis, dof, limits, bodymass,
// cofmass), `:hierarchy` (begin, "parent child...", end); `:version`, `:name`, `:documentation`
// and `:skin` are skipped. AMC: `:FULLY-SPECIFIED`, `:DEGREES` / `:RADIANS`, then per frame a frame
// number line followed by one "bone v1 v2 ..." line per bone with dofs (the root's values follow
// its `order`). '#' starts a comment. LF or CRLF.
//
// Geometry (the ASF convention): bone b has the world-space axis frame C_b (its `axis` angles are
// the x, y, z angles, applied in the order of the letters: `axis 10 0 20 XYZ` -> C = Rz(20) Ry(0)
// Rx(10), `... ZYX` -> C = Rx(10) Ry(0) Rz(20)) and per frame the rotation M_b from its dof values
// (in dof order, applied in that order: `dof rx ry rz` -> M = Rz Ry Rx). Its world rotation is
// G_b = G_parent C_b M_b C_b^-1, and the bone spans direction_b * length_b (world axes at rest; the
// direction normalised) rotated by G_b from the end of its parent bone. The root is the same with
// `orientation`/`axis` as C and the rotation dofs of `order`; its translation dofs give its
// absolute position (components without a dof keep the ASF `position`).
//
// Normal form: one joint for the root and one per bone, in hierarchy order (depth first, children
// as listed in `:hierarchy`). The joint of bone b sits at the *start* of the bone (where it pivots:
// the joint of `lfemur` is the hip, that of `ltibia` the knee) and its local rotation is
// C_b M_b C_b^-1; its rest offset is the parent bone's direction * length (zero under the root);
// bones without children get an End Site at their own direction * length (e.g. the top of
// `head`, the tip of `ltoes`). Rest orientations are the identity, so offsets are in world axes.
//
// Units: `length_scale` is metres per file unit; by default the CMU convention 0.0254 / length
// (the file's lengths are inches times `:units length`, 0.45 in CMU files). Angles follow the ASF
// `angle` unit, unless the AMC says :DEGREES or :RADIANS. The frame rate is not in the files:
// CMU captured at 120 fps (the default).
//
// Malformed input throws MotionFileError naming the file (ASF or AMC) and line: unknown sections
// or keywords, missing begin/end, bones missing from or repeated in the hierarchy, unknown bones,
// translation or length dofs on a bone, wrong value counts, non-numbers, NaN/inf, frame numbers
// out of sequence, a frame without values for some bone, more than kMaxAmcFrames frames.
//
// Size limits (so that short files cannot ask for gigabytes): at most 9,999 bones, a hierarchy at
// most 1,000 deep, and at most 65,536 + 4 x (ASF + AMC size in bytes) joint-frames (joints x
// frames), checked as the frames are read; files over a limit throw MotionFileError naming the line.
#pragma once
#include <optional>
#include <string>

#include "vmdm/io/errors.h"
#include "vmdm/io/source_motion.h"

namespace vmdm {

inline constexpr long long kMaxAmcFrames = 10'000'000;

SourceMotion read_asf_amc(const std::string& asf_path, const std::string& amc_path, double fps = 120.0,
                          std::optional<double> length_scale = std::nullopt);
// The same from the texts of the two files; the names stand for the files in messages. An empty
// AMC text gives the skeleton with no frames.
SourceMotion read_asf_amc_strings(const std::string& asf_text, const std::string& amc_text,
                                  const std::string& asf_name = "<asf>", const std::string& amc_name = "<amc>",
                                  double fps = 120.0, std::optional<double> length_scale = std::nullopt);

}  // namespace vmdm
