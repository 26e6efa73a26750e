#include "vmdm/data/retarget.h"

#include <ATen/ATen.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "vmdm/geometry/ik.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/rotations.h"
#include "vmdm/geometry/skeleton.h"

namespace vmdm {

namespace {

constexpr int J = 24;
using Vec = Eigen::Vector3d;

struct Plan {
    struct Entry {
        RetargetPreset::Source::Kind kind = RetargetPreset::Source::Kind::None;
        int a = -1, b = -1;
        double t = 0.5;
        int interp_from = -1, interp_to = -1;  // for interpolated joints
        double interp_t = 0;
        int hint = -1;  // source joint whose orientation sets the twist
    };
    std::array<Entry, J> e;
    std::vector<bool> has_target = std::vector<bool>(J, false);
};

double rest_distance(int a, int b) {
    const auto& r = Skeleton::smpl24().rest_joints;
    return std::sqrt(std::pow(r[a][0] - r[b][0], 2) + std::pow(r[a][1] - r[b][1], 2) + std::pow(r[a][2] - r[b][2], 2));
}

Plan make_plan(const SourceMotion& src, const RetargetPreset& preset) {
    const auto& smpl = Skeleton::smpl24();
    auto find = [&](const std::string& name, int smpl_joint) {
        const int i = preset.find_joint(src.skeleton.names, name);
        if (i < 0) {
            std::string have;
            for (const auto& n : src.skeleton.names) have += (have.empty() ? "" : ", ") + n;
            throw std::invalid_argument("retarget preset '" + preset.name + "': joint '" + name + "' (for SMPL " +
                                        smpl.names[smpl_joint] + ") is not in " +
                                        (src.source_path.empty() ? std::string("the source") : src.source_path) +
                                        "; its joints are: " + have);
        }
        return i;
    };
    Plan plan;
    for (int j = 0; j < J; ++j) {
        const auto& s = preset.joints[j];
        auto& e = plan.e[j];
        e.kind = s.kind;
        if (s.kind == RetargetPreset::Source::Kind::None) continue;
        e.a = find(s.a, j);
        if (s.kind == RetargetPreset::Source::Kind::Between) e.b = find(s.b, j), e.t = s.t;
        e.hint = e.a;
        plan.has_target[j] = true;
    }
    // Unmapped joints: interpolate between the nearest mapped ancestor and the first mapped
    // descendant (lowest index child chain) at SMPL rest proportions; leaves get no target.
    for (int j = 1; j < J; ++j) {
        auto& e = plan.e[j];
        if (e.kind != RetargetPreset::Source::Kind::None) continue;
        int anc = smpl.parents[j];
        while (plan.e[anc].kind == RetargetPreset::Source::Kind::None) anc = smpl.parents[anc];
        int d = j, desc = -1;
        while (desc < 0) {
            int child = -1;
            for (int c = d + 1; c < J && child < 0; ++c)
                if (smpl.parents[c] == d) child = c;
            if (child < 0) break;
            if (plan.e[child].kind != RetargetPreset::Source::Kind::None) desc = child;
            d = child;
        }
        e.hint = plan.e[anc].hint;
        if (desc < 0) continue;  // a leaf: follows its parent
        double to_j = 0, total = 0;
        for (int k = desc; k != anc; k = smpl.parents[k]) total += rest_distance(k, smpl.parents[k]);
        for (int k = j; k != anc; k = smpl.parents[k]) to_j += rest_distance(k, smpl.parents[k]);
        e.interp_from = anc;
        e.interp_to = desc;
        e.interp_t = total > 0 ? to_j / total : 0.5;
        plan.has_target[j] = true;
    }
    return plan;
}

// Target SMPL joint positions (F, 24, 3) and the source world rotations of each joint's hint.
struct Targets {
    at::Tensor positions;  // (F, 24, 3) float64
    at::Tensor hint_rotations;  // (F, 24, 3, 3) source world orientation of the hint joint
};

Targets make_targets(const SourceMotion& src, const Plan& plan) {
    const int F = src.num_frames, Js = src.skeleton.num_joints();
    auto P = src.world_positions();
    auto G = src.world_rotations();
    auto pos = at::zeros({F, J, 3}, at::kDouble);
    auto rot = at::zeros({F, J, 3, 3}, at::kDouble);
    auto pa = pos.accessor<double, 3>();
    auto ra = rot.accessor<double, 4>();
    using K = RetargetPreset::Source::Kind;
    for (int f = 0; f < F; ++f) {
        std::array<Vec, J> T;
        for (int j = 0; j < J; ++j) {
            const auto& e = plan.e[j];
            const size_t base = static_cast<size_t>(f) * Js;
            switch (e.kind) {
                case K::Joint: T[j] = P[base + e.a]; break;
                case K::EndSite: T[j] = P[base + e.a] + G[base + e.a] * src.skeleton.end_sites[e.a]; break;
                case K::Between: T[j] = (1 - e.t) * P[base + e.a] + e.t * P[base + e.b]; break;
                case K::None: T[j] = Vec::Zero(); break;
            }
        }
        for (int j = 0; j < J; ++j) {
            const auto& e = plan.e[j];
            if (e.kind == K::None && e.interp_from >= 0)
                T[j] = (1 - e.interp_t) * T[e.interp_from] + e.interp_t * T[e.interp_to];
            for (int k = 0; k < 3; ++k) pa[f][j][k] = T[j][k];
            const auto& H = G[static_cast<size_t>(f) * Js + e.hint];
            for (int r = 0; r < 3; ++r)
                for (int c = 0; c < 3; ++c) ra[f][j][r][c] = H(r, c);
        }
    }
    return {pos, rot};
}

SourceMotion rest_pose_of(const SourceMotion& src) {
    SourceMotion rest;
    rest.skeleton = src.skeleton;
    rest.num_frames = 1;
    rest.fps = src.fps;
    rest.local_rotations.assign(src.skeleton.num_joints(), Eigen::Matrix3d::Identity());
    rest.root_positions = {src.skeleton.offsets[0]};
    rest.source_path = src.source_path;
    return rest;
}

double leg_length(const at::Tensor& T) {  // T (..., 24, 3): mean over sides of hip-knee-ankle
    auto seg = [&](int a, int b) { return (T.select(-2, a) - T.select(-2, b)).norm(2, -1).mean().item<double>(); };
    return 0.5 * (seg(1, 4) + seg(4, 7) + seg(2, 5) + seg(5, 8));
}

double percentile(std::vector<double> v, double q) {
    if (v.empty()) return 0;
    std::sort(v.begin(), v.end());
    return v[static_cast<size_t>(std::clamp(q, 0.0, 1.0) * (v.size() - 1))];
}

// Per-frame lowest foot-joint height (y) of (F, 24, 3) positions.
std::vector<double> lowest_foot(const at::Tensor& P) {
    auto y = P.index_select(1, at::tensor({7, 8, 10, 11}, at::kLong)).select(-1, 1).amin(-1).contiguous();
    return std::vector<double>(y.data_ptr<double>(), y.data_ptr<double>() + y.numel());
}

}  // namespace

Motion retarget_to_smpl(const SourceMotion& source, const RetargetPreset& preset, const RetargetOptions& options) {
    if (source.num_frames < 1) throw std::invalid_argument("retarget: " + source.source_path + " has no frames");
    const auto& smpl = Skeleton::smpl24();
    auto plan = make_plan(source, preset);
    auto rest_targets = make_targets(rest_pose_of(source), plan);  // for the leg-length scale
    auto targets = make_targets(source, plan);
    // Twist calibration on the first frame: there the SMPL orientations are those of the plain IK
    // (no twist relative to the parent, hinges bent the natural way), and every later frame turns
    // each joint as its source joint turned since. The source's own rest pose is no good for this:
    // Bandai-Namco's (bones along X) leaves the twist about each bone arbitrary, which showed as
    // 90-180 degree twists of the spine and thighs.
    auto first = inverse_kinematics(targets.positions.narrow(0, 0, 1), smpl, plan.has_target);
    auto natural = forward_kinematics(first.local_rotations, first.trans, smpl).global_rotations;  // (1, 24, 3, 3)
    auto calibration = at::matmul(targets.hint_rotations.narrow(0, 0, 1).transpose(-1, -2), natural);
    auto hints = at::matmul(targets.hint_rotations, calibration);
    IKOptions ik_options;
    ik_options.refine_iterations = options.ik_refine_iterations;
    auto fit = inverse_kinematics(targets.positions, smpl, plan.has_target, hints, ik_options);

    double scale = 1.0;
    if (options.scale_root) {
        auto smpl_rest = at::tensor(std::vector<double>(&smpl.rest_joints[0][0], &smpl.rest_joints[0][0] + 72), at::kDouble).view({24, 3});
        const double src_leg = leg_length(rest_targets.positions);
        if (src_leg > 1e-6) scale = leg_length(smpl_rest) / src_leg;
    }
    // Root: put the SMPL hip midpoint where the (scaled) source's is, rather than the pelvis joint,
    // so differences in pelvis shape (how far the hips sit below the pelvis joint) do not lift or
    // sink the legs when the pelvis tilts.
    auto smpl_off = skeleton_offsets(smpl, at::kDouble);
    auto hip_mid_offset = 0.5 * (smpl_off[1] + smpl_off[2]);                            // (3)
    auto target_hip_mid = 0.5 * (targets.positions.select(1, 1) + targets.positions.select(1, 2)) * scale;  // (F, 3)
    auto pelvis_rot = fit.local_rotations.select(1, 0);                                // (F, 3, 3)
    auto trans = target_hip_mid - at::matmul(pelvis_rot, hip_mid_offset);
    if (options.align_floor) {
        auto positions = forward_kinematics_axis_angle(fit.poses, trans, smpl).positions;
        const double src_floor = percentile(lowest_foot(targets.positions), 0.05) * scale;
        const double out_floor = percentile(lowest_foot(positions), 0.05);
        trans.select(-1, 1).add_(src_floor - out_floor);
    }
    Motion m;
    m.num_frames = source.num_frames;
    m.fps = source.fps;
    m.num_joints = 24;
    auto poses = fit.poses.contiguous();
    m.poses.assign(poses.data_ptr<double>(), poses.data_ptr<double>() + poses.numel());
    trans = trans.contiguous();
    m.trans.assign(trans.data_ptr<double>(), trans.data_ptr<double>() + trans.numel());
    auto positions = forward_kinematics_axis_angle(fit.poses, trans, smpl).positions.contiguous();
    m.positions.assign(positions.data_ptr<double>(), positions.data_ptr<double>() + positions.numel());
    m.labels = source.labels;
    m.source = source.source_path;
    return m;
}

Motion retarget_to_smpl(const SourceMotion& source, const std::string& preset_name_or_path) {
    return retarget_to_smpl(source, RetargetPreset::load(preset_name_or_path));
}

RetargetReport evaluate_retarget(const SourceMotion& source, const Motion& motion, const RetargetPreset& preset) {
    const auto& smpl = Skeleton::smpl24();
    auto plan = make_plan(source, preset);
    auto T = make_targets(source, plan).positions;  // (F, 24, 3)
    const int64_t F = motion.num_frames;
    auto poses = at::tensor(motion.poses, at::kDouble).view({F, 24, 3});
    auto trans = at::tensor(motion.trans, at::kDouble).view({F, 3});
    auto fk = forward_kinematics_axis_angle(poses, trans, smpl);
    RetargetReport rep;
    auto rest_targets = make_targets(rest_pose_of(source), plan).positions;
    auto smpl_rest = at::tensor(std::vector<double>(&smpl.rest_joints[0][0], &smpl.rest_joints[0][0] + 72), at::kDouble).view({24, 3});
    rep.scale = leg_length(smpl_rest) / std::max(1e-9, leg_length(rest_targets));

    // Limbs are the bones solved exactly as single-child swings; the girdles are the short bones
    // out of branching joints (pelvis -> hips and spine1; spine3 -> neck and collars), fitted by
    // Kabsch, whose directions differ by the skeletons' different rest shapes and are reported apart.
    const std::map<std::string, std::vector<int>> groups = {
        {"left_leg", {4, 7, 10}},     {"right_leg", {5, 8, 11}},       {"spine", {6, 9, 15}},
        {"left_arm", {16, 18, 20}},   {"right_arm", {17, 19, 21}},
        {"pelvis_girdle", {1, 2, 3}}, {"shoulder_girdle", {12, 13, 14}}};
    double total = 0;
    int count = 0;
    for (const auto& [group, bones] : groups) {
        double sum = 0;
        int n = 0;
        for (int c : bones) {
            const int p = smpl.parents[c];
            if (!plan.has_target[c] || !plan.has_target[p]) continue;
            auto a = T.select(1, c) - T.select(1, p);
            auto b = fk.positions.select(1, c) - fk.positions.select(1, p);
            auto cosang = (a * b).sum(-1) / at::clamp_min(a.norm(2, -1) * b.norm(2, -1), 1e-12);
            auto ang = at::acos(at::clamp(cosang, -1.0, 1.0)) * (180.0 / M_PI);
            sum += ang.sum().item<double>();
            n += F;
        }
        if (!n) continue;
        if (group.find("girdle") != std::string::npos) {
            rep.girdle_angle_deg[group] = sum / n;
        } else {
            rep.limb_angle_deg[group] = sum / n;
            total += sum;
            count += n;
        }
    }
    rep.mean_angle_deg = count ? total / count : 0;
    if (F > 1) {
        // Flips: frame-to-frame change of each SMPL joint's world rotation, against the change of the
        // source joint that sets its twist (source glitches are not ours to hide).
        auto G = fk.global_rotations;
        auto ours = matrix_angle_between(G.narrow(0, 0, F - 1), G.narrow(0, 1, F - 1)) * (180.0 / M_PI);  // (F-1, 24)
        auto H = make_targets(source, plan).hint_rotations;
        auto theirs = matrix_angle_between(H.narrow(0, 0, F - 1), H.narrow(0, 1, F - 1)) * (180.0 / M_PI);
        rep.max_step_deg = ours.max().item<double>();
        rep.source_max_step_deg = theirs.max().item<double>();
        rep.max_excess_step_deg = (ours - theirs).max().item<double>();
        // Contact: a foot (ankle + toe) whose slower joint moves < 0.25 m/s in the scaled source. Compare
        // the height of the foot's lowest joint above each motion's floor (5th percentile of the
        // per-frame lowest foot joint) between the scaled source and the SMPL result.
        auto src_y = T.index_select(1, at::tensor({7, 10, 8, 11}, at::kLong)) * rep.scale;  // (F, 4, 3)
        auto speed = (src_y.narrow(0, 1, F - 1) - src_y.narrow(0, 0, F - 1)).norm(2, -1) * motion.fps;
        auto out_y = fk.positions.index_select(1, at::tensor({7, 10, 8, 11}, at::kLong)).select(-1, 1).narrow(0, 1, F - 1);
        auto src_h = src_y.select(-1, 1).narrow(0, 1, F - 1);
        const double floor_out = percentile(lowest_foot(fk.positions), 0.05);
        const double floor_src = percentile(lowest_foot(T), 0.05) * rep.scale;
        std::vector<double> errors;
        int foot_frames = 0;
        for (int side = 0; side < 2; ++side) {
            auto slow = at::minimum(speed.select(1, 2 * side), speed.select(1, 2 * side + 1)) < 0.25;
            auto h_out = at::minimum(out_y.select(1, 2 * side), out_y.select(1, 2 * side + 1)) - floor_out;
            auto h_src = at::minimum(src_h.select(1, 2 * side), src_h.select(1, 2 * side + 1)) - floor_src;
            auto e = (h_out - h_src).abs().masked_select(slow).contiguous();
            errors.insert(errors.end(), e.data_ptr<double>(), e.data_ptr<double>() + e.numel());
            foot_frames += F - 1;
        }
        rep.contact_fraction = foot_frames ? static_cast<double>(errors.size()) / foot_frames : 0;
        rep.contact_height_error_p95_m = percentile(errors, 0.95);
    }
    return rep;
}

}  // namespace vmdm
