#include "vmdm/geometry/foot_lock.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "vmdm/geometry/ik.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/rotations.h"

namespace vmdm {

namespace {
struct Leg {
    int hip, knee, ankle, toe;
};
constexpr Leg kLegs[2] = {{1, 4, 7, 10}, {2, 5, 8, 11}};

at::Tensor unit(const at::Tensor& v) { return v / at::clamp_min(v.norm(2, -1, true), 1e-12); }
double smoothstep(double x) {
    x = std::clamp(x, 0.0, 1.0);
    return x * x * (3.0 - 2.0 * x);
}

void check_inputs(const at::Tensor& poses, const at::Tensor& trans, const Skeleton& s, double fps, const FootLockOptions& o) {
    const int J = s.num_joints();
    const std::string form = "(N, F, " + std::to_string(J) + ", 3) or (F, " + std::to_string(J) + ", 3)";
    detail::check_rotation_input(poses, {J, 3}, "foot_lock(poses)");
    if (poses.dim() != 3 && poses.dim() != 4)
        throw std::invalid_argument("foot_lock(poses): expected shape " + form + ", got " + detail::shape_string(poses.sizes()));
    auto want = poses.sizes().slice(0, poses.dim() - 2).vec();
    want.push_back(3);
    if (!trans.defined() || trans.sizes().vec() != want)
        throw std::invalid_argument("foot_lock(trans): expected shape " + detail::shape_string(want) + " to match poses, got " +
                                    (trans.defined() ? detail::shape_string(trans.sizes()) : std::string("undefined")));
    if (trans.scalar_type() != at::kFloat && trans.scalar_type() != at::kDouble)
        throw std::invalid_argument("foot_lock(trans): expected float32 or float64");
    if (poses.size(-3) < 2) throw std::invalid_argument("foot_lock: expected at least 2 frames, got " + std::to_string(poses.size(-3)));
    if (!std::isfinite(fps) || fps <= 0) throw std::invalid_argument("foot_lock: fps must be finite and > 0, got " + std::to_string(fps));
    bool smpl = J >= 12;
    for (const auto& l : kLegs)
        smpl = smpl && s.parents[l.knee] == l.hip && s.parents[l.ankle] == l.knee && s.parents[l.toe] == l.ankle;
    if (!smpl)
        throw std::invalid_argument("foot_lock: expected an SMPL-ordered skeleton (hips 1/2, knees 4/5, ankles 7/8, toes 10/11), got " +
                                    std::to_string(J) + " joints");
    if (!(o.contact.max_height > 0) || !(o.contact.max_vertical_speed > 0) || !(o.max_speed > 0) || o.min_frames < 1 || o.blend_frames < 0)
        throw std::invalid_argument(
            "foot_lock: expected max_height > 0, max_vertical_speed > 0, max_speed > 0, min_frames >= 1, blend_frames >= 0");
    if (!at::isfinite(poses).all().item<bool>() || !at::isfinite(trans).all().item<bool>())
        throw std::invalid_argument("foot_lock: poses and trans must be finite");
}

// Contact segments of one toe track and the horizontal offsets (F, 2) that pin them. xz (F, 2),
// contact flags and horizontal speed (F). Returns the number of segments; marks `locked`.
int64_t pin_offsets(at::TensorAccessor<double, 2> xz, at::TensorAccessor<bool, 1> contact, at::TensorAccessor<double, 1> speed,
                    const FootLockOptions& o, at::TensorAccessor<double, 2> offset, at::TensorAccessor<bool, 1> locked) {
    const int64_t F = xz.size(0), B = o.blend_frames;
    std::vector<double> nx(F, 0.0), nz(F, 0.0), wsum(F, 0.0);
    int64_t segments = 0;
    auto lockable = [&](int64_t t) { return contact[t] && speed[t] < o.max_speed; };
    for (int64_t s = 0; s < F;) {
        if (!lockable(s)) {
            ++s;
            continue;
        }
        int64_t e = s;
        while (e + 1 < F && lockable(e + 1)) ++e;
        if (e - s + 1 >= o.min_frames) {
            ++segments;
            // Pin at the weighted mean position, stiller frames counting more: the mean minimises the
            // squared correction over the segment (smaller leg changes, fewer out-of-reach targets than
            // pinning at the start, which puts the whole slide at the lift-off) and the weights favour
            // the frames where the foot really stands.
            double px = 0, pz = 0, w = 0;
            for (int64_t t = s; t <= e; ++t) {
                const double wt = o.max_speed - speed[t] + 1e-9;
                px += wt * xz[t][0], pz += wt * xz[t][1], w += wt;
            }
            px /= w, pz /= w;
            for (int64_t t = std::max<int64_t>(0, s - B); t <= std::min(F - 1, e + B); ++t) {
                if (t >= s && t <= e) {
                    locked[t] = true;
                    offset[t][0] = px - xz[t][0], offset[t][1] = pz - xz[t][1];
                    continue;
                }
                // Outside: fade the offset of the nearest locked frame with the distance to it. (Fading
                // towards the pin itself would drag a toe that is already swinging back to it.)
                const int64_t edge = t < s ? s : e;
                const double wt = smoothstep(1.0 - static_cast<double>(std::abs(t - edge)) / static_cast<double>(B + 1));
                nx[t] += wt * (px - xz[edge][0]), nz[t] += wt * (pz - xz[edge][1]), wsum[t] += wt;
            }
        }
        s = e + 1;
    }
    // Two segments' fades may overlap in a short swing: where their weights add up to more than one,
    // average them (stays continuous and no larger than either offset).
    for (int64_t t = 0; t < F; ++t)
        if (!locked[t] && wsum[t] > 0) {
            const double n = std::max(1.0, wsum[t]);
            offset[t][0] = nx[t] / n, offset[t][1] = nz[t] / n;
        }
    return segments;
}

// Mean horizontal toe speed between consecutive locked frames: toes (N, F, 2, 3), locked (N, F, 2).
double locked_slide(const at::Tensor& toes, const at::Tensor& locked, double fps) {
    const int64_t F = toes.size(1);
    auto xz = toes.index_select(-1, at::tensor({0, 2}, at::kLong));
    auto speed = (xz.narrow(1, 1, F - 1) - xz.narrow(1, 0, F - 1)).norm(2, -1) * fps;
    auto pairs = locked.narrow(1, 1, F - 1).logical_and(locked.narrow(1, 0, F - 1));
    return pairs.any().item<bool>() ? speed.masked_select(pairs).mean().item<double>() : 0.0;
}
}  // namespace

FootLockResult foot_lock(const at::Tensor& poses_in, const at::Tensor& trans_in, const Skeleton& skeleton, double fps,
                         const FootLockOptions& o, const at::Tensor& contacts_in) {
    check_inputs(poses_in, trans_in, skeleton, fps, o);
    const bool single = poses_in.dim() == 3;
    if (contacts_in.defined()) {
        auto want = poses_in.sizes().vec();
        want.pop_back(), want.back() = 4;  // (..., F, 4)
        if (contacts_in.sizes() != at::IntArrayRef(want))
            throw std::invalid_argument("foot_lock(contacts): expected shape " + detail::shape_string(want) +
                                        " (left/right ankle, left/right toe), got " + detail::shape_string(contacts_in.sizes()));
    }
    auto poses = single ? poses_in.unsqueeze(0) : poses_in;
    auto trans = single ? trans_in.unsqueeze(0) : trans_in;
    const auto dtype = poses.scalar_type();
    const auto device = poses.device();
    // Geometry in float64 on the CPU: the detection loop reads values one by one, and the locked toe
    // should be still to well below a millimetre.
    auto P = poses.detach().to(at::kCPU, at::kDouble);
    auto T = trans.detach().to(at::kCPU, at::kDouble);
    const int64_t N = P.size(0), F = P.size(1);
    auto fk = forward_kinematics_axis_angle(P, T, skeleton);
    auto pos = fk.positions, G = fk.global_rotations;

    // Contacts (the one rule, or the given ones) and pins, per motion and foot.
    auto contact = (contacts_in.defined() ? (single ? contacts_in.unsqueeze(0) : contacts_in).to(at::kCPU).to(at::kBool)
                                          : foot_contacts(pos, fps, o.contact, "foot_lock"))
                       .narrow(2, 2, 2)
                       .contiguous();                                                     // toes (N, F, 2)
    auto toes = pos.index_select(2, at::tensor({kLegs[0].toe, kLegs[1].toe}, at::kLong));  // (N, F, 2, 3)
    auto xz = toes.index_select(-1, at::tensor({0, 2}, at::kLong)).contiguous();         // (N, F, 2, 2)
    // Central differences (one-sided at the ends): a frame's speed sees both its neighbours.
    auto padded = at::cat({xz.narrow(1, 0, 1), xz, xz.narrow(1, F - 1, 1)}, 1);
    auto step = at::full({F}, 2.0, at::kDouble);
    step[0] = step[F - 1] = 1.0;
    auto speed = ((padded.narrow(1, 2, F) - padded.narrow(1, 0, F)).norm(2, -1) * fps / step.view({1, F, 1})).contiguous();
    auto offset = at::zeros({N, F, 2, 2}, at::kDouble);
    auto locked = at::zeros({N, F, 2}, at::kBool);
    FootLockResult r;
    for (int64_t n = 0; n < N; ++n)
        for (int side = 0; side < 2; ++side) {
            auto track = xz.select(0, n).select(1, side).contiguous();
            auto c = contact.select(0, n).select(1, side).contiguous(), v = speed.select(0, n).select(1, side).contiguous();
            auto off = at::zeros({F, 2}, at::kDouble);
            auto lk = at::zeros({F}, at::kBool);
            r.contacts += pin_offsets(track.accessor<double, 2>(), c.accessor<bool, 1>(), v.accessor<double, 1>(), o,
                                      off.accessor<double, 2>(), lk.accessor<bool, 1>());
            offset.select(0, n).select(1, side).copy_(off);
            locked.select(0, n).select(1, side).copy_(lk);
        }

    // Two-bone IK per leg, batched over motions and frames.
    auto rest = skeleton_offsets(skeleton, P.options());
    auto out_poses = poses.detach().clone();
    for (int side = 0; side < 2; ++side) {
        const auto& leg = kLegs[side];
        auto d = offset.select(2, side);                                          // (N, F, 2)
        auto active = d.abs().sum(-1) > 0;                                         // frames the lock touches
        if (!active.any().item<bool>()) continue;
        auto shift = at::stack({d.select(-1, 0), at::zeros_like(d.select(-1, 0)), d.select(-1, 1)}, -1);
        auto H = pos.select(2, leg.hip), K = pos.select(2, leg.knee), A = pos.select(2, leg.ankle);
        auto target = A + shift;  // the ankle moves with the toe: the foot keeps its orientation
        const double l1 = rest[leg.knee].norm().item<double>(), l2 = rest[leg.ankle].norm().item<double>();
        auto to = target - H;
        auto dist = to.norm(2, -1, true);
        auto u = unit(to);
        // Out of reach (or folded beyond the shortest reach): the nearest reachable point on the line
        // hip -> target. Slightly short of straight so the bend direction stays defined.
        const double lo = std::abs(l1 - l2) + 1e-6, hi = (l1 + l2) * (1.0 - 1e-6);
        r.clamped_frames += ((dist.squeeze(-1) > hi).logical_or(dist.squeeze(-1) < lo)).logical_and(active).sum().item<int64_t>();
        auto dc = dist.clamp(lo, hi);
        // Pole: the current knee, perpendicular to hip -> target; the knee's forward axis stands in for
        // a leg straight along that line, where the current knee gives no direction.
        auto Gk = G.select(2, leg.knee);
        auto perp = [&](const at::Tensor& v) { return v - (v * u).sum(-1, true) * u; };
        auto pole = perp(K - H), forward = perp(Gk.select(-1, 2));
        pole = unit(at::where(pole.norm(2, -1, true) > 1e-6, pole, forward));
        auto along = (l1 * l1 - l2 * l2 + dc * dc) / (2.0 * dc);  // law of cosines
        auto K2 = H + along * u + at::sqrt(at::clamp_min(l1 * l1 - along * along, 0.0)) * pole;
        auto A2 = H + dc * u;
        // Swings (smallest rotations keep each bone's twist): thigh onto the new knee, then shin onto
        // the new ankle; the ankle's local rotation undoes both, so its world orientation stays.
        auto Ra = rotation_between(K - H, K2 - H);
        auto Gh2 = at::matmul(Ra, G.select(2, leg.hip));
        auto Gk1 = at::matmul(Ra, Gk);
        auto Rb = rotation_between(at::matmul(Ra, (A - K).unsqueeze(-1)).squeeze(-1), A2 - K2);
        auto Gk2 = at::matmul(Rb, Gk1);
        auto Gp = G.select(2, skeleton.parents[leg.hip]);
        const std::array<std::pair<int, at::Tensor>, 3> changed = {{
            {leg.hip, at::matmul(Gp.transpose(-1, -2), Gh2)},
            {leg.knee, at::matmul(Gh2.transpose(-1, -2), Gk2)},
            {leg.ankle, at::matmul(Gk2.transpose(-1, -2), G.select(2, leg.ankle))},
        }};
        // Frames without an offset keep their input poses bit for bit.
        auto keep = active.unsqueeze(-1).to(device);
        for (const auto& [j, Lj] : changed) {
            auto orig = out_poses.select(2, j);
            orig.copy_(at::where(keep, matrix_to_axis_angle(Lj).to(device, dtype), orig));
        }
    }
    r.poses = out_poses;
    r.trans = trans.detach().clone();
    r.positions = forward_kinematics_axis_angle(r.poses, r.trans, skeleton).positions;
    r.contact = locked.to(device);
    auto new_toes = r.positions.detach().to(at::kCPU, at::kDouble).index_select(2, at::tensor({kLegs[0].toe, kLegs[1].toe}, at::kLong));
    r.mean_toe_slide_before = locked_slide(toes, locked, fps);
    r.mean_toe_slide_after = locked_slide(new_toes, locked, fps);
    if (single) {
        r.poses = r.poses.squeeze(0), r.trans = r.trans.squeeze(0), r.positions = r.positions.squeeze(0), r.contact = r.contact.squeeze(0);
    }
    return r;
}

at::Tensor root_follow_feet(const at::Tensor& poses_in, const at::Tensor& trans_in, const Skeleton& skeleton, double fps,
                            const FootContactRule& rule, const at::Tensor& contacts_in, const at::Tensor& weight_in) {
    FootLockOptions checked;
    checked.contact = rule;
    check_inputs(poses_in, trans_in, skeleton, fps, checked);
    const bool single = poses_in.dim() == 3;
    auto P = (single ? poses_in.unsqueeze(0) : poses_in).detach().to(at::kCPU, at::kDouble);
    auto T = (single ? trans_in.unsqueeze(0) : trans_in).detach().to(at::kCPU, at::kDouble);
    const int64_t N = P.size(0), F = P.size(1);
    auto pos = forward_kinematics_axis_angle(P, T, skeleton).positions;
    at::Tensor contact;
    if (contacts_in.defined()) {
        contact = (single ? contacts_in.unsqueeze(0) : contacts_in).to(at::kCPU).to(at::kBool);
        if (contact.sizes() != at::IntArrayRef({N, F, 4}))
            throw std::invalid_argument("root_follow_feet(contacts): expected shape " + detail::shape_string({N, F, 4}) +
                                        " for these poses, got " + detail::shape_string(contacts_in.sizes()));
    } else {
        contact = foot_contacts(pos, fps, rule, "root_follow_feet");
    }
    auto w = at::ones({N, F}, at::kDouble);
    if (weight_in.defined()) {
        auto given = weight_in.to(at::kCPU, at::kDouble);
        if (given.dim() == 1 && given.size(0) == F) given = given.unsqueeze(0).expand({N, F});
        if (given.sizes() != at::IntArrayRef({N, F}))
            throw std::invalid_argument("root_follow_feet(weight): expected shape (F) or (N, F) = " + detail::shape_string({N, F}) +
                                        ", got " + detail::shape_string(weight_in.sizes()));
        w = given.clamp(0.0, 1.0);
    }
    auto toes = pos.index_select(2, at::tensor({kLegs[0].toe, kLegs[1].toe}, at::kLong)).index_select(-1, at::tensor({0, 2}, at::kLong));
    auto c = contact.narrow(2, 2, 2).to(at::kDouble);                  // (N, F, 2) toes
    auto both = c.narrow(1, 1, F - 1) * c.narrow(1, 0, F - 1);           // planted over t-1 -> t
    auto step = toes.narrow(1, 1, F - 1) - toes.narrow(1, 0, F - 1);     // (N, F-1, 2, 2)
    auto count = both.sum(-1, true);                                     // (N, F-1, 1)
    auto drift = (step * both.unsqueeze(-1)).sum(2) / count.clamp_min(1.0);  // mean over planted toes (N, F-1, 2)
    drift = drift * w.narrow(1, 1, F - 1).unsqueeze(-1);
    auto shift = at::cat({at::zeros({N, 1, 2}, at::kDouble), -drift.cumsum(1)}, 1);  // (N, F, 2)
    auto out = T.clone();
    out.select(-1, 0).add_(shift.select(-1, 0));
    out.select(-1, 2).add_(shift.select(-1, 1));
    out = out.to(trans_in.device(), trans_in.scalar_type());
    return single ? out.squeeze(0) : out;
}

}  // namespace vmdm
