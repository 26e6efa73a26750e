// Foot locking: sliding stance toes are pinned, only the leg chains change, and bad input is refused.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <functional>
#include <iostream>
#include <string>

#include "vmdm/data/retarget.h"
#include "vmdm/eval/metrics.h"
#include "vmdm/geometry/contacts.h"
#include "vmdm/geometry/foot_lock.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/rotations.h"
#include "vmdm/io/bvh.h"
#include "test_support.h"

namespace fs = std::filesystem;
using namespace vmdm;
using vmdm::test::shared_data;

namespace {
const int64_t kLegJoints[] = {1, 2, 4, 5, 7, 8};        // rotations foot_lock may change
const int64_t kMovedJoints[] = {4, 5, 7, 8, 10, 11};    // positions it may change

// Walking-like motion at 30 fps: each leg alternates stance (fixed, slightly bent pose) and a swing
// (hip flexes, knee bends, toe lifted ~20 cm), while the pelvis creeps forward `creep` metres per
// second, so a stance toe slides with it. Spine, arms and the pelvis' yaw move all the time.
std::pair<at::Tensor, at::Tensor> walking(int64_t F = 60, double creep = 0.1, double hip = -0.15, double knee = 0.3) {
    auto poses = at::zeros({F, 24, 3}, at::kDouble);
    auto trans = at::zeros({F, 3}, at::kDouble);
    auto swing = [](int64_t t, int64_t start, int64_t len) {
        return t >= start && t < start + len ? std::sin(M_PI * double(t - start) / double(len)) : 0.0;
    };
    for (int64_t t = 0; t < F; ++t) {
        const double sl = swing(t, 30, 15), sr = swing(t, 8, 15) + swing(t, 53, 15);
        poses[t][1][0] = hip - 0.6 * sl, poses[t][4][0] = knee + 1.2 * sl, poses[t][7][0] = -0.15;
        poses[t][2][0] = hip - 0.6 * sr, poses[t][5][0] = knee + 1.2 * sr, poses[t][8][0] = -0.15;
        poses[t][0][1] = 0.05 * std::sin(t / 10.0);
        poses[t][3][0] = 0.1 * std::sin(t / 5.0);
        poses[t][16][2] = -1.2 + 0.2 * std::sin(t / 7.0), poses[t][17][2] = 1.2 + 0.2 * std::cos(t / 7.0);
        poses[t][15][1] = 0.3 * std::sin(t / 9.0);
        trans[t][1] = 0.9, trans[t][2] = creep * double(t) / 30.0;
    }
    return {poses, trans};
}

at::Tensor toe_xz(const at::Tensor& positions) {  // (..., F, J, 3) -> (..., F, 2, 2)
    return positions.index_select(-2, at::tensor({10, 11}, at::kLong)).index_select(-1, at::tensor({0, 2}, at::kLong));
}

// Largest horizontal distance of a toe from where it was at the start of its locked segment, over
// every locked frame: positions (F, J, 3), contact (F, 2).
double max_locked_drift(const at::Tensor& positions, const at::Tensor& contact) {
    auto xz = toe_xz(positions);
    auto c = contact.accessor<bool, 2>();
    double worst = 0;
    for (int side = 0; side < 2; ++side)
        for (int64_t t = 0, start = -1; t < contact.size(0); ++t) {
            if (!c[t][side]) {
                start = -1;
                continue;
            }
            if (start < 0) start = t;
            worst = std::max(worst, (xz[t][side] - xz[start][side]).norm().item<double>());
        }
    return worst;
}

// Knee flexion: the angle between thigh and shin, degrees (..., F).
at::Tensor knee_angle(const at::Tensor& p, int hip, int knee, int ankle) {
    auto a = p.select(-2, hip) - p.select(-2, knee), b = p.select(-2, ankle) - p.select(-2, knee);
    return at::acos(at::clamp((a * b).sum(-1) / (a.norm(2, -1) * b.norm(2, -1)), -1.0, 1.0)) * (180.0 / M_PI);
}

void expect_error(const std::function<void()>& fn, const std::string& needle) {
    try {
        fn();
        ADD_FAILURE() << "no exception; expected one mentioning '" << needle << "'";
    } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
}
}  // namespace

