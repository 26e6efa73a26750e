// Retargeting real motion capture onto SMPL: bone directions, floor contact, no flips.
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <random>
#include <unistd.h>

#include <ATen/ATen.h>

#include "vmdm/data/retarget.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/skeleton.h"
#include "vmdm/io/asf_amc.h"
#include "vmdm/io/bvh.h"
#include "test_support.h"

namespace fs = std::filesystem;
using vmdm::test::shared_data;
using namespace vmdm;

namespace {
void print(const std::string& what, const RetargetReport& r) {
    std::cout << what << ": mean bone-direction error " << r.mean_angle_deg << " deg;";
    for (const auto& [limb, a] : r.limb_angle_deg) std::cout << " " << limb << " " << a;
    std::cout << "; girdles:";
    for (const auto& [g, a] : r.girdle_angle_deg) std::cout << " " << g << " " << a;
    std::cout << "; max rotation step " << r.max_step_deg << " deg (source " << r.source_max_step_deg
              << ", excess " << r.max_excess_step_deg << "); contact height error p95 "
              << r.contact_height_error_p95_m * 100 << " cm over " << r.contact_fraction * 100
              << "% foot-frames; scale " << r.scale << "\n";
}

void expect_quality(const RetargetReport& r) {
    EXPECT_EQ(r.limb_angle_deg.size(), 5u);
    for (const auto& [limb, a] : r.limb_angle_deg) EXPECT_LE(a, 5.0) << limb;
    EXPECT_LE(r.mean_angle_deg, 5.0);
    EXPECT_LT(r.max_excess_step_deg, 30.0);  // no flips beyond what the source itself does
    EXPECT_LE(r.contact_height_error_p95_m, 0.03);
    EXPECT_GT(r.contact_fraction, 0.05);
}
}  // namespace

TEST(Retarget, PresetsLoadAndRejectMistakes) {
    for (const auto& name : {"bandai-namco", "100style", "cmu", "mixamo", "generic", "smpl"}) EXPECT_NO_THROW(RetargetPreset::load(name)) << name;
    try {
        RetargetPreset::load("no-such-rig");
        FAIL();
    } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find("bandai-namco"), std::string::npos) << e.what();
    }
    auto tmp = fs::temp_directory_path() / "vmdm_bad_preset.json";
    {
        std::ofstream(tmp) << R"({"joints": {"pelvis": "Hips", "tail": "Tail"}})";
    }
    EXPECT_THROW(RetargetPreset::load(tmp.string()), std::invalid_argument);
    fs::remove(tmp);
}

TEST(Retarget, BandaiNamcoDataset1) {
    auto dir = shared_data() / "bandai-namco" / "dataset-1" / "data";
    if (!fs::exists(dir)) GTEST_SKIP() << "SKIPPED: " << dir << " not found (set VMDM_SHARED)";
    auto preset = RetargetPreset::load("bandai-namco");
    int n = 0;
    for (const char* clip : {"dataset-1_walk_normal_001.bvh", "dataset-1_run_active_001.bvh", "dataset-1_bow_active_001.bvh",
                             "dataset-1_dance-long_normal_001.bvh", "dataset-1_kick_normal_001.bvh"}) {
        auto path = dir / clip;
        if (!fs::exists(path)) continue;
        auto src = read_bvh(path.string());
        auto m = retarget_to_smpl(src, preset);
        ASSERT_EQ(m.num_frames, src.num_frames);
        auto r = evaluate_retarget(src, m, preset);
        print(clip, r);
        expect_quality(r);
        ++n;
    }
    EXPECT_GE(n, 3);
}

TEST(Retarget, HundredStyleSkeletonClip) {
    auto path = shared_data() / "100style" / "example_100style_skeleton.bvh";
    if (!fs::exists(path)) GTEST_SKIP() << "SKIPPED: " << path << " not found";
    auto preset = RetargetPreset::load("100style");
    auto src = read_bvh(path.string());
    auto m = retarget_to_smpl(src, preset);
    auto r = evaluate_retarget(src, m, preset);
    print("100style example", r);
    expect_quality(r);
}

TEST(Retarget, Cmu02) {
    auto dir = shared_data() / "cmu" / "02";
    if (!fs::exists(dir)) GTEST_SKIP() << "SKIPPED: " << dir << " not found";
    auto preset = RetargetPreset::load("cmu");
    for (const char* take : {"02_01.amc", "02_05.amc"}) {
        auto src = read_asf_amc((dir / "02.asf").string(), (dir / take).string());
        auto m = retarget_to_smpl(src, preset);
        auto r = evaluate_retarget(src, m, preset);
        print(take, r);
        expect_quality(r);
    }
}

// ---- the smpl preset: BVH files vMDM wrote come back (issue 13) ----

