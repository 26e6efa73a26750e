// Rotation conversions, FK, canonicalisation, the six representations and smoothing.
#include <gtest/gtest.h>

#include <cmath>

#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/representations.h"
#include "vmdm/geometry/rotations.h"
#include "vmdm/geometry/smoothing.h"

using namespace vmdm;

namespace {
constexpr double kPi = 3.14159265358979323846;
const std::vector<RotationFormat> kFormats = {RotationFormat::AxisAngle, RotationFormat::Quaternion,
                                              RotationFormat::Rotation6D, RotationFormat::Matrix,
                                              RotationFormat::EulerXYZ};

at::Tensor to_matrix(const at::Tensor& x, RotationFormat f) { return convert_rotation(x, f, RotationFormat::Matrix); }

// Random rotations plus the edge cases: identity, angles of pi - 1e-4 (about random and coordinate
// axes), exactly pi, and Euler gimbal lock (y = +-pi/2).
at::Tensor test_matrices(at::ScalarType type) {
    at::manual_seed(7);
    auto opts = at::TensorOptions().dtype(at::kDouble);
    std::vector<at::Tensor> parts;
    auto axes = at::randn({64, 3}, opts);
    axes = axes / axes.norm(2, -1, true);
    parts.push_back(axis_angle_to_matrix(axes * at::rand({64, 1}, opts) * kPi));
    parts.push_back(axis_angle_to_matrix(axes.narrow(0, 0, 16) * (kPi - 1e-4)));
    parts.push_back(axis_angle_to_matrix(at::eye(3, opts) * (kPi - 1e-4)));
    parts.push_back(axis_angle_to_matrix(at::eye(3, opts) * kPi));
    parts.push_back(axis_angle_to_matrix(at::zeros({2, 3}, opts)));
    parts.push_back(axis_angle_to_matrix(axes.narrow(0, 0, 8) * 1e-7));
    auto e = at::rand({16, 3}, opts) * 2 * kPi - kPi;
    e.narrow(0, 0, 8).select(1, 1).fill_(kPi / 2);
    e.narrow(0, 8, 8).select(1, 1).fill_(-kPi / 2);
    parts.push_back(euler_xyz_to_matrix(e));
    return at::cat(parts, 0).to(type);
}
}  // namespace

class RotationRoundTrip : public ::testing::TestWithParam<at::ScalarType> {};

TEST_P(RotationRoundTrip, EveryPairAndBack) {
    const auto type = GetParam();
    const double tol = type == at::kDouble ? 1e-6 : 1e-4;
    auto M = test_matrices(type);
    for (auto src : kFormats) {
        auto x = convert_rotation(M, RotationFormat::Matrix, src);
        ASSERT_EQ(x.scalar_type(), type);
        EXPECT_LT((to_matrix(x, src) - M).abs().max().item<double>(), tol) << rotation_format_name(src);
        for (auto dst : kFormats) {
            auto y = convert_rotation(x, src, dst);
            auto back = convert_rotation(y, dst, src);
            const double e1 = (to_matrix(y, dst) - M).abs().max().item<double>();
            const double e2 = (to_matrix(back, src) - M).abs().max().item<double>();
            EXPECT_LT(e1, tol) << rotation_format_name(src) << " -> " << rotation_format_name(dst);
            EXPECT_LT(e2, tol) << rotation_format_name(src) << " -> " << rotation_format_name(dst) << " -> back";
        }
    }
}
INSTANTIATE_TEST_SUITE_P(Dtypes, RotationRoundTrip, ::testing::Values(at::kDouble, at::kFloat));