TEST(FootLock, PinsASlidingStanceToeAndTouchesOnlyTheLegs) {
    const auto& s = Skeleton::smpl24();
    auto [poses, trans] = walking();
    auto before = forward_kinematics_axis_angle(poses, trans, s).positions;
    auto r = foot_lock(poses, trans, s, 30.0);
    ASSERT_EQ(r.poses.sizes(), poses.sizes());
    ASSERT_EQ(r.contact.sizes(), (std::vector<int64_t>{60, 2}));
    EXPECT_GE(r.contacts, 3);  // left: one long stance and one short; right: two or three
    // Both stance feet slid with the pelvis before (5 cm in the left's 30-frame stance)...
    EXPECT_GT(max_locked_drift(before, r.contact), 0.03);
    EXPECT_GT(r.mean_toe_slide_before, 0.05);
    // ...and stand still now, at their old height.
    EXPECT_LT(max_locked_drift(r.positions, r.contact), 0.002);
    EXPECT_LT(r.mean_toe_slide_after, 1e-3);
    auto toe_y = [](const at::Tensor& p) { return p.index_select(-2, at::tensor({10, 11}, at::kLong)).select(-1, 1); };
    EXPECT_LT((toe_y(r.positions) - toe_y(before)).abs().max().item<double>(), 1e-9);
    EXPECT_EQ(r.clamped_frames, 0);
    // Everything outside the leg chains is bit-for-bit the input.
    EXPECT_TRUE(at::equal(r.trans, trans));
    for (int64_t j = 0; j < 24; ++j) {
        const bool leg = std::find(std::begin(kLegJoints), std::end(kLegJoints), j) != std::end(kLegJoints);
        const bool moved = std::find(std::begin(kMovedJoints), std::end(kMovedJoints), j) != std::end(kMovedJoints);
        if (!leg) EXPECT_TRUE(at::equal(r.poses.select(1, j), poses.select(1, j))) << "pose of joint " << j;
        if (!moved) EXPECT_TRUE(at::equal(r.positions.select(1, j), before.select(1, j))) << "position of joint " << j;
    }
    // The legs did change, and the ankles kept their world orientation (the foot does not tilt).
    EXPECT_FALSE(at::equal(r.poses.select(1, 4), poses.select(1, 4)));
    auto G0 = forward_kinematics_axis_angle(poses, trans, s).global_rotations;
    auto G1 = forward_kinematics_axis_angle(r.poses, r.trans, s).global_rotations;
    for (int j : {7, 8, 10, 11}) EXPECT_LT(matrix_angle_between(G0.select(1, j), G1.select(1, j)).max().item<double>(), 1e-6) << j;
}

TEST(FootLock, BatchedBoneLengthsAndUnreachableTargets) {
    const auto& s = Skeleton::smpl24();
    // A straight-legged shuffle: the stance foot slides 0.4 m/s for a second, so the pinned toe is
    // out of a straight leg's reach at both ends of the stance.
    auto [p0, t0] = walking(60, 0.1);
    auto [p1, t1] = walking(60, 0.4, 0.0, 0.0);
    auto poses = at::stack({p0, p1}), trans = at::stack({t0, t1});
    auto r = foot_lock(poses, trans, s, 30.0);
    ASSERT_EQ(r.poses.sizes(), poses.sizes());
    EXPECT_TRUE(at::isfinite(r.poses).all().item<bool>());
    EXPECT_TRUE(at::isfinite(r.positions).all().item<bool>());
    EXPECT_GT(r.clamped_frames, 0);
    // Positions are FK of the result: every bone keeps its rest length.
    auto rest = skeleton_offsets(s, r.positions.options());
    for (int j = 1; j < 24; ++j) {
        auto len = (r.positions.select(-2, j) - r.positions.select(-2, s.parents[j])).norm(2, -1);
        EXPECT_LT((len - rest[j].norm()).abs().max().item<double>(), 1e-9) << s.names[j];
    }
    // Clamped, the stance toe still slides much less than before, and no worse than a hard pin allows.
    auto alone = foot_lock(p1, t1, s, 30.0);
    EXPECT_GT(alone.clamped_frames, 0);
    EXPECT_LT(alone.mean_toe_slide_after, 0.5 * alone.mean_toe_slide_before);
    // The batch is the motions one by one.
    auto first = foot_lock(p0, t0, s, 30.0);
    EXPECT_TRUE(at::allclose(r.poses[0], first.poses, 0, 1e-12));
    EXPECT_TRUE(at::allclose(r.poses[1], alone.poses, 0, 1e-12));
    EXPECT_EQ(r.contacts, first.contacts + alone.contacts);
    // float32 in, float32 out, the same answer.
    auto f = foot_lock(p0.to(at::kFloat), t0.to(at::kFloat), s, 30.0);
    EXPECT_EQ(f.poses.scalar_type(), at::kFloat);
    EXPECT_LT((f.positions.to(at::kDouble) - first.positions).abs().max().item<double>(), 1e-4);
}

