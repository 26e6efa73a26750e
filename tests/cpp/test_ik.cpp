// Inverse kinematics: closed-form cases and FK(IK(positions)) on smooth motion.
#include <gtest/gtest.h>

#include "vmdm/geometry/ik.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/rotations.h"

using namespace vmdm;

TEST(IK, RotationBetweenAndKabsch) {
    auto a = at::tensor({1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0}, at::kDouble).view({3, 3});
    auto b = at::tensor({0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0}, at::kDouble).view({3, 3});
    auto R = rotation_between(a, b);
    auto mapped = at::matmul(R, a.unsqueeze(-1)).squeeze(-1);
    EXPECT_LT((mapped - b).abs().max().item<double>(), 1e-12);  // incl. the antiparallel and identical cases
    EXPECT_LT((at::linalg_det(R) - 1).abs().max().item<double>(), 1e-12);
    auto Q = axis_angle_to_matrix(at::tensor({0.3, -1.2, 2.0}, at::kDouble));
    auto u = at::randn({5, 3}, at::kDouble);
    auto v = at::matmul(u, Q.t());
    EXPECT_LT((kabsch_rotation(u, v) - Q).abs().max().item<double>(), 1e-10);
}

TEST(IK, RecoversPositionsOfSmoothMotion) {
    const auto& s = Skeleton::smpl24();
    const int64_t F = 60;
    at::manual_seed(1);
    // Smooth rotations within a human range (the swing-from-parent twist reference is singular only
    // when a bone swings by ~180 degrees away from its rest direction).
    auto base = at::randn({24, 3}, at::kDouble) * 0.3;
    auto speed = at::randn({24, 3}, at::kDouble) * 0.01;
    auto t = at::arange(F, at::kDouble).view({F, 1, 1});
    auto poses = base + speed * t;
    auto trans = at::zeros({F, 3}, at::kDouble);
    trans.select(1, 2).copy_(at::arange(F, at::kDouble) * 0.02);
    auto target = forward_kinematics_axis_angle(poses, trans, s).positions;
    auto ik = inverse_kinematics(target, s);
    EXPECT_LT(ik.residual, 1e-6);
    EXPECT_LT((ik.positions - target).abs().max().item<double>(), 1e-6);
    // No flips: consecutive local rotations stay close where the input moves smoothly.
    auto R = ik.local_rotations;
    auto step = matrix_angle_between(R.narrow(0, 0, F - 1), R.narrow(0, 1, F - 1));
    EXPECT_LT(step.max().item<double>(), 0.3);
}

TEST(IK, DifferentBoneLengthsFitDirections) {
    const auto& s = Skeleton::smpl24();
    auto poses = at::randn({8, 24, 3}, at::kDouble) * 0.5;
    auto target = forward_kinematics_axis_angle(poses, at::zeros({8, 3}, at::kDouble), s).positions;
    auto scaled = target * 1.3;  // a taller body: same directions, longer bones
    auto ik = inverse_kinematics(scaled, s);
    auto dir = [](const at::Tensor& p, int a, int b) {
        auto d = p.select(-2, b) - p.select(-2, a);
        return d / d.norm(2, -1, true);
    };
    for (int j = 1; j < 24; ++j) {
        if (j == 1 || j == 2 || j == 3 || j == 13 || j == 14 || j == 12) continue;  // Kabsch fits (best, not exact)
        auto err = (dir(ik.positions, s.parents[j], j) - dir(scaled, s.parents[j], j)).norm(2, -1).max().item<double>();
        EXPECT_LT(err, 1e-6) << s.names[j];
    }
    EXPECT_GT(ik.residual, 0.01);  // bone lengths differ, reported
    // Refinement lowers the residual further.
    IKOptions opt;
    opt.refine_iterations = 30;
    auto refined = inverse_kinematics(scaled, s, {}, {}, opt);
    EXPECT_LE(refined.residual, ik.residual + 1e-9);
}

#include <cstdlib>
#include <filesystem>
#include <iostream>

#include "vmdm/data/retarget.h"
#include "vmdm/io/bvh.h"

TEST(IK, RetargetedBandaiNamcoClips) {
    namespace fs = std::filesystem;
    fs::path data = std::getenv("VMDM_SHARED") ? fs::path(std::getenv("VMDM_SHARED")) / "data"
                                                : fs::path(VMDM_SOURCE_DIR) / ".." / "shared" / "data";
    auto dir = data / "bandai-namco" / "dataset-1" / "data";
    if (!fs::exists(dir)) GTEST_SKIP() << "SKIPPED: " << dir << " not found (set VMDM_SHARED)";
    const auto& s = Skeleton::smpl24();
    for (const char* clip : {"dataset-1_walk_normal_001.bvh", "dataset-1_dance-short_normal_001.bvh", "dataset-1_kick_normal_001.bvh"}) {
        ASSERT_TRUE(fs::exists(dir / clip)) << clip;
        auto m = retarget_to_smpl(read_bvh((dir / clip).string()), "bandai-namco");
        const int64_t F = m.num_frames;
        auto positions = at::tensor(m.positions, at::kDouble).view({F, 24, 3});
        auto ik = inverse_kinematics(positions, s);
        const double err = (ik.positions - positions).norm(2, -1).mean().item<double>();
        // Rotation jumps where the positions move smoothly: per joint, in frame pairs where the direction
        // of each of its child bones turns by < 10 degrees (a twist about a bone is invisible in positions,
        // so a joint whose bones hardly move must not spin), its world rotation must turn by < 30 degrees.
        auto G = forward_kinematics(ik.local_rotations, ik.trans, s).global_rotations;
        auto step = matrix_angle_between(G.narrow(0, 0, F - 1), G.narrow(0, 1, F - 1)) * (180.0 / M_PI);  // (F-1, 24)
        double worst = 0;
        int worst_joint = -1;
        int64_t checked = 0;
        for (int j = 0; j < 24; ++j) {
            auto smooth = at::ones({F - 1}, at::kBool);
            bool has_child = false;
            for (int c = 0; c < 24; ++c) {
                if (s.parents[c] != j) continue;
                has_child = true;
                auto d = positions.select(1, c) - positions.select(1, j);
                d = d / d.norm(2, -1, true);
                auto turn = at::acos(at::clamp((d.narrow(0, 1, F - 1) * d.narrow(0, 0, F - 1)).sum(-1), -1.0, 1.0)) * (180.0 / M_PI);
                smooth = smooth & (turn < 10.0);
            }
            if (!has_child || smooth.sum().item<int64_t>() == 0) continue;
            checked += smooth.sum().item<int64_t>();
            const double w = step.select(1, j).masked_select(smooth).max().item<double>();
            if (w > worst) worst = w, worst_joint = j;
        }
        std::cout << clip << ": FK(IK) mean joint error " << err * 1000 << " mm; largest rotation step where the bones turn < 10 deg/frame: "
                  << worst << " deg (" << (worst_joint >= 0 ? s.names[worst_joint] : "-") << "), " << checked << " joint-frames checked\n";
        EXPECT_LT(err, 0.005) << clip;
        EXPECT_LT(worst, 30.0) << clip;
    }
}