TEST(Rotations, ClosedFormCases) {
    auto opts = at::TensorOptions().dtype(at::kDouble);
    // 90 degrees about Z maps +X to +Y.
    auto R = axis_angle_to_matrix(at::tensor({0.0, 0.0, kPi / 2}, opts));
    auto v = at::matmul(R, at::tensor({1.0, 0.0, 0.0}, opts));
    EXPECT_NEAR(v[1].item<double>(), 1.0, 1e-12);
    auto q = axis_angle_to_quaternion(at::tensor({0.0, 0.0, kPi / 2}, opts));
    EXPECT_NEAR(q[0].item<double>(), std::cos(kPi / 4), 1e-12);
    EXPECT_NEAR(q[3].item<double>(), std::sin(kPi / 4), 1e-12);
    // Euler XYZ is Rz Ry Rx: (x=90deg) then (z=90deg).
    auto E = euler_xyz_to_matrix(at::tensor({kPi / 2, 0.0, kPi / 2}, opts));
    auto expected = at::matmul(axis_angle_to_matrix(at::tensor({0.0, 0.0, kPi / 2}, opts)),
                               axis_angle_to_matrix(at::tensor({kPi / 2, 0.0, 0.0}, opts)));
    EXPECT_LT((E - expected).abs().max().item<double>(), 1e-12);
    // 6D is the first two rows.
    auto d6 = matrix_to_rotation_6d(expected);
    EXPECT_LT((d6.narrow(0, 0, 3) - expected[0]).abs().max().item<double>(), 1e-15);
    // Matrix to axis-angle at exactly pi keeps the angle.
    auto aa = matrix_to_axis_angle(axis_angle_to_matrix(at::tensor({0.0, kPi, 0.0}, opts)));
    EXPECT_NEAR(aa.norm().item<double>(), kPi, 1e-9);
    // Gimbal lock: x = 0 by convention, the matrix is still reproduced.
    auto lock = matrix_to_euler_xyz(euler_xyz_to_matrix(at::tensor({0.3, kPi / 2, -0.2}, opts)));
    EXPECT_NEAR(lock[0].item<double>(), 0.0, 1e-9);
    EXPECT_NEAR(lock[1].item<double>(), kPi / 2, 1e-7);
}

TEST(Rotations, AnyBatchShape) {
    auto x = at::randn({2, 3, 5, 3}, at::kDouble);
    EXPECT_EQ(axis_angle_to_matrix(x).sizes(), (std::vector<int64_t>{2, 3, 5, 3, 3}));
    EXPECT_EQ(axis_angle_to_quaternion(x.select(0, 0).select(0, 0).select(0, 0)).sizes(), (std::vector<int64_t>{4}));
    EXPECT_EQ(matrix_to_quaternion(at::zeros({0, 3, 3}, at::kFloat)).sizes(), (std::vector<int64_t>{0, 4}));
    EXPECT_EQ(rotation_6d_to_euler_xyz(at::randn({7, 6})).sizes(), (std::vector<int64_t>{7, 3}));
}

TEST(Rotations, BadInputNamesExpectedShape) {
    try {
        axis_angle_to_matrix(at::zeros({5, 4}));
        FAIL() << "no throw";
    } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find("(..., 3)"), std::string::npos) << e.what();
        EXPECT_NE(std::string(e.what()).find("(5, 4)"), std::string::npos) << e.what();
    }
    EXPECT_THROW(quaternion_to_matrix(at::zeros({4}, at::kInt)), std::invalid_argument);
    EXPECT_THROW(rotation_format_from_name("rodrigues"), std::invalid_argument);
}

TEST(Rotations, QuaternionContinuity) {
    auto aa = at::zeros({10, 3}, at::kDouble);
    aa.select(1, 1).copy_(at::linspace(0, 3.0, 10, at::kDouble));
    auto q = axis_angle_to_quaternion(aa);
    auto flips = at::tensor({1., -1., -1., 1., -1., 1., 1., -1., 1., -1.}, at::kDouble).unsqueeze(-1);
    auto fixed = quaternion_continuity(q * flips, 0);
    auto dots = (fixed.narrow(0, 1, 9) * fixed.narrow(0, 0, 9)).sum(-1);
    EXPECT_GT(dots.min().item<double>(), 0.0);
    EXPECT_LT((fixed - q).abs().max().item<double>(), 1e-12);  // first sample kept, the rest follow it
}

// Angles past pi (axis-angle from outside, e.g. a BVH with 270-degree turns) still give w >= 0,
// and the same rotation as the matrix path.
TEST(Rotations, AxisAngleBeyondPiGivesNonNegativeW) {
    auto axis = at::tensor({0.36, -0.48, 0.8}, at::kDouble);
    for (double angle : {0.0, 1.0, M_PI - 1e-6, M_PI + 1e-3, 1.5 * M_PI, 2 * M_PI - 0.1, 3.5 * M_PI, -1.5 * M_PI}) {
        auto aa = axis * angle;
        auto q = axis_angle_to_quaternion(aa);
        EXPECT_GE(q[0].item<double>(), -1e-12) << "angle " << angle;
        EXPECT_NEAR(q.norm().item<double>(), 1.0, 1e-12);
        EXPECT_LT((quaternion_to_matrix(q) - axis_angle_to_matrix(aa)).abs().max().item<double>(), 1e-9) << "angle " << angle;
    }
}

