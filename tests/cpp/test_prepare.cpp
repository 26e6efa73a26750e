// The prepare pipeline: resampling (slerp), windows, canonicalisation, foot contacts, the split by
// clip, label vocabularies, the file formats (motion, collection, training data) and the readers
// of the sources that need no BVH (AMASS-style npz, HumanML3D joints, 100STYLE cuts).
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>

#include "vmdm/data/datasets.h"
#include "vmdm/data/motion_io.h"
#include "vmdm/data/prepare.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/rotations.h"
#include "vmdm/io/npz.h"

using namespace vmdm;
namespace fs = std::filesystem;

namespace {
constexpr double kPi = 3.14159265358979323846;

struct TempDir {
    fs::path path;
    TempDir() {
        path = fs::temp_directory_path() /
               ("vmdm_prep_" + std::string(::testing::UnitTest::GetInstance()->current_test_info()->name()) + "_" +
                std::to_string(std::random_device{}()));
        fs::create_directories(path);
    }
    ~TempDir() { fs::remove_all(path); }
    std::string file(const std::string& name) const { return (path / name).string(); }
};

// An SMPL clip in the rest pose with the pelvis at its rest position, drifting forward along +Z.
Motion rest_clip(int frames, double fps, const std::string& name, std::map<std::string, std::string> labels = {}) {
    Motion m;
    m.num_frames = frames;
    m.fps = fps;
    m.num_joints = 24;
    m.poses.assign(static_cast<size_t>(frames) * 24 * 3, 0.0);
    const auto& rest = Skeleton::smpl24().rest_joints[0];
    for (int t = 0; t < frames; ++t) {
        m.trans.push_back(rest[0]);
        m.trans.push_back(rest[1]);
        m.trans.push_back(rest[2] + 0.01 * t / fps);
    }
    m.source = name;
    m.labels = std::move(labels);
    return m;
}

// Angle and unit axis of an axis-angle vector.
double angle_of(const double* v) { return std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }

}  // namespace

// ---------------- resampling ----------------

TEST(Prepare, SlerpResamplingKeepsConstantAngularVelocityLinear) {
    // joint 0 and joint 5 turn at constant angular velocity about fixed axes; 2 s at 60 fps
    const double w0 = 1.2, w5 = -0.7;  // rad/s
    const double a0[3] = {0.3 / std::sqrt(0.98), 0.8 / std::sqrt(0.98), 0.5 / std::sqrt(0.98)}, a5[3] = {1, 0, 0};
    Motion m = rest_clip(121, 60.0, "spin");
    for (int t = 0; t < 121; ++t) {
        double time = t / 60.0;
        for (int k = 0; k < 3; ++k) {
            m.poses[(t * 24 + 0) * 3 + k] = a0[k] * w0 * time;
            m.poses[(t * 24 + 5) * 3 + k] = a5[k] * w5 * time;
            m.trans[t * 3 + k] = (k == 0 ? 0.5 : k == 1 ? 0.0 : -0.25) * time + (k == 1 ? 0.9 : 0.0);
        }
    }
    auto check = [&](const Motion& r, double fps) {
        for (int t = 0; t < r.num_frames; ++t) {
            double time = t / fps;
            const double* p0 = &r.poses[(t * 24 + 0) * 3];
            const double* p5 = &r.poses[(t * 24 + 5) * 3];
            EXPECT_NEAR(angle_of(p0), w0 * time, 1e-9) << "frame " << t << " at " << fps;
            EXPECT_NEAR(angle_of(p5), std::abs(w5) * time, 1e-9) << "frame " << t;
            for (int k = 0; k < 3 && t > 0; ++k) {
                EXPECT_NEAR(p0[k], a0[k] * w0 * time, 1e-9);
                EXPECT_NEAR(p5[k], a5[k] * w5 * time, 1e-9);
            }
            EXPECT_NEAR(r.trans[t * 3 + 0], 0.5 * time, 1e-12);
            EXPECT_NEAR(r.trans[t * 3 + 2], -0.25 * time, 1e-12);
        }
    };
    Motion r30 = resample_motion(m, 30.0);
    EXPECT_EQ(r30.num_frames, 61);  // same 2 s span
    EXPECT_DOUBLE_EQ(r30.fps, 30.0);
    check(r30, 30.0);
    Motion r20 = resample_motion(r30, 20.0);
    EXPECT_EQ(r20.num_frames, 41);
    check(r20, 20.0);
    // 30 -> 20 puts every other output frame between two input frames: interpolated, not dropped
    EXPECT_NEAR(angle_of(&r20.poses[(1 * 24) * 3]), w0 * 0.05, 1e-9);
    EXPECT_GT(std::abs(angle_of(&r20.poses[(1 * 24) * 3]) - angle_of(&r30.poses[(1 * 24) * 3])), 1e-3);
    EXPECT_TRUE(r20.positions.empty());  // recomputed by FK later, never stale
}

