#include "vmdm/geometry/ik.h"

#include <ATen/core/grad_mode.h>  // at::NoGradGuard (not reached through ATen.h in LibTorch 2.x)
#include <array>
#include <cmath>
#include <stdexcept>
#include <string>

#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/rotations.h"

namespace vmdm {

namespace {
at::Tensor unit(const at::Tensor& v) { return v / at::clamp_min(v.norm(2, -1, true), 1e-12); }

// The smallest swing from a reference direction is singular when the bone points opposite to it,
// where the twist about the bone can turn by large amounts between frames. For the hinge joints the
// reference is therefore the bone half-bent in its natural direction (elbows 75 degrees forward,
// knees 60 degrees backward), which moves that singularity to a hyper-extension no body reaches.
std::vector<at::Tensor> mid_range_references(const Skeleton& skeleton, const at::TensorOptions& opts) {
    std::vector<at::Tensor> out(skeleton.num_joints());
    const double deg = M_PI / 180.0;
    const std::vector<std::pair<std::string, std::array<double, 3>>> hinges = {
        {"left_elbow", {0, -75 * deg, 0}}, {"right_elbow", {0, 75 * deg, 0}},
        {"left_knee", {60 * deg, 0, 0}},   {"right_knee", {60 * deg, 0, 0}}};
    for (const auto& [name, aa] : hinges)
        for (int j = 0; j < skeleton.num_joints(); ++j)
            if (skeleton.names[j] == name)
                out[j] = axis_angle_to_matrix(at::tensor(std::vector<double>(aa.begin(), aa.end()), at::kDouble)).to(opts);
    return out;
}
// Frame-by-frame twist continuity for one joint: G (..., F, 3, 3) world rotations, axis (..., F, 3)
// unit bone directions. Returns G with each frame turned about its bone axis towards the previous
// (already adjusted) frame.
at::Tensor continuous_twist(const at::Tensor& G, const at::Tensor& axis, double twist_return) {
    const int64_t F = G.size(-3);
    std::vector<at::Tensor> out{G.select(-3, 0)};
    for (int64_t f = 1; f < F; ++f) {
        auto A = G.select(-3, f);
        auto a = axis.select(-2, f);
        auto q = matrix_to_quaternion(at::matmul(out.back(), A.transpose(-1, -2)));  // A -> previous, w >= 0
        auto along = (q.narrow(-1, 1, 3) * a).sum(-1, true);
        auto phi = 2.0 * at::atan2(along, q.narrow(-1, 0, 1)) * (1.0 - twist_return);
        out.push_back(at::matmul(axis_angle_to_matrix(a * phi), A));
    }
    return at::stack(out, -3);
}
}  // namespace

at::Tensor rotation_between(const at::Tensor& a_in, const at::Tensor& b_in) {
    auto a = unit(a_in), b = unit(b_in);
    auto c = (a * b).sum(-1, true);
    auto axis = at::linalg_cross(a, b, -1);
    // Half-way quaternion (1 + a.b, a x b), normalised; degenerate only when b = -a.
    auto q = at::cat({1.0 + c, axis}, -1);
    auto opposite = (1.0 + c) < 1e-9;
    if (opposite.any().item<bool>()) {
        // Any axis perpendicular to a: cross with the coordinate axis least aligned with a.
        auto ex = at::zeros_like(a);
        ex.select(-1, 0).fill_(1.0);
        auto ey = at::zeros_like(a);
        ey.select(-1, 1).fill_(1.0);
        auto pick = (a.select(-1, 0).abs() < 0.9).unsqueeze(-1);
        auto perp = unit(at::linalg_cross(a, at::where(pick, ex, ey), -1));
        q = at::where(opposite, at::cat({at::zeros_like(c), perp}, -1), q);
    }
    return quaternion_to_matrix(q);
}

at::Tensor kabsch_rotation(const at::Tensor& u, const at::Tensor& v, const at::Tensor& weights) {
    auto vw = weights.defined() ? v * weights.unsqueeze(-1) : v;
    auto H = at::matmul(vw.transpose(-1, -2), u);  // sum_k w v_k u_k^T, (..., 3, 3)
    auto [U, S, Vh] = at::linalg_svd(H, false);
    auto d = at::sign(at::linalg_det(at::matmul(U, Vh)));
    d = at::where(d == 0, at::ones_like(d), d);
    auto diag = at::stack({at::ones_like(d), at::ones_like(d), d}, -1);
    return at::matmul(U * diag.unsqueeze(-2), Vh);
}

IKResult inverse_kinematics(const at::Tensor& positions, const Skeleton& skeleton, const std::vector<bool>& has_target_in,
                            const at::Tensor& hints, const IKOptions& options) {
    const int J = skeleton.num_joints();
    detail::check_rotation_input(positions, {J, 3}, "inverse_kinematics(positions)");
    if (hints.defined()) detail::check_rotation_input(hints, {J, 3, 3}, "inverse_kinematics(hints)");
    std::vector<bool> has_target = has_target_in.empty() ? std::vector<bool>(J, true) : has_target_in;
    if (static_cast<int>(has_target.size()) != J || !has_target[0])
        throw std::invalid_argument("inverse_kinematics: has_target needs one entry per joint and the root must have a target");
    auto P = positions.detach();
    auto opts = P.options();
    auto rest = skeleton_offsets(skeleton, opts);  // (J, 3)
    std::vector<std::vector<int>> kids(J);
    for (int j = 1; j < J; ++j)
        if (has_target[j]) kids[skeleton.parents[j]].push_back(j);

    std::vector<int64_t> mat_shape = P.sizes().slice(0, P.dim() - 2).vec();
    mat_shape.push_back(3);
    mat_shape.push_back(3);
    auto identity = at::eye(3, opts).expand(mat_shape);
    std::vector<at::Tensor> G(J), L(J);
    const auto mid = mid_range_references(skeleton, opts);
    for (int j = 0; j < J; ++j) {
        const int p = skeleton.parents[j];
        const auto& Gp = p < 0 ? identity : G[p];
        auto ref = hints.defined() ? hints.select(-3, j) : (mid[j].defined() ? at::matmul(Gp, mid[j]) : Gp);
        const auto& k = kids[j];
        auto Pj = P.select(-2, j);
        if (k.size() >= 2) {
            auto idx = at::tensor(std::vector<int64_t>(k.begin(), k.end()), at::kLong).to(P.device());
            auto v = unit(P.index_select(-2, idx) - Pj.unsqueeze(-2));  // (..., K, 3)
            auto u = unit(rest.index_select(0, idx)).expand_as(v);
            G[j] = kabsch_rotation(u, v);
        } else if (k.size() == 1) {
            auto a = at::matmul(ref, unit(rest[k[0]]));
            auto b = unit(P.select(-2, k[0]) - Pj);
            G[j] = at::matmul(rotation_between(a, b), ref);
            if (!hints.defined() && options.temporal_twist && P.dim() >= 3 && P.size(-3) > 1)
                G[j] = continuous_twist(G[j], b, options.twist_return);
        } else {
            G[j] = ref;
        }
        L[j] = at::matmul(Gp.transpose(-1, -2), G[j]);
    }
    IKResult out;
    out.local_rotations = at::stack(L, -3);
    out.trans = P.select(-2, 0);
    out.poses = matrix_to_axis_angle(out.local_rotations);
    std::vector<int64_t> target_idx;
    for (int j = 0; j < J; ++j)
        if (has_target[j]) target_idx.push_back(j);
    auto tidx = at::tensor(target_idx, at::kLong).to(P.device());
    auto error = [&](const at::Tensor& q) {
        return (forward_kinematics_axis_angle(q, out.trans, skeleton).positions - P).index_select(-2, tidx).norm(2, -1).mean();
    };
    if (options.refine_iterations > 0) {
        // Plain Adam on the axis-angle poses through FK (no torch::optim: keeps this TU light).
        auto q = out.poses.clone().requires_grad_(true);
        auto m = at::zeros_like(q), v = at::zeros_like(q);
        const double b1 = 0.9, b2 = 0.999;
        for (int it = 1; it <= options.refine_iterations; ++it) {
            auto loss = (forward_kinematics_axis_angle(q, out.trans, skeleton).positions - P)
                            .index_select(-2, tidx).square().sum(-1).mean();
            loss.backward();
            at::NoGradGuard no_grad;
            auto g = q.grad().clone();
            q.mutable_grad().zero_();
            m = b1 * m + (1 - b1) * g;
            v = b2 * v + (1 - b2) * g * g;
            auto mh = m / (1 - std::pow(b1, it)), vh = v / (1 - std::pow(b2, it));
            q.sub_(options.refine_lr * mh / (at::sqrt(vh) + 1e-12));
        }
        out.poses = q.detach();
        out.local_rotations = axis_angle_to_matrix(out.poses);
    }
    out.positions = forward_kinematics_axis_angle(out.poses, out.trans, skeleton).positions;
    out.residual = error(out.poses).item<double>();
    return out;
}

}  // namespace vmdm