TEST(FootLock, RefusesBadInput) {
    const auto& s = Skeleton::smpl24();
    auto [poses, trans] = walking(20);
    expect_error([&] { foot_lock(poses.narrow(1, 0, 22), trans, s, 30.0); }, "24, 3");
    expect_error([&] { foot_lock(poses.narrow(1, 0, 22), trans, Skeleton::humanml22(), -1.0); }, "fps");
    expect_error([&] { foot_lock(at::zeros({20, 24, 4}, at::kDouble), trans, s, 30.0); }, "(..., 24, 3)");
    expect_error([&] { foot_lock(poses.view({1, 1, 20, 24, 3}), trans, s, 30.0); }, "(N, F, 24, 3) or (F, 24, 3)");
    expect_error([&] { foot_lock(poses, trans.narrow(0, 0, 19), s, 30.0); }, "(20, 3)");
    expect_error([&] { foot_lock(poses, at::Tensor(), s, 30.0); }, "trans");
    expect_error([&] { foot_lock(poses.narrow(0, 0, 1), trans.narrow(0, 0, 1), s, 30.0); }, "at least 2 frames");
    expect_error([&] { foot_lock(poses, trans, s, 0.0); }, "fps must be finite and > 0");
    expect_error([&] { foot_lock(poses, trans, s, std::nan("")); }, "fps");
    expect_error([&] { foot_lock(poses.to(at::kInt), trans, s, 30.0); }, "float32 or float64");
    auto bad = poses.clone();
    bad[3][4][0] = std::nan("");
    expect_error([&] { foot_lock(bad, trans, s, 30.0); }, "finite");
    FootLockOptions o;
    o.min_frames = 0;
    expect_error([&] { foot_lock(poses, trans, s, 30.0, o); }, "min_frames >= 1");
    // A 24-joint skeleton whose legs are not where SMPL has them.
    Skeleton chain = s;
    for (int j = 1; j < 24; ++j) chain.parents[j] = j - 1;
    expect_error([&] { foot_lock(poses, trans, chain, 30.0); }, "SMPL-ordered skeleton");
    // HumanML3D-22 is SMPL-ordered: accepted.
    EXPECT_NO_THROW(foot_lock(poses.narrow(1, 0, 22), trans, Skeleton::humanml22(), 30.0));
}

// Real capture: Bandai-Namco walks retargeted onto SMPL. Foot locking lowers the metrics' foot
// skating and bends the knees only a little. Prints the numbers for 8 walks (first 150 frames).
TEST(FootLock, RealWalksSkateLess) {
    auto dir = shared_data() / "bandai-namco" / "dataset-1" / "data";
    if (!fs::exists(dir)) GTEST_SKIP() << "SKIPPED: " << dir << " not found (set VMDM_SHARED)";
    const auto& s = Skeleton::smpl24();
    int n = 0;
    double sum_before = 0, sum_after = 0;
    for (const char* style : {"normal", "active", "angry", "childish", "chimpira", "feminine", "giant", "happy"}) {
        auto path = dir / (std::string("dataset-1_walk_") + style + "_001.bvh");
        if (!fs::exists(path)) continue;
        auto m = retarget_to_smpl(read_bvh(path.string()), "bandai-namco");
        const int64_t F = std::min<int64_t>(m.num_frames, 150);
        auto poses = at::tensor(m.poses, at::kDouble).view({m.num_frames, 24, 3}).narrow(0, 0, F).unsqueeze(0);
        auto trans = at::tensor(m.trans, at::kDouble).view({m.num_frames, 3}).narrow(0, 0, F).unsqueeze(0);
        auto before = forward_kinematics_axis_angle(poses, trans, s).positions;
        const auto t0 = std::chrono::steady_clock::now();
        auto r = foot_lock(poses, trans, s, m.fps);
        const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        auto sk0 = foot_skating(before, m.fps), sk1 = foot_skating(r.positions, m.fps);
        // Knee flexion change, over the frames the lock touched (both knees).
        auto dk = at::stack({knee_angle(r.positions, 1, 4, 7) - knee_angle(before, 1, 4, 7),
                             knee_angle(r.positions, 2, 5, 8) - knee_angle(before, 2, 5, 8)}, -1).abs();
        auto touched = (r.positions - before).index_select(-2, at::tensor({7, 8}, at::kLong)).norm(2, -1) > 0;
        const double mean_dk = touched.any().item<bool>() ? dk.masked_select(touched).mean().item<double>() : 0.0;
        std::cout << path.filename().string() << " (" << F << " frames, " << m.fps << " fps): foot_skating speed "
                  << sk0.speed << " -> " << sk1.speed << " m/s, ratio " << sk0.ratio << " -> " << sk1.ratio << "; locked slide "
                  << r.mean_toe_slide_before << " -> " << r.mean_toe_slide_after << " m/s; " << r.contacts << " contacts, "
                  << r.clamped_frames << " clamped; knee change mean " << mean_dk << " deg (max " << dk.max().item<double>()
                  << "); " << ms << " ms\n";
        EXPECT_LT(sk1.speed, sk0.speed) << path;
        EXPECT_LT(r.mean_toe_slide_after, 0.1 * r.mean_toe_slide_before) << path;
        EXPECT_LT(mean_dk, 3.0) << path;
        EXPECT_GT(r.contacts, 0) << path;
        EXPECT_TRUE(at::isfinite(r.poses).all().item<bool>());
        sum_before += sk0.speed, sum_after += sk1.speed, ++n;
    }
    ASSERT_GE(n, 4);
    std::cout << n << " walks: mean foot_skating speed " << sum_before / n << " -> " << sum_after / n << " m/s\n";
    // The metric also counts swing toes skimming the floor (low, vertically still, ~4 m/s), which no
    // foot lock should touch; the locked contacts themselves go from ~5 cm/s to ~0 (checked above).
    EXPECT_LT(sum_after, 0.92 * sum_before);
}