TEST(Prepare, SlerpTakesTheShorterArc) {
    // angles 3.0 and -3.0 rad about the same axis (6 rad apart as vectors, 0.28 rad apart as rotations)
    Motion m = rest_clip(2, 10.0, "arc");
    m.poses[0 * 72 + 1 * 3 + 2] = 3.0;
    m.poses[1 * 72 + 1 * 3 + 2] = -3.0;
    Motion r = resample_motion(m, 20.0);
    ASSERT_EQ(r.num_frames, 3);
    // halfway is the rotation by pi about z, not the identity
    EXPECT_NEAR(angle_of(&r.poses[1 * 72 + 1 * 3]), kPi, 1e-6);
}

TEST(Prepare, PositionOnlyClipsResampleLinearly) {
    Motion m;
    m.num_frames = 3;
    m.fps = 20;
    m.num_joints = 22;
    for (int t = 0; t < 3; ++t)
        for (int j = 0; j < 22; ++j)
            for (int k = 0; k < 3; ++k) m.positions.push_back(t * 0.3 + j * 0.01 + k);
    Motion r = resample_motion(m, 40);
    ASSERT_EQ(r.num_frames, 5);
    EXPECT_NEAR(r.positions[(1 * 22 + 4) * 3 + 1], 0.15 + 0.04 + 1, 1e-12);
    EXPECT_TRUE(r.poses.empty());
}

// ---------------- windows ----------------

TEST(Prepare, WindowCountIsFloorOfFramesMinusWindowOverStridePlusOne) {
    for (int W : {64, 16})
        for (int stride : {1, 7, 16, 64})
            for (int F : {W, W + 1, 100, 200, 1001}) {
                auto s = window_starts(F, W, stride);
                EXPECT_EQ(static_cast<int>(s.size()), (F - W) / stride + 1) << F << " " << W << " " << stride;
                EXPECT_EQ(s.front(), 0);
                EXPECT_LE(s.back() + W, F);
            }
    EXPECT_TRUE(window_starts(63, 64, 16).empty());

    PrepareOptions o;
    o.fps = 30;
    DatasetBuilder b(o);
    for (int F : {64, 79, 80, 200, 333}) EXPECT_EQ(b.add_clip(rest_clip(F, 30, "c" + std::to_string(F))), (F - 64) / 16 + 1);
}

TEST(Prepare, ClipsShorterThanAWindowAreSkippedWithAReason) {
    PrepareOptions o;
    DatasetBuilder b(o);
    EXPECT_EQ(b.add_clip(rest_clip(63, 30, "short.bvh")), 0);
    EXPECT_EQ(b.add_clip(rest_clip(100, 60, "short60.bvh")), 0);  // 100 frames at 60 fps -> 50 at 30
    EXPECT_EQ(b.add_clip(rest_clip(64, 30, "ok.bvh")), 1);
    Motion broken = rest_clip(80, 30, "nan.bvh");
    broken.poses[5] = std::nan("");
    EXPECT_EQ(b.add_clip(broken), 0);
    ASSERT_EQ(b.summary().skipped.size(), 3u);
    EXPECT_EQ(b.summary().skipped[0].source, "short.bvh");
    EXPECT_NE(b.summary().skipped[0].reason.find("too short: 63 frames"), std::string::npos) << b.summary().skipped[0].reason;
    EXPECT_NE(b.summary().skipped[1].reason.find("50 frames at 30 fps"), std::string::npos) << b.summary().skipped[1].reason;
    EXPECT_NE(b.summary().skipped[2].reason.find("NaN"), std::string::npos);
    TrainingData d = b.finish();
    EXPECT_EQ(d.num_windows, 1);
    EXPECT_EQ(b.summary().clips_read, 4);
    EXPECT_EQ(b.summary().clips_used, 1);
    EXPECT_NE(format_summary(b.summary()).find("short.bvh: too short"), std::string::npos);
    DatasetBuilder empty(o);
    empty.add_clip(rest_clip(10, 30, "tiny"));
    EXPECT_THROW(empty.finish(), std::runtime_error);
}