// Degenerate quaternions (all zero, or entries that overflow or underflow a naive norm) give a
// finite axis-angle: the identity for zero, the right rotation for the others.
TEST(Rotations, QuaternionToAxisAngleIsFiniteOnDegenerateInput) {
    auto q = at::tensor({0., 0., 0., 0., 0., 1e-300, 0., 0., 1e200, 1e200, 0., 0.}, at::kDouble).view({3, 4});
    auto aa = quaternion_to_axis_angle(q);
    EXPECT_TRUE(at::isfinite(aa).all().item<bool>()) << aa;
    EXPECT_LT(aa[0].abs().max().item<double>(), 1e-12);                 // identity
    EXPECT_NEAR(aa[1][0].item<double>(), M_PI, 1e-9);                   // 180 degrees about x
    EXPECT_NEAR(aa[2][0].item<double>(), M_PI / 2, 1e-9);               // 90 degrees about x
}

namespace {
// Every conversion (and FK) gets finite gradients at identity and at pi.
void expect_finite_grad(const at::Tensor& x0, at::Tensor (*fn)(const at::Tensor&), const char* name) {
    auto x = x0.clone().requires_grad_(true);
    auto y = fn(x);
    auto w = at::randn(y.sizes(), y.options().requires_grad(false));
    (y * w).sum().backward();
    ASSERT_TRUE(x.grad().defined()) << name;
    EXPECT_TRUE(at::isfinite(x.grad()).all().item<bool>()) << name << " at " << x0;
}
}  // namespace

TEST(Rotations, FiniteGradientsAtIdentityAndPi) {
    auto opts = at::TensorOptions().dtype(at::kDouble);
    auto aa = at::stack({at::zeros({3}, opts), at::tensor({kPi, 0.0, 0.0}, opts), at::tensor({0.0, 0.0, kPi}, opts),
                         at::tensor({kPi - 1e-4, 0.0, 0.0}, opts)});
    auto M = axis_angle_to_matrix(aa);
    auto q = at::stack({at::tensor({1.0, 0.0, 0.0, 0.0}, opts), at::tensor({0.0, 1.0, 0.0, 0.0}, opts),
                        at::tensor({0.0, 0.0, 0.0, 1.0}, opts), at::tensor({-1.0, 0.0, 0.0, 0.0}, opts)});
    auto d6 = matrix_to_rotation_6d(M);
    auto e = at::stack({at::zeros({3}, opts), at::tensor({kPi, 0.0, 0.0}, opts), at::tensor({0.0, 0.0, kPi}, opts),
                        at::tensor({0.1, kPi / 2, 0.2}, opts)});
    for (auto type : {at::kDouble, at::kFloat}) {
        expect_finite_grad(aa.to(type), axis_angle_to_matrix, "axis_angle_to_matrix");
        expect_finite_grad(aa.to(type), axis_angle_to_quaternion, "axis_angle_to_quaternion");
        expect_finite_grad(aa.to(type), axis_angle_to_rotation_6d, "axis_angle_to_rotation_6d");
        expect_finite_grad(aa.to(type), axis_angle_to_euler_xyz, "axis_angle_to_euler_xyz");
        expect_finite_grad(q.to(type), quaternion_to_matrix, "quaternion_to_matrix");
        expect_finite_grad(q.to(type), quaternion_to_axis_angle, "quaternion_to_axis_angle");
        expect_finite_grad(q.to(type), quaternion_to_rotation_6d, "quaternion_to_rotation_6d");
        expect_finite_grad(q.to(type), quaternion_to_euler_xyz, "quaternion_to_euler_xyz");
        expect_finite_grad(M.to(type), matrix_to_axis_angle, "matrix_to_axis_angle");
        expect_finite_grad(M.to(type), matrix_to_quaternion, "matrix_to_quaternion");
        expect_finite_grad(M.to(type), matrix_to_rotation_6d, "matrix_to_rotation_6d");
        expect_finite_grad(M.to(type), matrix_to_euler_xyz, "matrix_to_euler_xyz");
        expect_finite_grad(d6.to(type), rotation_6d_to_matrix, "rotation_6d_to_matrix");
        expect_finite_grad(d6.to(type), rotation_6d_to_axis_angle, "rotation_6d_to_axis_angle");
        expect_finite_grad(d6.to(type), rotation_6d_to_quaternion, "rotation_6d_to_quaternion");
        expect_finite_grad(d6.to(type), rotation_6d_to_euler_xyz, "rotation_6d_to_euler_xyz");
        expect_finite_grad(e.to(type), euler_xyz_to_matrix, "euler_xyz_to_matrix");
        expect_finite_grad(e.to(type), euler_xyz_to_axis_angle, "euler_xyz_to_axis_angle");
        expect_finite_grad(e.to(type), euler_xyz_to_quaternion, "euler_xyz_to_quaternion");
        expect_finite_grad(e.to(type), euler_xyz_to_rotation_6d, "euler_xyz_to_rotation_6d");
    }
}

