#include "vmdm/diffusion/control.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <set>
#include <sstream>
#include <stdexcept>

#include "vmdm/data/motion_io.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/representations.h"
#include "vmdm/geometry/rotations.h"
#include "vmdm/geometry/smoothing.h"

namespace vmdm {

namespace {

std::string trim(const std::string& s) {
    const auto a = s.find_first_not_of(" \t"), b = s.find_last_not_of(" \t");
    return a == std::string::npos ? "" : s.substr(a, b - a + 1);
}

std::vector<std::string> split(const std::string& s, char sep) {
    std::vector<std::string> out;
    std::stringstream in(s);
    std::string part;
    while (std::getline(in, part, sep))
        if (!trim(part).empty()) out.push_back(trim(part));
    return out;
}

// A rigid turn about +Y and a floor offset per batch row: world = R^T canonical + origin.
struct Frame {
    at::Tensor turn;    // (N, 3, 3) world -> canonical rotation
    at::Tensor origin;  // (N, 3) world position of the canonical origin (y = 0)
};

Frame frame_from(const at::Tensor& heading, const at::Tensor& origin_xz) {
    auto origin = at::zeros({heading.size(0), 3}, heading.options());
    origin.select(1, 0).copy_(origin_xz.select(1, 0));
    origin.select(1, 2).copy_(origin_xz.select(1, 1));
    return {rotation_about_y(-heading), origin};
}

// poses (N, F, J, 3), trans (N, F, 3) between world and a frame.
std::pair<at::Tensor, at::Tensor> to_frame(const Frame& fr, const at::Tensor& poses, const at::Tensor& trans, bool inverse) {
    const int64_t F = poses.size(1);
    auto turn = inverse ? fr.turn.transpose(1, 2) : fr.turn;                  // (N, 3, 3)
    auto turn_f = turn.unsqueeze(1).expand({turn.size(0), F, 3, 3});
    auto root = axis_angle_to_matrix(poses.select(2, 0));                    // (N, F, 3, 3)
    auto new_root = matrix_to_axis_angle(at::matmul(turn_f, root));
    auto new_poses = poses.clone();
    new_poses.select(2, 0).copy_(new_root);
    at::Tensor new_trans;
    if (inverse) new_trans = at::matmul(turn_f, trans.unsqueeze(-1)).squeeze(-1) + fr.origin.unsqueeze(1);
    else new_trans = at::matmul(turn_f, (trans - fr.origin.unsqueeze(1)).unsqueeze(-1)).squeeze(-1);
    return {new_poses, new_trans};
}

// (N, 2) floor points into a frame.
at::Tensor xz_to_frame(const Frame& fr, const at::Tensor& xz) {
    auto p = at::zeros({xz.size(0), xz.size(1), 3}, xz.options());
    p.select(2, 0).copy_(xz.select(2, 0));
    p.select(2, 2).copy_(xz.select(2, 1));
    auto q = at::matmul(fr.turn.unsqueeze(1), (p - fr.origin.unsqueeze(1)).unsqueeze(-1)).squeeze(-1);
    return at::stack({q.select(2, 0), q.select(2, 2)}, 2);
}

at::Tensor motion_poses(const Motion& m) {
    return at::tensor(m.poses, at::kDouble).view({m.num_frames, m.num_joints, 3});
}
at::Tensor motion_trans(const Motion& m) { return at::tensor(m.trans, at::kDouble).view({m.num_frames, 3}); }

// Feature columns of joint j's slot and of the root position, for a representation.
std::vector<int64_t> joint_columns(Representation rep, int64_t j) {
    const int64_t w = representation_slot_width(rep);
    std::vector<int64_t> c;
    for (int64_t k = 0; k < w; ++k) c.push_back(j * w + k);
    return c;
}
std::vector<int64_t> root_columns(Representation rep, int64_t J, bool floor_only) {
    const int64_t base = rep == Representation::JP ? 0 : J * representation_slot_width(rep);
    return floor_only ? std::vector<int64_t>{base + 0, base + 2} : std::vector<int64_t>{base + 0, base + 1, base + 2};
}

const std::map<std::string, std::vector<int64_t>>& joint_groups() {
    static const std::map<std::string, std::vector<int64_t>> g = {
        {"legs", {0, 1, 2, 4, 5, 7, 8, 10, 11}},
        {"upper_body", {3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23}},
        {"arms", {13, 14, 16, 17, 18, 19, 20, 21, 22, 23}},
        {"spine", {3, 6, 9}},
        {"head", {12, 15}},
    };
    return g;
}

// Offsets known - generated (N, W, C), measured at anchor frames (W bool), spread over the window:
// linear between anchors; after the last anchor (and before the first) held, or faded to zero over
// `fade` frames when fade > 0. No anchors: zeros.
at::Tensor spread_offsets(const at::Tensor& offsets, const at::Tensor& anchors, int64_t fade) {
    const int64_t W = offsets.size(1);
    auto out = at::zeros_like(offsets);
    std::vector<int64_t> a;
    auto acc = anchors.accessor<bool, 1>();
    for (int64_t t = 0; t < W; ++t)
        if (acc[t]) a.push_back(t);
    if (a.empty()) return out;
    auto weight = [&](int64_t dist) { return fade > 0 ? std::max(0.0, 1.0 - static_cast<double>(dist) / fade) : 1.0; };
    for (int64_t t = 0; t < W; ++t) {
        if (t <= a.front()) {
            out.select(1, t).copy_(offsets.select(1, a.front()) * weight(a.front() - t));
        } else if (t >= a.back()) {
            out.select(1, t).copy_(offsets.select(1, a.back()) * weight(t - a.back()));
        } else {
            auto hi = std::lower_bound(a.begin(), a.end(), t);
            const int64_t t1 = *hi, t0 = *(hi - 1);
            const double u = static_cast<double>(t - t0) / (t1 - t0);
            out.select(1, t).copy_(offsets.select(1, t0) * (1 - u) + offsets.select(1, t1) * u);
        }
    }
    return out;
}

// Frames over which a pose correction at the last known frame fades into the generated motion.
constexpr int64_t kPoseFade = 8;
// ... and a root-height correction: the model places the pelvis above its own floor, so holding a
// height offset after the known frames would carry it into every later window (a drift in long motion).
constexpr int64_t kHeightFade = 16;
// Seams: frames either side of a window boundary that the seam filter reaches, and its sigma.
constexpr int64_t kSeamRadius = 8;
constexpr double kSeamSigma = 2.5;

// Each window is smoothed by the sampler, but not across the frame where it takes over from the
// previous one. A Gaussian filter of the rotations (6D, continuous) and root positions, blended in
// with a raised-cosine weight over kSeamRadius frames either side of each seam, removes the kink
// that remains there. Frames in `frozen` (keys), joints in `keep` and a kept root stay as given;
// `root_xz_frozen` frames (path) keep their floor position.
void smooth_seams(at::Tensor& poses, at::Tensor& trans, const std::vector<int64_t>& seams, const at::Tensor& frozen,
                  const at::Tensor& root_xz_frozen, const std::vector<int64_t>& keep, bool keep_root) {
    const int64_t F = poses.size(1), J = poses.size(2);
    if (seams.empty() || F < 3) return;
    auto weight = at::zeros({F}, at::kDouble);
    auto wa = weight.accessor<double, 1>();
    for (int64_t seam : seams)
        for (int64_t t = std::max<int64_t>(0, seam - kSeamRadius); t < std::min(F, seam + kSeamRadius); ++t) {
            const double d = std::abs(static_cast<double>(t) - (static_cast<double>(seam) - 0.5)) / kSeamRadius;
            wa[t] = std::max(wa[t], d < 1 ? 0.5 * (1 + std::cos(M_PI * d)) : 0.0);
        }
    weight.masked_fill_(frozen, 0.0);
    auto joint_w = weight.view({1, F, 1, 1}).expand({1, F, J, 1}).clone();
    for (int64_t j : keep) joint_w.select(2, j).zero_();
    auto r6 = axis_angle_to_rotation_6d(poses);                                  // (N, F, J, 6)
    auto r6s = gaussian_smooth(r6.flatten(2), kSeamSigma, 1).view_as(r6);
    poses = rotation_6d_to_axis_angle(r6 + joint_w * (r6s - r6));
    if (keep_root) return;
    auto root_w = weight.view({1, F, 1}).repeat({1, 1, 3});
    auto xz_w = root_w.narrow(2, 0, 1);
    xz_w.masked_fill_(root_xz_frozen.view({1, F, 1}), 0.0);
    root_w.narrow(2, 2, 1).copy_(xz_w);
    trans = trans + root_w * (gaussian_smooth(trans, kSeamSigma, 1) - trans);
}

}  // namespace

std::vector<int64_t> joints_from_names(const std::string& text) {
    const auto& skel = Skeleton::smpl24();
    std::set<int64_t> out;
    for (const auto& name : split(text, ',')) {
        auto g = joint_groups().find(name);
        if (g != joint_groups().end()) {
            out.insert(g->second.begin(), g->second.end());
            continue;
        }
        bool found = false;
        for (int j = 0; j < skel.num_joints(); ++j)
            if (skel.names[j] == name) out.insert(j), found = true;
        if (!found) {
            std::string valid = "groups legs, upper_body, arms, spine, head; joints";
            for (const auto& n : skel.names) valid += " " + n;
            throw std::invalid_argument("unknown joint or group '" + name + "'; valid: " + valid);
        }
    }
    if (out.empty()) throw std::invalid_argument("no joints named (expected e.g. legs or left_knee,right_knee)");
    return {out.begin(), out.end()};
}

namespace {

std::string format_seconds(double seconds) {
    std::ostringstream out;
    out << seconds;
    return out.str();
}

// The order and range rules of a label schedule (control.h). `entries`: the text of each entry,
// quoted in messages when the schedule was parsed; `fps` > 0: the text gave times in seconds.
void check_schedule_order(const std::vector<LabelSegment>& schedule, int64_t frames, double fps,
                          const std::vector<std::string>* entries) {
    auto entry = [&](size_t i) {
        return entries ? "label schedule entry '" + (*entries)[i] + "'"
                       : "label schedule entry at frame " + std::to_string(schedule[i].start_frame);
    };
    auto when = [&](int64_t frame) {
        return fps > 0 ? format_seconds(frame / fps) + " s (frame " + std::to_string(frame) + ")" : "frame " + std::to_string(frame);
    };
    if (schedule.empty()) throw std::invalid_argument("empty label schedule; expected e.g. 0:content=walk,120:content=run");
    if (schedule[0].start_frame != 0)
        throw std::invalid_argument(entry(0) + ": the schedule must start at " + (fps > 0 ? "0 s" : "frame 0") +
                                    " (its first entry is at " + when(schedule[0].start_frame) + ")");
    for (size_t i = 0; i < schedule.size(); ++i) {
        if (i > 0 && schedule[i].start_frame <= schedule[i - 1].start_frame)
            throw std::invalid_argument(entry(i) + ": " + (fps > 0 ? "times must increase, at least one frame apart" : "frames must increase") +
                                        " (" + when(schedule[i].start_frame) + " follows " + when(schedule[i - 1].start_frame) + ")");
        if (frames > 0 && schedule[i].start_frame >= frames)
            throw std::invalid_argument(entry(i) + ": " + when(schedule[i].start_frame) + " is past the motion's end (" +
                                        (fps > 0 ? format_seconds(frames / fps) + " s" : std::to_string(frames) + " frames") + ")");
    }
}

}  // namespace

std::vector<LabelSegment> parse_label_schedule(const std::string& text, int64_t frames, double fps) {
    const std::string unit = fps > 0 ? "SECONDS" : "FRAME";
    const std::string example = fps > 0 ? "e.g. 0:content=walk,4:content=run" : "e.g. 0:content=walk,120:content=run";
    std::vector<LabelSegment> out;
    const std::vector<std::string> entries = split(text, ',');
    for (const auto& entry : entries) {
        const auto colon = entry.find(':');
        LabelSegment seg;
        try {
            if (colon == std::string::npos) throw std::invalid_argument("");
            const std::string time = trim(entry.substr(0, colon));
            size_t used = 0;
            if (fps > 0) {
                const double seconds = std::stod(time, &used);
                if (!(seconds >= 0 && seconds * fps < 1e15)) throw std::invalid_argument("");  // finite, and a frame llround can hold
                seg.start_frame = std::llround(seconds * fps);
            } else {
                seg.start_frame = std::stoll(time, &used);
            }
            if (used != time.size() || seg.start_frame < 0) throw std::invalid_argument("");
        } catch (const std::exception&) {
            throw std::invalid_argument("label schedule entry '" + entry + "': expected " + unit + ":field=value[;field=value], " + example);
        }
        for (const auto& kv : split(entry.substr(colon + 1), ';')) {
            const auto eq = kv.find('=');
            if (eq == std::string::npos || trim(kv.substr(0, eq)).empty() || trim(kv.substr(eq + 1)).empty())
                throw std::invalid_argument("label schedule entry '" + entry + "': '" + kv + "' is not field=value (" + example + ")");
            seg.labels[trim(kv.substr(0, eq))] = trim(kv.substr(eq + 1));
        }
        if (seg.labels.empty())
            throw std::invalid_argument("label schedule entry '" + entry + "': no labels (" + example + ")");
        out.push_back(seg);
    }
    check_schedule_order(out, frames, fps, &entries);
    return out;
}

void check_label_schedule(const std::vector<LabelSegment>& schedule, int64_t frames) {
    check_schedule_order(schedule, frames, 0, nullptr);
}

ControlResult sample_controlled(MotionModel& model, const ControlConfig& config, const SampleProgress& progress,
                                const std::atomic<bool>* cancel) {
    const auto& meta = model.meta;
    const Representation rep = meta.representation;
    const Skeleton& skel = meta.skeleton_ref();
    const int64_t J = skel.num_joints(), N = config.sample.num, Wm = meta.window;
    if (N < 1) throw std::invalid_argument("--num must be >= 1");
    if (config.overlap < 1 || config.overlap >= Wm)
        throw std::invalid_argument("--overlap must be in [1, " + std::to_string(Wm - 1) + "] (the model's window is " +
                                    std::to_string(Wm) + " frames), got " + std::to_string(config.overlap));
    const auto f64 = at::TensorOptions().dtype(at::kDouble);

    // --- inputs, checked, and the output length ---
    const int64_t K = static_cast<int64_t>(config.key_frames.size());
    at::Tensor key_poses, key_trans;
    if (K > 0) {
        if (!config.key_poses.defined() || config.key_poses.sizes() != at::IntArrayRef({K, J, 3}) || !config.key_trans.defined() ||
            config.key_trans.sizes() != at::IntArrayRef({K, 3}))
            throw std::invalid_argument("keyframes: expected poses (" + std::to_string(K) + ", " + std::to_string(J) +
                                        ", 3) and pelvis positions (" + std::to_string(K) + ", 3) for " + std::to_string(K) + " key frames");
        for (int64_t k = 0; k < K; ++k)
            if (config.key_frames[k] < 0 || (k > 0 && config.key_frames[k] <= config.key_frames[k - 1]))
                throw std::invalid_argument("keyframes: frame indices must be >= 0 and increasing");
        key_poses = config.key_poses.to(f64);
        key_trans = config.key_trans.to(f64);
    }
    at::Tensor path;
    if (config.path.defined()) {
        if (config.path.dim() != 2 || config.path.size(1) != 2)
            throw std::invalid_argument("path: expected (frames, 2) floor positions (x, z), got " + std::to_string(config.path.dim()) + " dims");
        path = config.path.to(f64);
    }
    const bool edit = !config.keep_joints.empty();
    if (edit) {
        if (config.source.num_frames < 1 || !has_rotations(config.source) || config.source.num_joints != J)
            throw std::invalid_argument("partial body: the source must be a motion with " + std::to_string(J) + " joint rotations");
        for (int64_t j : config.keep_joints)
            if (j < 0 || j >= J) throw std::invalid_argument("partial body: joint " + std::to_string(j) + " is not on the skeleton");
        if (std::abs(config.source.fps - meta.fps) > 1e-6)
            throw std::invalid_argument("partial body: the source is at " + std::to_string(config.source.fps) + " fps, the model at " +
                                        std::to_string(meta.fps) + " (resample it first)");
    }
    const bool keep_root = edit && std::find(config.keep_joints.begin(), config.keep_joints.end(), 0) != config.keep_joints.end();
    int64_t F = config.frames > 0 ? config.frames : Wm;
    if (config.frames <= 0) {
        if (K > 0) F = std::max(F, config.key_frames.back() + 1);
        if (path.defined()) F = std::max(F, path.size(0));
        if (edit) F = std::max<int64_t>(F, config.source.num_frames);
    }
    if (K > 0 && config.key_frames.back() >= F)
        throw std::invalid_argument("keyframes: frame " + std::to_string(config.key_frames.back()) + " is past the motion's " +
                                    std::to_string(F) + " frames");
    if (!config.schedule.empty()) check_label_schedule(config.schedule, F);
    for (const auto& seg : config.schedule)
        for (const auto& [field, value] : seg.labels) meta.label_id(field, value);  // unknown labels fail before any work

    // --- window starts ---
    ControlResult result;
    const int64_t W = std::min(Wm, F);
    for (int64_t s = 0;; s += W - config.overlap) {
        const int64_t start = std::min(s, F - W);
        result.window_starts.push_back(start);
        if (start > 0) result.seam_frames.push_back(result.window_starts[result.window_starts.size() - 2] + W);
        if (start + W >= F) break;
    }

    // Source arrays over the output length (the last source frame held past its end).
    at::Tensor src_poses, src_trans;
    if (edit) {
        auto p = motion_poses(config.source), t = motion_trans(config.source);
        auto idx = at::arange(F, at::kLong).clamp_max(config.source.num_frames - 1);
        src_poses = p.index_select(0, idx).unsqueeze(0).expand({N, F, J, 3});
        src_trans = t.index_select(0, idx).unsqueeze(0).expand({N, F, 3});
    }

    // --- output buffers (world) ---
    auto out_poses = at::zeros({N, F, J, 3}, f64), out_trans = at::zeros({N, F, 3}, f64);
    auto key_frame_mask = at::zeros({F}, at::kBool), path_frame_mask = at::zeros({F}, at::kBool);
    for (int64_t f : config.key_frames) key_frame_mask[f] = true;
    if (path.defined()) {
        const int64_t n = std::min(F, path.size(0));
        path_frame_mask.narrow(0, 0, n).copy_(at::logical_not(at::isnan(path.narrow(0, 0, n)).any(1)));
    }
    const int64_t D = meta.net.feature_dim - meta.contact_channels;  // the representation's features (the sampler adds the rest)
    for (size_t w = 0; w < result.window_starts.size(); ++w) {
        if (cancel && cancel->load()) throw SamplingCancelled();
        const int64_t s = result.window_starts[w];
        const int64_t fresh_from = w == 0 ? 0 : result.seam_frames[w - 1];  // first frame this window writes
        // The window's frame: from its first frame where that is known, else as documented in the header.
        Frame fr;
        {
            at::Tensor heading, origin_xz;
            auto frame_of = [&](const at::Tensor& poses1, const at::Tensor& trans1) {  // (N, J, 3), (N, 3)
                auto pos = forward_kinematics_axis_angle(poses1, trans1, skel).positions;
                heading = facing_angle(pos);
                origin_xz = at::stack({trans1.select(1, 0), trans1.select(1, 2)}, 1);
            };
            if (w > 0) frame_of(out_poses.select(1, s), out_trans.select(1, s));
            else if (K > 0 && config.key_frames[0] == 0)
                frame_of(key_poses[0].unsqueeze(0).expand({N, J, 3}), key_trans[0].unsqueeze(0).expand({N, 3}));
            else if (keep_root) frame_of(src_poses.select(1, 0), src_trans.select(1, 0));
            else if (path.defined() && path.size(0) > 1 && !at::isnan(path[0]).any().item<bool>() &&
                     !at::isnan(path[1]).any().item<bool>()) {
                auto d = path[1] - path[0];
                heading = at::full({N}, std::atan2(d[0].item<double>(), d[1].item<double>()), f64);
                origin_xz = path[0].unsqueeze(0).expand({N, 2});
            } else {
                heading = at::zeros({N}, f64);
                origin_xz = at::zeros({N, 2}, f64);
            }
            fr = frame_from(heading, origin_xz);
        }

        // Known values of this window, first as world poses/trans, then in the window's frame.
        auto win_poses = at::zeros({N, W, J, 3}, f64), win_trans = at::zeros({N, W, 3}, f64);
        auto full_known = at::zeros({W}, at::kBool);  // frames whose every feature is known
        if (edit) {
            win_poses.copy_(src_poses.narrow(1, s, W));
            win_trans.copy_(src_trans.narrow(1, s, W));
        }
        if (w > 0) {
            const int64_t k = fresh_from - s;
            win_poses.narrow(1, 0, k).copy_(out_poses.narrow(1, s, k));
            win_trans.narrow(1, 0, k).copy_(out_trans.narrow(1, s, k));
            full_known.narrow(0, 0, k).fill_(true);
        }
        for (int64_t k = 0; k < K; ++k) {
            const int64_t f = config.key_frames[k];
            if (f < s || f >= s + W || (w > 0 && f < fresh_from)) continue;
            win_poses.select(1, f - s).copy_(key_poses[k].unsqueeze(0).expand({N, J, 3}));
            win_trans.select(1, f - s).copy_(key_trans[k].unsqueeze(0).expand({N, 3}));
            full_known[f - s] = true;
        }
        auto [cp, ct] = to_frame(fr, win_poses, win_trans, false);
        at::Tensor path_known = at::zeros({W}, at::kBool);
        if (path.defined()) {
            const int64_t n = std::max<int64_t>(0, std::min(W, path.size(0) - s));
            if (n > 0) {
                auto seg = path.narrow(0, s, n);
                auto valid = at::logical_not(at::isnan(seg).any(1));
                auto xz = xz_to_frame(fr, at::nan_to_num(seg, 0.0).unsqueeze(0).expand({N, n, 2}));
                auto vmask = valid.unsqueeze(0).unsqueeze(-1);
                ct.narrow(1, 0, n).select(2, 0).copy_(at::where(vmask.squeeze(-1), xz.select(2, 0), ct.narrow(1, 0, n).select(2, 0)));
                ct.narrow(1, 0, n).select(2, 2).copy_(at::where(vmask.squeeze(-1), xz.select(2, 1), ct.narrow(1, 0, n).select(2, 2)));
                path_known.narrow(0, 0, n).copy_(valid);
            }
        }
        auto known = encode(rep, cp.to(at::kFloat), ct.to(at::kFloat), skel);  // (N, W, D)
        auto mask = at::zeros({N, W, D}, at::kFloat);
        mask.index_put_({at::indexing::Slice(), full_known}, 1.0);
        auto set_cols = [&](const std::vector<int64_t>& cols, const at::Tensor& frames) {
            auto c = at::tensor(cols, at::kLong);
            auto m = mask.index_select(2, c);
            m.index_put_({at::indexing::Slice(), frames}, 1.0);
            mask.index_copy_(2, c, m);
        };
        auto path_frames = at::logical_and(path_known, at::logical_not(full_known));
        if (path_frames.any().item<bool>()) set_cols(root_columns(rep, J, true), path_frames);
        if (edit) {
            auto every = at::ones({W}, at::kBool);
            for (int64_t j : config.keep_joints) {
                // jp: the joint's position; rotation representations: its rotation (the pelvis: the root
                // rotation) and, for the pelvis, the root position as well
                set_cols(joint_columns(rep, j), every);
                if (j == 0 && rep != Representation::JP) set_cols(root_columns(rep, J, false), every);
            }
        }

        SampleConfig sc = config.sample;
        sc.frames = W;
        sc.foot_lock = false;  // the whole motion is locked once, below (config.foot_lock)
        sc.first_row = config.sample.first_row + static_cast<uint64_t>(w) * (1ULL << 32);  // windows never share rows
        if (!config.schedule.empty()) {
            sc.labels = config.schedule[0].labels;
            for (const auto& seg : config.schedule)
                if (seg.start_frame <= fresh_from) sc.labels = seg.labels;
        }
        if (mask.sum().item<double>() > 0) {
            sc.known = known;
            sc.known_mask = mask;
        }
        // Progress counts the steps of every window; cancel is polled at each step, not only between windows.
        const int64_t n_windows = static_cast<int64_t>(result.window_starts.size());
        SampleProgress window_progress;
        if (progress)
            window_progress = [&progress, w, n_windows](int64_t done, int64_t total) {
                progress(static_cast<int64_t>(w) * total + done, n_windows * total);
            };
        auto r = sample(model, sc, window_progress, cancel);
        // The model's own completion (before the known values were put back), decoded.
        auto generated = r.unimposed.defined()
                             ? features_to_motions(r.unimposed, rep, skel, meta.fps, {}, sc.ik_refine_iterations, nullptr)
                             : r.motions;
        std::vector<at::Tensor> pw, tw;
        for (const auto& m : generated) {
            pw.push_back(motion_poses(m));
            tw.push_back(motion_trans(m));
        }
        auto gp = at::stack(pw), gt = at::stack(tw);  // (N, W, J, 3), (N, W, 3), canonical
        // Where the completion disagrees with a known frame (the sampler does not fully harmonise
        // the two), the difference is spread over the generated frames instead of left as a jump:
        // root positions linearly between known frames and held after the last one (a rigid shift
        // of what follows), joint rotations linearly between known frames and faded out over
        // kPoseFade frames after the last. Known frames thus come out exactly as given.
        {
            auto anchors = full_known.clone();
            auto root_off = ct - gt;
            auto xz_anchors = at::logical_or(anchors, path_known);
            auto off_y = spread_offsets(root_off.narrow(2, 1, 1), anchors, kHeightFade);
            auto off_xz = spread_offsets(at::stack({root_off.select(2, 0), root_off.select(2, 2)}, 2), xz_anchors, 0);
            gt = gt + at::stack({off_xz.select(2, 0), off_y.select(2, 0), off_xz.select(2, 1)}, 2);
            if (anchors.any().item<bool>()) {
                auto Rk = axis_angle_to_matrix(cp), Rg = axis_angle_to_matrix(gp);
                auto rot_off = matrix_to_axis_angle(at::matmul(Rk, Rg.transpose(-1, -2)));  // (N, W, J, 3)
                auto spread = spread_offsets(rot_off.flatten(2), anchors, kPoseFade).view_as(rot_off);
                gp = matrix_to_axis_angle(at::matmul(axis_angle_to_matrix(spread), Rg));
            }
            for (int64_t j : config.keep_joints) gp.select(2, j).copy_(cp.select(2, j));
            if (keep_root) gt.copy_(ct);
        }
        // Back to the world; only this window's new frames are written.
        auto [wp, wt] = to_frame(fr, gp, gt, true);
        const int64_t n_new = s + W - fresh_from;
        out_poses.narrow(1, fresh_from, n_new).copy_(wp.narrow(1, fresh_from - s, n_new));
        out_trans.narrow(1, fresh_from, n_new).copy_(wt.narrow(1, fresh_from - s, n_new));
    }

    // Feet first, then seams: the seam filter also smooths a lock that starts or ends at a seam.
    if (config.foot_lock && K == 0 && !edit && F >= 2) {
        // The root follows planted feet in long motions; a path gives the root (its shift would also
        // carry on into the path's frames), so there the legs alone are locked.
        if (config.sample.root_follow && !path_frame_mask.any().item<bool>())
            out_trans = root_follow_feet(out_poses, out_trans, skel, meta.fps, config.foot_lock_options.contact);
        out_poses = foot_lock(out_poses, out_trans, skel, meta.fps, config.foot_lock_options).poses;
    }
    smooth_seams(out_poses, out_trans, result.seam_frames, key_frame_mask, path_frame_mask, config.keep_joints, keep_root);
    auto positions = forward_kinematics_axis_angle(out_poses, out_trans, skel).positions;
    const auto& labels = config.schedule.empty() ? config.sample.labels : config.schedule[0].labels;
    for (int64_t n = 0; n < N; ++n)
        result.motions.push_back(motion_from_tensors(out_poses[n], out_trans[n], positions[n], meta.fps, labels, "vmdm sample (controlled)"));
    return result;
}

}  // namespace vmdm