TEST(Prepare, WindowsAreCanonical) {
    // a clip that walks off diagonally and turns: every window starts at x = z = 0 facing +Z on the floor
    Motion m = rest_clip(160, 30, "turning");
    for (int t = 0; t < 160; ++t) {
        m.poses[t * 72 + 1] = 0.8 + 0.02 * t;  // root yaw
        m.trans[t * 3 + 0] = 3.0 + 0.02 * t;
        m.trans[t * 3 + 1] += 0.4;             // floating above the floor
        m.trans[t * 3 + 2] = -2.0 + 0.01 * t;
    }
    PrepareOptions o;
    o.stride = 32;
    TrainingData d = prepare_training_data({m}, o);
    ASSERT_EQ(d.num_windows, 4);
    const int W = 64, J = 24;
    for (int w = 0; w < d.num_windows; ++w) {
        const float* p = &d.positions[static_cast<size_t>(w) * W * J * 3];
        EXPECT_NEAR(p[0], 0, 1e-5);
        EXPECT_NEAR(p[2], 0, 1e-5);
        float floor = 1e9;
        for (int t = 0; t < W; ++t)
            for (int j : kFootJoints) floor = std::min(floor, p[(t * J + j) * 3 + 1]);
        EXPECT_NEAR(floor, 0, 1e-5);
        // facing +Z: the hips' left-right axis points along +X at frame 0
        EXPECT_NEAR(p[kLeftHip * 3 + 2] - p[kRightHip * 3 + 2], 0, 1e-2);
        EXPECT_GT(p[kLeftHip * 3 + 0] - p[kRightHip * 3 + 0], 0.1);
        // positions agree with FK of the stored canonical poses and trans
        auto opts = at::TensorOptions().dtype(at::kFloat);
        auto poses = at::from_blob(&d.poses[static_cast<size_t>(w) * W * J * 3], {W, J, 3}, opts).to(at::kDouble);
        auto trans = at::from_blob(&d.trans[static_cast<size_t>(w) * W * 3], {W, 3}, opts).to(at::kDouble);
        auto fk = forward_kinematics_axis_angle(poses, trans, Skeleton::smpl24()).positions;
        auto stored = at::from_blob(const_cast<float*>(p), {W, J, 3}, opts).to(at::kDouble);
        EXPECT_LT((fk - stored).abs().max().item<double>(), 1e-5);
        EXPECT_EQ(d.start[w], 32 * w);
    }
}

// ---------------- contacts ----------------

TEST(Prepare, FootContactsDirect) {
    // 3 frames x 24 joints: foot joints placed by hand (the floor is the right toe, y = 0)
    const int64_t J = 24, W = 3;
    auto p = at::ones({W, J, 3}, at::kFloat);
    auto put = [&](int64_t t, int64_t j, float x, float y, float z) {
        p[t][j][0] = x, p[t][j][1] = y, p[t][j][2] = z;
    };
    for (int64_t t = 0; t < W; ++t) {
        const float f = static_cast<float>(t);
        put(t, 7, 0.1f, 0.05f, 0.0f);            // left ankle: still, low (ankles have their rest height more) -> contact
        put(t, 8, -0.1f, 0.05f + 0.01f * f, 0);  // right ankle: low but rising 0.3 m/s -> no
        put(t, 10, 0.1f, 0.30f, 0.0f);           // left toe: still but 30 cm up -> no
        put(t, 11, -0.1f, 0.0f, 0.1f * f);       // right toe: on the floor, sliding 3 m/s -> contact (it skates)
    }
    auto c = foot_contacts(p, 30.0);
    ASSERT_EQ(c.sizes(), (at::IntArrayRef{W, 4}));
    for (int64_t t = 0; t < W; ++t) {
        EXPECT_TRUE(c[t][0].item<bool>());
        EXPECT_FALSE(c[t][1].item<bool>());
        EXPECT_FALSE(c[t][2].item<bool>());
        EXPECT_TRUE(c[t][3].item<bool>());
    }
    FootContactRule loose;
    loose.max_vertical_speed = 1.0;  // the rising ankle's 0.3 m/s now counts as still
    EXPECT_TRUE(foot_contacts(p, 30.0, loose)[0][1].item<bool>());
    loose.max_height = 0.25;  // and the toe 30 cm up is still too high
    EXPECT_FALSE(foot_contacts(p, 30.0, loose)[0][2].item<bool>());
    EXPECT_THROW(foot_contacts(p.narrow(0, 0, 1), 30.0), std::invalid_argument);      // one frame
    EXPECT_THROW(foot_contacts(p.narrow(1, 0, 10), 30.0), std::invalid_argument);     // no feet
}