TEST(Kinematics, RestPoseGivesRestJoints) {
    const auto& s = Skeleton::smpl24();
    auto trans = at::tensor({s.rest_joints[0][0], s.rest_joints[0][1], s.rest_joints[0][2]}, at::kDouble);
    auto fk = forward_kinematics_axis_angle(at::zeros({24, 3}, at::kDouble), trans, s);
    for (int j = 0; j < 24; ++j)
        for (int k = 0; k < 3; ++k) EXPECT_NEAR(fk.positions[j][k].item<double>(), s.rest_joints[j][k], 1e-12);
}

TEST(Kinematics, ClosedFormElbowBend) {
    // Left elbow bent 90 degrees about +Y: the wrist swings from +X towards -Z.
    const auto& s = Skeleton::smpl24();
    auto poses = at::zeros({24, 3}, at::kDouble);
    poses[18][1] = kPi / 2;
    auto fk = forward_kinematics_axis_angle(poses, at::zeros({3}, at::kDouble), s);
    const int elbow = 18, wrist = 20;
    double len = 0;
    for (int k = 0; k < 3; ++k) len += std::pow(s.rest_joints[wrist][k] - s.rest_joints[elbow][k], 2);
    len = std::sqrt(len);
    auto d = fk.positions[wrist] - fk.positions[elbow];
    EXPECT_NEAR(d.norm().item<double>(), len, 1e-12);
    EXPECT_NEAR(d[0].item<double>(), s.rest_joints[wrist][2] - s.rest_joints[elbow][2], 1e-12);  // x' = z
    EXPECT_NEAR(d[2].item<double>(), -(s.rest_joints[wrist][0] - s.rest_joints[elbow][0]), 1e-12);  // z' = -x
}

TEST(Kinematics, BatchedAndDifferentiable) {
    const auto& s = Skeleton::smpl24();
    for (double angle : {0.0, kPi}) {
        auto poses = (at::ones({2, 5, 24, 3}, at::kDouble) * angle / std::sqrt(3.0)).requires_grad_(true);
        auto trans = at::zeros({2, 5, 3}, at::kDouble).requires_grad_(true);
        auto fk = forward_kinematics_axis_angle(poses, trans, s);
        EXPECT_EQ(fk.positions.sizes(), (std::vector<int64_t>{2, 5, 24, 3}));
        EXPECT_EQ(fk.global_rotations.sizes(), (std::vector<int64_t>{2, 5, 24, 3, 3}));
        (fk.positions.square().sum() + fk.global_rotations.sum()).backward();
        EXPECT_TRUE(at::isfinite(poses.grad()).all().item<bool>());
        EXPECT_TRUE(at::isfinite(trans.grad()).all().item<bool>());
        EXPECT_GT(poses.grad().abs().sum().item<double>(), 0.0);
    }
    EXPECT_THROW(forward_kinematics_axis_angle(at::zeros({5, 22, 3}), at::zeros({5, 3}), s), std::invalid_argument);
    EXPECT_THROW(forward_kinematics_axis_angle(at::zeros({5, 24, 3}), at::zeros({4, 3}), s), std::invalid_argument);
}

namespace {
struct RandomMotion {
    at::Tensor poses, trans;
};
RandomMotion random_motion(int64_t F, double max_angle, uint64_t seed) {
    at::manual_seed(seed);
    auto axes = at::randn({F, 24, 3}, at::kDouble);
    axes = axes / axes.norm(2, -1, true);
    auto angles = at::rand({F, 24, 1}, at::kDouble) * max_angle;
    auto trans = at::randn({F, 3}, at::kDouble) * 0.5;
    return {axes * angles, trans};
}
}  // namespace