TEST(Retarget, SmplPresetReadsBackABvhVmdmWrote) {
    // A smooth 90-frame motion with large joint angles, written to disk by vMDM's BVH writer (cm),
    // read back by the BVH reader (units detected) and retargeted with the detected preset.
    const int F = 90;
    std::mt19937 rng(7);
    std::normal_distribution<double> n(0.0, 1.0);
    std::vector<double> amp(24 * 3), phase(24 * 3), poses(F * 24 * 3), trans(F * 3);
    for (int k = 0; k < 24 * 3; ++k) amp[k] = 0.5 * n(rng), phase[k] = 3 * n(rng);
    for (int f = 0; f < F; ++f) {
        for (int k = 0; k < 24 * 3; ++k) poses[f * 72 + k] = amp[k] * std::sin(0.07 * f + phase[k]);
        trans[f * 3 + 0] = 0.2 * std::sin(0.05 * f);
        trans[f * 3 + 1] = 0.9 + 0.05 * std::cos(0.2 * f);
        trans[f * 3 + 2] = 0.02 * f;
    }
    const auto path = fs::temp_directory_path() / ("vmdm_smpl_round_trip_" + std::to_string(::getpid()) + ".bvh");
    write_bvh_smpl(path.string(), poses, trans, 30.0);
    const auto src = read_bvh(path.string());
    fs::remove(path);
    const auto preset = detect_preset(src.skeleton.names, path.string());
    EXPECT_EQ(preset.name, "smpl");
    EXPECT_EQ(preset.mapped_count(), 24);
    const auto m = retarget_to_smpl(src, preset);
    ASSERT_EQ(m.num_frames, F);
    EXPECT_DOUBLE_EQ(m.fps, 30.0);
    const auto expected = forward_kinematics_axis_angle(at::tensor(poses, at::kDouble).view({F, 24, 3}),
                                                        at::tensor(trans, at::kDouble).view({F, 3}), Skeleton::smpl24())
                              .positions;
    const auto got = at::tensor(m.positions, at::kDouble).view({F, 24, 3});
    const double err = (got - expected).norm(2, -1).max().item<double>();
    std::cout << "smpl preset round trip: largest joint position error " << err * 1000 << " mm\n";
    EXPECT_LT(err, 1e-3);
    const auto r = evaluate_retarget(src, m, preset);
    EXPECT_NEAR(r.scale, 1.0, 1e-6);
    EXPECT_LT(r.mean_angle_deg, 1e-3);
}

TEST(Retarget, DetectPresetPicksTheBestFitOrNamesWhatIsMissing) {
    // Mixamo names without the prefix fit both generic and mixamo: mixamo maps more SMPL joints.
    std::vector<std::string> mixamo = {"Hips", "LeftUpLeg", "RightUpLeg", "Spine", "LeftLeg", "RightLeg", "Spine1",
                                       "LeftFoot", "RightFoot", "Spine2", "LeftToeBase", "RightToeBase", "Neck",
                                       "LeftShoulder", "RightShoulder", "Head", "LeftArm", "RightArm", "LeftForeArm",
                                       "RightForeArm", "LeftHand", "RightHand", "LeftHandMiddle1", "RightHandMiddle1"};
    EXPECT_EQ(detect_preset(mixamo, "a.bvh").name, "mixamo");
    for (auto& name : mixamo) name = "mixamorig:" + name;
    EXPECT_EQ(detect_preset(mixamo, "b.bvh").name, "mixamo");
    EXPECT_EQ(detect_preset(Skeleton::smpl24().names, "c.bvh").name, "smpl");
    try {
        detect_preset({"Root", "Tail"}, "odd.bvh");
        FAIL() << "a skeleton no preset fits was accepted";
    } catch (const std::invalid_argument& e) {
        const std::string what = e.what();
        for (const char* part : {"odd.bvh", "no retarget preset fits", "Root, Tail", "lacks", "generic.json"})
            EXPECT_NE(what.find(part), std::string::npos) << what << " lacks " << part;
    }
}

// ---- preset JSON (issue 13: fuzzed; these were nlohmann exceptions, not std::invalid_argument) ----

TEST(RetargetPreset, MalformedJsonNamesTheFileAndField) {
    auto expect_bad = [](const std::string& text, const std::string& part) {
        try {
            RetargetPreset::parse(text, "my.json");
            ADD_FAILURE() << "accepted " << text;
        } catch (const std::invalid_argument& e) {
            EXPECT_NE(std::string(e.what()).find("my.json"), std::string::npos) << e.what();
            EXPECT_NE(std::string(e.what()).find(part), std::string::npos) << e.what() << " lacks " << part;
        } catch (const std::exception& e) {
            ADD_FAILURE() << "wrong exception type for " << text << ": " << e.what();
        }
    };
    expect_bad("[1, 2]", "expected a JSON object");
    expect_bad("7", "expected a JSON object");
    expect_bad(R"({"name": 5, "joints": {"pelvis": "Hips"}})", "name: expected a string");
    expect_bad(R"({"strip_prefix": [], "joints": {"pelvis": "Hips"}})", "strip_prefix: expected a string");
    expect_bad(R"({"joints": {"pelvis": "Hips", "neck": {"between": [1, 2]}}})", "joints.neck: expected a joint name");
    expect_bad(R"({"joints": {"pelvis": "Hips", "neck": {"between": ["A", "B"], "t": "half"}}})", "joints.neck.t: expected a finite number");
    expect_bad(R"({"joints": {"pelvis": "Hips", "neck": {"between": ["A", "B"], "t": 1e999}}})", "not valid JSON");
    expect_bad(R"({"joints": {"pelvis": "Hips", "nose": "Nose"}})", "joints.nose");
    expect_bad(R"({"joints": {"left_hip": "L"}})", "joints.pelvis must be mapped");
    expect_bad("{\"joints\": ", "not valid JSON");
    const auto p = RetargetPreset::parse(R"({"joints": {"pelvis": "Hips", "neck": {"between": ["A", "B"], "t": 1}}})", "dir/rig.json");
    EXPECT_EQ(p.name, "rig");
    EXPECT_EQ(p.joints[12].kind, RetargetPreset::Source::Kind::Between);
    EXPECT_EQ(p.joints[12].t, 1.0);
}