TEST(Prepare, StandingFootIsInContactSwingingFootIsNot) {
    // the right leg stands still; the left leg swings from the hip at 1 Hz, +-0.8 rad
    Motion m = rest_clip(128, 30, "swing");
    for (int t = 0; t < 128; ++t) {
        m.trans[t * 3 + 2] = 0.0;  // stand in place
        m.poses[t * 72 + 1 * 3 + 0] = 0.8 * std::sin(2 * kPi * t / 30.0);
    }
    PrepareOptions o;
    o.stride = 64;
    TrainingData d = prepare_training_data({m}, o);
    ASSERT_EQ(d.num_windows, 2);
    int left = 0, right = 0;
    for (int i = 0; i < d.num_windows * 64; ++i) {
        left += d.contacts[i * 4 + 0] + d.contacts[i * 4 + 2];
        right += d.contacts[i * 4 + 1] + d.contacts[i * 4 + 3];
    }
    EXPECT_EQ(right, 2 * 64 * 2) << "the standing right ankle and foot are in contact in every frame";
    // The swinging foot is in contact only where the rule cannot tell it from a stance: at the bottom
    // of each swing it is low and, for an instant, vertically still (the metric counts those frames
    // too; the foot lock's min_frames and speed limit leave them alone).
    EXPECT_LT(left, 2 * 64 * 2 / 10) << "the swinging left ankle and foot are in contact at most at the bottom of each swing";
}

// ---------------- split and labels ----------------

TEST(Prepare, SplitIsByClipSeededAndDeterministic) {
    std::vector<Motion> clips;
    for (int c = 0; c < 20; ++c) clips.push_back(rest_clip(64 + 17 * c, 30, "clip" + std::to_string(c)));
    PrepareOptions o;
    o.test_fraction = 0.1;
    o.seed = 3;
    PrepareSummary s;
    TrainingData d = prepare_training_data(clips, o, &s);
    ASSERT_EQ(d.clip_split.size(), 20u);
    int test_clips = 0;
    for (auto v : d.clip_split) test_clips += v;
    EXPECT_EQ(test_clips, 2);
    EXPECT_EQ(s.clips_test, 2);
    std::map<int, std::set<int>> splits_of_clip;
    for (int64_t w = 0; w < d.num_windows; ++w) {
        splits_of_clip[d.clip[w]].insert(d.split[w]);
        EXPECT_EQ(d.split[w], d.clip_split[d.clip[w]]);
    }
    for (const auto& [clip, splits] : splits_of_clip) EXPECT_EQ(splits.size(), 1u) << "clip " << clip << " is in both splits";
    EXPECT_EQ(s.windows_train + s.windows_test, d.num_windows);
    // same seed, same split; other seeds move it
    EXPECT_EQ(prepare_training_data(clips, o).clip_split, d.clip_split);
    bool differs = false;
    for (uint64_t seed : {4, 5, 6, 7}) {
        o.seed = seed;
        differs |= prepare_training_data(clips, o).clip_split != d.clip_split;
    }
    EXPECT_TRUE(differs);
    // the split helper on its own: small and edge cases
    EXPECT_EQ(split_by_clip(1, 0.1, 0), std::vector<uint8_t>{0});
    auto two = split_by_clip(2, 0.1, 0);
    EXPECT_EQ(two[0] + two[1], 1);  // a requested test split is never empty
    auto none = split_by_clip(10, 0.0, 0);
    EXPECT_EQ(std::count(none.begin(), none.end(), 1), 0);
    auto nine = split_by_clip(10, 0.95, 0);
    EXPECT_EQ(std::count(nine.begin(), nine.end(), 1), 9);  // train keeps one clip
}

TEST(Prepare, LabelVocabulariesAreSortedWithNoneForMissingFields) {
    std::vector<Motion> clips = {rest_clip(64, 30, "a", {{"style", "tired"}, {"content", "walk"}}),
                                 rest_clip(80, 30, "b", {{"style", "happy"}}),
                                 rest_clip(64, 30, "c", {{"style", "tired"}, {"content", "run"}})};
    TrainingData d = prepare_training_data(clips, PrepareOptions{});
    EXPECT_EQ(d.vocab["style"], (std::vector<std::string>{"happy", "tired"}));
    EXPECT_EQ(d.vocab["content"], (std::vector<std::string>{"none", "run", "walk"}));
    EXPECT_EQ(d.labels["style"], (std::vector<int32_t>{1, 0, 0, 1}));
    EXPECT_EQ(d.labels["content"], (std::vector<int32_t>{2, 0, 0, 1}));
}