TEST(Representations, Dims) {
    EXPECT_EQ(feature_dim(Representation::JP, 24), 72);
    EXPECT_EQ(feature_dim(Representation::RP6JR, 24), 150);
    EXPECT_EQ(feature_dim(Representation::RPQJR, 24), 100);
    EXPECT_EQ(feature_dim(Representation::RPAJR, 24), 75);
    EXPECT_EQ(feature_dim(Representation::RPEJR, 24), 75);
    EXPECT_EQ(feature_dim(Representation::RPMJR, 24), 225);
    EXPECT_EQ(feature_dim(Representation::JP, 22), 66);
    EXPECT_EQ(representation_from_name("RP6JR"), Representation::RP6JR);
    EXPECT_THROW(representation_from_name("6d"), std::invalid_argument);
}

TEST(Representations, EncodeDecodeReproducesFK) {
    const auto& s = Skeleton::smpl24();
    auto m = random_motion(16, kPi - 1e-3, 3);
    // include identity and near-pi joints explicitly
    m.poses[0].zero_();
    m.poses[1][5][0] = kPi - 1e-4;
    auto target = forward_kinematics_axis_angle(m.poses, m.trans, s).positions;
    for (auto rep : all_representations()) {
        auto f = encode(rep, m.poses, m.trans, s);
        ASSERT_EQ(f.sizes(), (std::vector<int64_t>{16, feature_dim(rep, 24)})) << representation_name(rep);
        auto d = decode(rep, f, s);
        EXPECT_LT((d.positions - target).abs().max().item<double>(), 1e-5) << representation_name(rep);
        EXPECT_LT((d.trans - m.trans).abs().max().item<double>(), 1e-12) << representation_name(rep);
        if (rep != Representation::JP) {
            auto back = forward_kinematics_axis_angle(d.poses, d.trans, s).positions;
            EXPECT_LT((back - target).abs().max().item<double>(), 1e-5) << representation_name(rep);
        }
    }
    // Batched windows (B, F, ...) too.
    auto fb = encode(Representation::RP6JR, m.poses.view({2, 8, 24, 3}), m.trans.view({2, 8, 3}), s);
    EXPECT_EQ(fb.sizes(), (std::vector<int64_t>{2, 8, 150}));
}

TEST(Representations, QuaternionFeaturesAreContinuous) {
    const auto& s = Skeleton::smpl24();
    auto poses = at::zeros({40, 24, 3}, at::kDouble);
    poses.select(-1, 1).copy_(at::linspace(-3.0, 3.0, 40, at::kDouble).unsqueeze(-1).expand({40, 24}));
    auto f = encode(Representation::RPQJR, poses, at::zeros({40, 3}, at::kDouble), s).view({40, 25, 4});
    auto q = f.narrow(1, 0, 24);
    auto dots = (q.narrow(0, 1, 39) * q.narrow(0, 0, 39)).sum(-1);
    EXPECT_GT(dots.min().item<double>(), 0.0);
}

TEST(Representations, DecodeProjectsNoisyFeatures) {
    const auto& s = Skeleton::smpl24();
    auto m = random_motion(4, 2.0, 5);
    for (auto rep : all_representations()) {
        if (rep == Representation::JP) continue;
        auto f = encode(rep, m.poses, m.trans, s) + 0.01 * at::randn({4, feature_dim(rep, 24)}, at::kDouble);
        auto d = decode(rep, f, s);
        auto RtR = at::matmul(d.local_rotations.transpose(-1, -2), d.local_rotations);
        EXPECT_LT((RtR - at::eye(3, at::kDouble)).abs().max().item<double>(), 1e-9) << representation_name(rep);
        EXPECT_GT(at::linalg_det(d.local_rotations).min().item<double>(), 0.999) << representation_name(rep);
    }
}