// The root correction on a real walk whose pelvis was pushed forward 0.3 m/s more than its feet
// step: with the clip's own contacts, every planted toe stays within 1 cm of where it was put down,
// the root's height and every rotation stay as they were, and weight 0 (a path) changes nothing.
TEST(FootLock, RootFollowsPlantedFeetOfARealWalk) {
    auto path = shared_data() / "bandai-namco" / "dataset-1" / "data" / "dataset-1_walk_normal_001.bvh";
    if (!fs::exists(path)) GTEST_SKIP() << "SKIPPED: " << path << " not found (set VMDM_SHARED)";
    const auto& s = Skeleton::smpl24();
    auto m = retarget_to_smpl(read_bvh(path.string()), "bandai-namco");
    const int64_t F = std::min<int64_t>(m.num_frames, 150);
    auto poses = at::tensor(m.poses, at::kDouble).view({m.num_frames, 24, 3}).narrow(0, 0, F);
    auto trans = at::tensor(m.trans, at::kDouble).view({m.num_frames, 3}).narrow(0, 0, F);
    auto real = forward_kinematics_axis_angle(poses, trans, s).positions;
    auto contacts = foot_contacts(real, m.fps);
    auto toe_contact = contacts.narrow(1, 2, 2).contiguous();
    ASSERT_GT(toe_contact.sum().item<int64_t>(), 40);
    auto pushed = trans.clone();
    pushed.select(1, 2) += 0.3 * at::arange(F, at::kDouble) / m.fps;
    auto before = forward_kinematics_axis_angle(poses, pushed, s).positions;
    EXPECT_GT(max_locked_drift(before, toe_contact), 0.05);  // the push makes the planted feet slide
    auto fixed = root_follow_feet(poses, pushed, s, m.fps, {}, contacts);
    auto after = forward_kinematics_axis_angle(poses, fixed, s).positions;
    const double drift = max_locked_drift(after, toe_contact);
    std::cout << "planted toe drift: real clip " << max_locked_drift(real, toe_contact) << " m, pushed " << max_locked_drift(before, toe_contact)
              << " m, after the root correction " << drift << " m\n";
    EXPECT_LT(drift, 0.01);
    EXPECT_TRUE(at::equal(fixed.select(1, 1), pushed.select(1, 1)));  // the height is never touched
    // weight 0 everywhere (a path gives the root): unchanged, bit for bit
    EXPECT_TRUE(at::equal(root_follow_feet(poses, pushed, s, m.fps, {}, contacts, at::zeros({F}, at::kDouble)), pushed));
    // left to detect them itself it finds the same contacts (a horizontal push changes no height)
    EXPECT_LT((root_follow_feet(poses, pushed, s, m.fps) - fixed).abs().max().item<double>(), 1e-12);
    expect_error([&] { root_follow_feet(poses, pushed, s, m.fps, {}, contacts.narrow(0, 0, 10)); }, "contacts");
    expect_error([&] { root_follow_feet(poses, pushed, s, m.fps, {}, {}, at::zeros({3}, at::kDouble)); }, "weight");
}