// ---------------- files ----------------

TEST(Prepare, TrainingDataFileRoundTripsAndNamesItsKeys) {
    TempDir dir;
    std::vector<Motion> clips = {rest_clip(100, 30, "a", {{"style", "x"}}), rest_clip(90, 30, "b", {{"style", "y"}})};
    PrepareOptions o;
    o.command = "vmdm prepare --test";
    TrainingData d = prepare_training_data(clips, o);
    save_training_data(dir.file("d.npz"), d);
    NpzFile f = read_npz(dir.file("d.npz"));
    for (const char* k : {"format", "poses", "trans", "positions", "contacts", "split", "clip", "start", "label_style", "vocab_style",
                          "clip_names", "clip_split", "fps", "window", "stride", "skeleton", "meta"})
        EXPECT_TRUE(f.contains(k)) << k;
    EXPECT_EQ(f.at("poses").shape, (std::vector<int64_t>{d.num_windows, 64, 24, 3}));
    EXPECT_EQ(f.at("poses").dtype, DType::Float32);
    EXPECT_EQ(f.at("contacts").dtype, DType::UInt8);
    EXPECT_EQ(f.at("clip").dtype, DType::Int32);
    EXPECT_EQ(f.at("skeleton").string_value(), "smpl24");
    EXPECT_NE(f.at("meta").string_value().find("vmdm prepare --test"), std::string::npos);
    TrainingData r = load_training_data(dir.file("d.npz"));
    EXPECT_EQ(r.num_windows, d.num_windows);
    EXPECT_EQ(r.poses, d.poses);
    EXPECT_EQ(r.positions, d.positions);
    EXPECT_EQ(r.contacts, d.contacts);
    EXPECT_EQ(r.labels, d.labels);
    EXPECT_EQ(r.vocab, d.vocab);
    EXPECT_EQ(r.clip_names, d.clip_names);
}

TEST(Prepare, MergeUnitesVocabulariesByNameAndKeepsSplitsAndProvenance) {
    TempDir dir;
    PrepareOptions oa, ob;
    oa.sources = {"bandai-namco:one"};
    oa.test_fraction = 0.5;
    ob.sources = {"cmu:two"};
    ob.test_fraction = 0.5;
    ob.seed = 7;
    // a: content and style; b: content only, with one value in common ("walk") and one new ("jump")
    TrainingData a = prepare_training_data({rest_clip(64, 30, "a0", {{"content", "walk"}, {"style", "tired"}}),
                                            rest_clip(80, 30, "a1", {{"content", "run"}, {"style", "happy"}})},
                                           oa);
    TrainingData b = prepare_training_data({rest_clip(96, 30, "b0", {{"content", "jump"}}), rest_clip(64, 30, "b1", {{"content", "walk"}}),
                                            rest_clip(64, 30, "b2", {{"content", "jump"}})},
                                           ob);
    save_training_data(dir.file("a.npz"), a);
    save_training_data(dir.file("b.npz"), b);
    auto la = load_training_data(dir.file("a.npz")), lb = load_training_data(dir.file("b.npz"));
    EXPECT_EQ(la.source_names, (std::vector<std::string>{"bandai-namco:one"}));
    TrainingData m = merge_training_data({la, lb}, {"a.npz", "b.npz"});
    EXPECT_EQ(m.num_windows, a.num_windows + b.num_windows);
    EXPECT_EQ(m.vocab["content"], (std::vector<std::string>{"jump", "run", "walk"}));
    EXPECT_EQ(m.vocab["style"], (std::vector<std::string>{"happy", "none", "tired"}));
    // every window keeps its label by name, and b's windows get "none" for the style it lacks
    auto name_of = [](const TrainingData& d, const std::string& f, int64_t n) { return d.vocab.at(f).at(d.labels.at(f)[n]); };
    for (int64_t n = 0; n < a.num_windows; ++n) {
        EXPECT_EQ(name_of(m, "content", n), name_of(a, "content", n));
        EXPECT_EQ(name_of(m, "style", n), name_of(a, "style", n));
    }
    for (int64_t n = 0; n < b.num_windows; ++n) {
        EXPECT_EQ(name_of(m, "content", a.num_windows + n), name_of(b, "content", n));
        EXPECT_EQ(name_of(m, "style", a.num_windows + n), "none");
    }
    // windows, clips and the split by clip are kept; provenance names each clip's file
    EXPECT_EQ(m.clip_names, (std::vector<std::string>{"a0", "a1", "b0", "b1", "b2"}));
    EXPECT_EQ(m.clip_source, (std::vector<int32_t>{0, 0, 1, 1, 1}));
    EXPECT_EQ(m.source_names, (std::vector<std::string>{"bandai-namco:one", "cmu:two"}));
    for (int64_t n = 0; n < m.num_windows; ++n) EXPECT_EQ(m.split[n], m.clip_split[m.clip[n]]) << n;
    EXPECT_EQ(std::vector<uint8_t>(m.split.begin() + a.num_windows, m.split.end()), b.split);
    EXPECT_EQ(std::vector<float>(m.positions.begin(), m.positions.begin() + a.positions.size()), a.positions);
    // the file round-trips, and merging merged files composes the provenance
    save_training_data(dir.file("m.npz"), m);
    TrainingData r = load_training_data(dir.file("m.npz"));
    EXPECT_EQ(r.clip_source, m.clip_source);
    EXPECT_EQ(r.source_names, m.source_names);
    EXPECT_NE(r.meta.find("merged_from"), std::string::npos);
    TrainingData twice = merge_training_data({r, la}, {"m.npz", "a.npz"});
    EXPECT_EQ(twice.source_names, (std::vector<std::string>{"bandai-namco:one", "cmu:two", "bandai-namco:one"}));
    EXPECT_EQ(twice.clip_source.back(), 2);
    // parts that cannot be merged are refused with the file named
    PrepareOptions other = oa;
    other.window = 32;
    TrainingData c = prepare_training_data({rest_clip(64, 30, "c0", {{"content", "walk"}})}, other);
    try {
        merge_training_data({a, c}, {"a.npz", "c.npz"});
        ADD_FAILURE() << "different windows were merged";
    } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find("c.npz has window 32"), std::string::npos) << e.what();
    }
    EXPECT_THROW(merge_training_data({}, {}), std::invalid_argument);
}