TEST(Canonicalize, FrameZeroAtOriginFacingZOnFloor) {
    const auto& s = Skeleton::smpl24();
    auto m = random_motion(8, 0.3, 11);
    // Turn the whole motion to face +X and move it away.
    auto turn = axis_angle_to_matrix(at::tensor({0.0, 1.2, 0.0}, at::kDouble));
    auto root = matrix_to_axis_angle(at::matmul(turn, axis_angle_to_matrix(m.poses.select(1, 0))));
    auto poses = m.poses.clone();
    poses.select(1, 0).copy_(root);
    auto trans = at::matmul(turn, m.trans.unsqueeze(-1)).squeeze(-1) + at::tensor({3.0, 1.0, -2.0}, at::kDouble);
    auto c = canonicalize(poses, trans, s);
    auto p = forward_kinematics_axis_angle(c.poses, c.trans, s).positions;
    EXPECT_NEAR(p[0][0][0].item<double>(), 0.0, 1e-12);
    EXPECT_NEAR(p[0][0][2].item<double>(), 0.0, 1e-12);
    EXPECT_NEAR(facing_angle(p[0]).item<double>(), 0.0, 1e-9);
    auto feet = p.index_select(1, at::tensor({7, 8, 10, 11}, at::kLong)).select(-1, 1);
    EXPECT_NEAR(feet.min().item<double>(), 0.0, 1e-12);
    // The same window without the turn canonicalises to the same motion.
    auto c2 = canonicalize(m.poses, m.trans, s);
    auto p2 = forward_kinematics_axis_angle(c2.poses, c2.trans, s).positions;
    EXPECT_LT((p - p2).abs().max().item<double>(), 1e-9);
    // Positions-only canonicalisation agrees.
    auto pp = canonicalize_positions(forward_kinematics_axis_angle(poses, trans, s).positions);
    EXPECT_LT((pp - p).abs().max().item<double>(), 1e-9);
}

TEST(Smoothing, KernelAndEdges) {
    auto w = gaussian_kernel(2.0);
    EXPECT_EQ(w.size(0), 17);  // radius round(4 sigma) = 8
    EXPECT_NEAR(w.sum().item<double>(), 1.0, 1e-12);
    // A constant signal stays constant (reflection adds nothing from outside).
    auto c = at::full({30, 4}, 2.5, at::kDouble);
    EXPECT_LT((gaussian_smooth(c, 3.0) - 2.5).abs().max().item<double>(), 1e-12);
    // An impulse in the interior spreads into the kernel itself.
    auto imp = at::zeros({41, 1}, at::kDouble);
    imp[20][0] = 1.0;
    auto out = gaussian_smooth(imp, 2.0).squeeze(-1);
    EXPECT_LT((out.narrow(0, 12, 17) - w).abs().max().item<double>(), 1e-12);
    // Reflect mode at the edge: an impulse at frame 0 folds the left half back onto frames 0..r-1.
    auto edge = at::zeros({20, 1}, at::kDouble);
    edge[0][0] = 1.0;
    auto eo = gaussian_smooth(edge, 1.0).squeeze(-1);  // r = 4, taps w[-4..4]
    auto wk = gaussian_kernel(1.0);
    EXPECT_NEAR(eo[0].item<double>(), wk[4].item<double>() + wk[3].item<double>(), 1e-12);  // (a | a): taps 0 and -1
    EXPECT_NEAR(eo[1].item<double>(), wk[5].item<double>() + wk[2].item<double>(), 1e-12);
    // sigma 0 is off; the frame axis is selectable.
    EXPECT_TRUE(gaussian_smooth(imp, 0.0).equal(imp));
    EXPECT_TRUE(gaussian_smooth(imp.t(), 2.0, 1).squeeze(0).allclose(out));
    // Smoothing reduces jitter.
    auto noisy = at::randn({64, 10}, at::kDouble);
    EXPECT_GT(smoothness(gaussian_smooth(noisy, 2.0), 1.0), smoothness(noisy, 1.0));
}

TEST(Smoothness, ClosedForm) {
    auto lin = at::arange(0, 20, at::kDouble).unsqueeze(-1).expand({20, 3}).contiguous();
    EXPECT_NEAR(smoothness(lin, 1.0), 1.0, 1e-12);  // no acceleration
    auto alt = at::ones({20, 2}, at::kDouble);
    alt.narrow(0, 0, 20).index_put_({at::arange(0, 20, 2, at::kLong)}, -1.0);  // -1, 1, -1, ... : |a| = 4
    EXPECT_NEAR(smoothness(alt, 0.5), std::exp(-2.0), 1e-12);
    EXPECT_THROW(smoothness(lin, 0.0), std::invalid_argument);
    EXPECT_THROW(smoothness(lin.narrow(0, 0, 2), 1.0), std::invalid_argument);
}
