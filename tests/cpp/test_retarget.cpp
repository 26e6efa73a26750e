// Retargeting real motion capture onto SMPL: bone directions, floor contact, no flips.
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>

#include "vmdm/data/retarget.h"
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
    for (const auto& name : {"bandai-namco", "100style", "cmu", "mixamo", "generic"}) EXPECT_NO_THROW(RetargetPreset::load(name)) << name;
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