TEST(Prepare, MotionFilesRoundTrip) {
    TempDir dir;
    Motion m = rest_clip(10, 30, "orig.bvh", {{"content", "walk"}, {"style", "caf\xc3\xa9"}});
    m.poses[3 * 72 + 4] = 0.25;
    save_motion_npz(dir.file("m.npz"), m);
    Motion r = load_motion_npz(dir.file("m.npz"));
    EXPECT_EQ(r.num_frames, 10);
    EXPECT_EQ(r.labels, m.labels);
    EXPECT_EQ(r.source, "orig.bvh");
    EXPECT_NEAR(r.poses[3 * 72 + 4], 0.25, 1e-7);
    ASSERT_EQ(r.positions.size(), 10u * 24 * 3);  // FK filled in
    NpzFile f = read_npz(dir.file("m.npz"));
    EXPECT_EQ(f.at("poses").shape, (std::vector<int64_t>{10, 24, 3}));
    EXPECT_EQ(f.at("format").string_value(), "vmdm.motion");

    Motion jp;
    jp.num_frames = 5;
    jp.num_joints = 22;
    jp.fps = 20;
    jp.positions.assign(5 * 22 * 3, 0.5);
    jp.source = "jp";
    save_motions_npz(dir.file("c.npz"), {m, m});
    auto clips = load_motions_npz(dir.file("c.npz"));
    ASSERT_EQ(clips.size(), 2u);
    EXPECT_EQ(clips[1].labels, m.labels);
    save_motion_npz(dir.file("jp.npz"), jp);
    Motion rj = load_motion_npz(dir.file("jp.npz"));
    EXPECT_TRUE(rj.poses.empty());
    EXPECT_EQ(rj.num_joints, 22);
    EXPECT_THROW(save_motions_npz(dir.file("mix.npz"), {m, jp}), std::invalid_argument);
    NpzFile other;
    other.set("poses", NpyArray::empty(DType::Float32, {2, 72}));
    write_npz(dir.file("amass.npz"), other);
    EXPECT_THROW(load_motion_npz(dir.file("amass.npz")), NpzError);
}

TEST(Prepare, PositionOnlyDataset) {
    std::vector<Motion> clips;
    for (int c = 0; c < 3; ++c) {
        Motion m;
        m.num_frames = 70 + c;
        m.num_joints = 22;
        m.fps = 20;
        m.source = "hml" + std::to_string(c);
        const auto& rest = Skeleton::humanml22().rest_joints;
        for (int t = 0; t < m.num_frames; ++t)
            for (int j = 0; j < 22; ++j)
                for (int k = 0; k < 3; ++k) m.positions.push_back(rest[j][k] + (k == 2 ? 0.05 * t : 0.0) + (k == 0 ? 5.0 : 0.0));
        clips.push_back(m);
    }
    PrepareOptions o;
    o.fps = 20;
    TrainingData d = prepare_training_data(clips, o);
    EXPECT_FALSE(d.rotations);
    EXPECT_TRUE(d.poses.empty());
    EXPECT_EQ(d.num_joints, 22);
    EXPECT_EQ(d.num_windows, 3);
    EXPECT_NEAR(d.positions[0], 0.0, 1e-5);  // pelvis at the origin
    EXPECT_EQ(d.trans[3 * 5 + 2], d.positions[(5 * 22) * 3 + 2]);
    // a 24-joint clip after 22-joint ones is skipped, not mixed in
    DatasetBuilder b(o);
    b.add_clip(clips[0]);
    EXPECT_EQ(b.add_clip(rest_clip(80, 20, "smpl")), 0);
    EXPECT_NE(b.summary().skipped.back().reason.find("24 joints"), std::string::npos);
}

// ---------------- source readers ----------------

TEST(Datasets, AmassZUpIsTurnedToYUp) {
    TempDir dir;
    const int F = 4;
    // AMASS stands the Y-up SMPL body up in its Z-up world with a root of Rx(+90 deg)
    std::vector<double> poses(F * 156, 0.0), trans;
    for (int t = 0; t < F; ++t) {
        poses[t * 156 + 0] = kPi / 2;
        poses[t * 156 + 3 * 4 + 0] = 0.3;  // left knee
        poses[t * 156 + 3 * 22 + 1] = 0.9; // SMPL-H's first hand joint: not SMPL's hand, dropped
        trans.insert(trans.end(), {1.0, 2.0 + t, 3.0});
    }
    NpzFile f;
    f.set("poses", NpyArray::from({F, 156}, poses));
    f.set("trans", NpyArray::from({F, 3}, trans));
    f.set("mocap_framerate", NpyArray::scalar(120.0));
    f.set("betas", NpyArray::empty(DType::Float64, {16}));
    f.set("gender", NpyArray::scalar_string("male"));
    write_npz(dir.file("a.npz"), f, {true});
    Motion m = load_smpl_npz(dir.file("a.npz"));
    EXPECT_EQ(m.num_frames, F);
    EXPECT_DOUBLE_EQ(m.fps, 120.0);
    const auto& rest = Skeleton::smpl24().rest_joints[0];
    for (int t = 0; t < F; ++t) {
        EXPECT_NEAR(angle_of(&m.poses[t * 72]), 0.0, 1e-9) << "upright in Y-up is the identity root";
        EXPECT_NEAR(m.poses[t * 72 + 4 * 3], 0.3, 1e-12);
        EXPECT_EQ(m.poses[t * 72 + 22 * 3 + 1], 0.0);
        // (x, y, z) -> (x, z, -y) of trans + rest pelvis
        EXPECT_NEAR(m.trans[t * 3 + 0], 1.0 + rest[0], 1e-12);
        EXPECT_NEAR(m.trans[t * 3 + 1], 3.0 + rest[2], 1e-12);
        EXPECT_NEAR(m.trans[t * 3 + 2], -(2.0 + t + rest[1]), 1e-12);
    }
    Motion y = load_smpl_npz(dir.file("a.npz"), UpAxis::Y);
    EXPECT_NEAR(angle_of(&y.poses[0]), kPi / 2, 1e-9);

    NpzFile shape;
    shape.set("betas", NpyArray::empty(DType::Float64, {16}));
    write_npz(dir.file("shape.npz"), shape);
    EXPECT_THROW(load_smpl_npz(dir.file("shape.npz")), NpzError);
    NpzFile nofps;
    nofps.set("poses", NpyArray::from({F, 156}, poses));
    write_npz(dir.file("nofps.npz"), nofps);
    try {
        load_smpl_npz(dir.file("nofps.npz"));
        ADD_FAILURE();
    } catch (const NpzError& e) {
        EXPECT_NE(std::string(e.what()).find("mocap_framerate"), std::string::npos);
    }
}

TEST(Datasets, HumanML3DJoints) {
    TempDir dir;
    std::vector<float> p(30 * 22 * 3, 0.25f);
    write_npy(dir.file("000001.npy"), NpyArray::from({30, 22, 3}, p));
    Motion m = load_humanml3d_joints(dir.file("000001.npy"));
    EXPECT_EQ(m.num_frames, 30);
    EXPECT_EQ(m.num_joints, 22);
    EXPECT_DOUBLE_EQ(m.fps, 20.0);
    EXPECT_TRUE(m.poses.empty());
    write_npy(dir.file("bad.npy"), NpyArray::from({30, 21, 3}, std::vector<float>(30 * 21 * 3)));
    EXPECT_THROW(load_humanml3d_joints(dir.file("bad.npy")), NpzError);
}

TEST(Datasets, FrameCutsLabelsAndSourceErrors) {
    TempDir dir;
    {
        std::ofstream csv(dir.file("Frame_Cuts.csv"));
        csv << "STYLE_NAME,BR_START,BR_STOP,FW_START,FW_STOP,ID_START,ID_STOP\r\n"
            << "Aeroplane,10,200,N/A,N/A,5,80\r\n"
            << "Akimbo,,,30,300.0,1,2\r\n";
    }
    auto cuts = read_100style_frame_cuts(dir.file("Frame_Cuts.csv"));
    EXPECT_EQ(cuts["Aeroplane"]["BR"].start, 10);
    EXPECT_EQ(cuts["Aeroplane"]["BR"].stop, 200);
    EXPECT_FALSE(cuts["Aeroplane"].count("FW"));
    EXPECT_FALSE(cuts["Akimbo"].count("BR"));
    EXPECT_EQ(cuts["Akimbo"]["FW"].stop, 300);
    {
        std::ofstream j(dir.file("labels.json"));
        j << R"({"000001": {"action": "walk", "speed": "fast"}, "000002": "jump"})";
    }
    auto labels = read_labels_file(dir.file("labels.json"));
    EXPECT_EQ(labels["000001"]["speed"], "fast");
    EXPECT_EQ(labels["000002"]["action"], "jump");

    SourceOptions s;
    s.source = "nope";
    s.input = dir.path.string();
    try {
        discover_clips(s);
        ADD_FAILURE();
    } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find("100style, bandai-namco, cmu, bvh, humanml3d, humanact12, smpl-npz"), std::string::npos);
    }
    s.source = "smpl-npz";
    s.input = dir.file("missing");
    try {
        discover_clips(s);
        ADD_FAILURE();
    } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find(dir.file("missing")), std::string::npos);
    }
    s.input = dir.path.string();
    EXPECT_THROW(discover_clips(s), std::invalid_argument);  // a folder with no .npz
    s.source = "bvh";  // needs --preset
    fs::create_directories(dir.path / "b");
    std::ofstream(dir.path / "b" / "x.bvh") << "HIERARCHY";
    s.input = (dir.path / "b").string();
    try {
        discover_clips(s);
        ADD_FAILURE();
    } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find("--preset"), std::string::npos);
    }
}

TEST(Datasets, PrepareDatasetFromAFolderOfNpzAnySourceThreadCount) {
    TempDir dir;
    fs::create_directories(dir.path / "in" / "sub");
    for (int c = 0; c < 5; ++c) {
        Motion m = rest_clip(70 + 30 * c, 30, "", {{"content", c % 2 ? "walk" : "run"}});
        save_motion_npz((dir.path / "in" / (c % 2 ? "sub" : ".") / ("m" + std::to_string(c) + ".npz")).string(), m);
    }
    {
        std::ofstream bad(dir.path / "in" / "broken.npz");
        bad << "not a zip";
    }
    SourceOptions s;
    s.source = "smpl-npz";
    s.input = (dir.path / "in").string();
    PrepareOptions o;
    auto one = prepare_dataset(s, o, dir.file("one.npz"), false, 1);
    auto two = prepare_dataset(s, o, dir.file("two.npz"), false, 3);
    EXPECT_EQ(one.clips_read, 6);
    EXPECT_EQ(one.clips_used, 5);
    ASSERT_EQ(one.skipped.size(), 1u);
    EXPECT_NE(one.skipped[0].source.find("broken.npz"), std::string::npos);
    EXPECT_NE(one.skipped[0].reason.find("not an .npz"), std::string::npos);
    TrainingData a = load_training_data(dir.file("one.npz")), b = load_training_data(dir.file("two.npz"));
    EXPECT_EQ(a.poses, b.poses);
    EXPECT_EQ(a.clip_names, b.clip_names);
    EXPECT_EQ(a.vocab["content"], (std::vector<std::string>{"run", "walk"}));
}
