// BVH reader and SMPL BVH writer: closed-form cases, every malformed-input kind, real files.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>

#include "vmdm/geometry/skeleton.h"
#include "vmdm/io/bvh.h"
#include "test_support.h"

namespace fs = std::filesystem;
using vmdm::test::shared_dir;
using vmdm::test::rot;
using vmdm::test::expect_near;
using Eigen::Matrix3d;
using Eigen::Vector3d;

namespace {

// A root with `root_channels` and one child joint "b" at OFFSET (0 1 0) with `child_channels` and an
// End Site (0 1 0); one motion line.
std::string chain(const std::string& root_channels, const std::string& child_channels, const std::string& motion,
                  const std::string& root_offset = "0 0 0") {
    auto count = [](const std::string& s) {
        std::istringstream in(s);
        int n = 0;
        for (std::string w; in >> w;) ++n;
        return n;
    };
    return "HIERARCHY\nROOT a\n{\n  OFFSET " + root_offset + "\n  CHANNELS " + std::to_string(count(root_channels)) + " " +
           root_channels + "\n  JOINT b\n  {\n    OFFSET 0 1 0\n    CHANNELS " + std::to_string(count(child_channels)) + " " +
           child_channels + "\n    End Site\n    {\n      OFFSET 0 1 0\n    }\n  }\n}\nMOTION\nFrames: 1\nFrame Time: 0.0333333\n" +
           motion + "\n";
}

// Expects read_bvh_string to throw MotionFileError naming "bad.bvh", the line, and `what`.
void expect_error(const std::string& text, int line, const std::string& what) {
    try {
        vmdm::read_bvh_string(text, "bad.bvh");
        ADD_FAILURE() << "no error for a file that should fail at line " << line << " with '" << what << "'";
    } catch (const vmdm::MotionFileError& e) {
        const std::string msg = e.what();
        EXPECT_NE(msg.find("bad.bvh:" + std::to_string(line) + ":"), std::string::npos) << msg;
        EXPECT_NE(msg.find(what), std::string::npos) << msg;
        EXPECT_EQ(e.line(), line) << msg;
        EXPECT_EQ(e.file(), "bad.bvh");
    }
}

}  // namespace

TEST(Bvh, TwoJointChainRotatedNinetyDegrees) {
    // Root at (1, 2, 3) turned +90 deg about Z: the child's offset (0, 1, 0) becomes (-1, 0, 0).
    const auto m = vmdm::read_bvh_string(chain("Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                                               "Zrotation Xrotation Yrotation", "1 2 3 90 0 0 0 0 0"),
                                         "chain.bvh", 1.0);
    ASSERT_EQ(m.num_frames, 1);
    ASSERT_EQ(m.skeleton.num_joints(), 2);
    EXPECT_EQ(m.skeleton.names, (std::vector<std::string>{"a", "b"}));
    EXPECT_EQ(m.skeleton.parents, (std::vector<int>{-1, 0}));
    EXPECT_TRUE(m.animated_offsets.empty());
    const auto P = m.world_positions();
    expect_near(P[0], {1, 2, 3});
    expect_near(P[1], {0, 2, 3});
    expect_near(m.skeleton.end_sites[1], {0, 1, 0});
    expect_near(m.skeleton.end_sites[0], {0, 0, 0});
    // The End Site follows the child's world rotation.
    const auto G = m.world_rotations();
    expect_near(P[1] + G[1] * m.skeleton.end_sites[1], {-1, 2, 3});
    EXPECT_DOUBLE_EQ(m.fps, 30.0);
}

TEST(Bvh, EachRotationOrderIsTheProductInListedOrder) {
    // Angles per axis (X, Y, Z) = (30, -50, 70) degrees, listed in each of the 6 orders.
    const double angle[3] = {30, -50, 70};
    const char* axes = "XYZ";
    int perms[6][3] = {{0, 1, 2}, {0, 2, 1}, {1, 0, 2}, {1, 2, 0}, {2, 0, 1}, {2, 1, 0}};
    for (auto& p : perms) {
        std::string channels, values = "0 0 0";
        Matrix3d expected = Matrix3d::Identity();
        for (int k = 0; k < 3; ++k) {
            channels += std::string(" ") + axes[p[k]] + "rotation";
            values += " " + std::to_string(angle[p[k]]);
            expected = expected * rot(p[k], angle[p[k]]);
        }
        const auto m = vmdm::read_bvh_string(chain("Xposition Yposition Zposition" + channels, "Xrotation Yrotation Zrotation",
                                                   values + " 0 0 0"),
                                             "order.bvh", 1.0);
        EXPECT_LT((m.local_rotations[0] - expected).norm(), 1e-12) << channels;
        expect_near(m.world_positions()[1], expected * Vector3d(0, 1, 0));
    }
    // Closed form: Z then X listed (R = Rz Rx) vs X then Z (R = Rx Rz), 90 degrees each.
    auto child = [](const std::string& ch) {
        return vmdm::read_bvh_string(chain("Xposition Yposition Zposition " + ch, "Xrotation Yrotation Zrotation",
                                           "0 0 0 90 90 0 0 0 0"),
                                     "zx.bvh", 1.0)
            .world_positions()[1];
    };
    expect_near(child("Zrotation Xrotation Yrotation"), {0, 0, 1});   // Rz90 Rx90 (0,1,0) = Rz90 (0,0,1)
    expect_near(child("Xrotation Zrotation Yrotation"), {-1, 0, 0});  // Rx90 Rz90 (0,1,0) = Rx90 (-1,0,0)
}

TEST(Bvh, PositionChannelsReplaceTheOffsetAsInBlender) {
    // A 6-channel child: its translation channels are its offset for that frame (not added to it).
    auto m = vmdm::read_bvh_string(chain("Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                                         "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                                         "0 0 0 90 0 0 0 2 0.5 0 0 0"),
                                   "six.bvh", 1.0);
    ASSERT_EQ(m.animated_offsets.size(), 2u);
    expect_near(m.animated_offsets[1], {0, 2, 0.5});
    expect_near(m.skeleton.offsets[1], {0, 1, 0});  // the rest pose keeps the OFFSET
    expect_near(m.world_positions()[1], {-2, 0, 0.5});
    // Channels interleaved in any order; a missing position component counts as 0.
    m = vmdm::read_bvh_string(chain("Zrotation Xposition Yposition Zposition Xrotation Yrotation", "Xposition Zrotation",
                                    "90 4 5 6 0 0 3 0"),
                              "mixed.bvh", 1.0);
    expect_near(m.root_positions[0], {4, 5, 6});
    expect_near(m.world_positions()[1], Vector3d(4, 5, 6) + rot(2, 90) * Vector3d(3, 0, 0));
    // A root without position channels stays at its OFFSET.
    m = vmdm::read_bvh_string(chain("Zrotation Xrotation Yrotation", "Zrotation Xrotation Yrotation", "0 0 0 0 0 0", "7 8 9"),
                              "fixed.bvh", 1.0);
    expect_near(m.root_positions[0], {7, 8, 9});
    expect_near(m.world_positions()[1], {7, 9, 9});
}

TEST(Bvh, LineEndsTabsNotationAndCase) {
    const std::string lf = chain("Xposition Yposition Zposition Zrotation Xrotation Yrotation", "Zrotation Xrotation Yrotation",
                                 "0.01 2e-1 -3.5E+0 12.5 -7 1e1 4 5 6");
    auto replace_all = [](std::string s, const std::string& from, const std::string& to) {
        for (size_t pos = 0; (pos = s.find(from, pos)) != std::string::npos; pos += to.size()) s.replace(pos, from.size(), to);
        return s;
    };
    const auto a = vmdm::read_bvh_string(lf, "lf.bvh", 1.0);
    for (const std::string& variant : {replace_all(lf, "\n", "\r\n"), replace_all(lf, "\n", "\r"), replace_all(lf, "  ", "\t"),
                                       replace_all(replace_all(lf, "HIERARCHY", "hierarchy"), "End Site", "end site")}) {
        const auto b = vmdm::read_bvh_string(variant, "variant.bvh", 1.0);
        ASSERT_EQ(b.num_frames, 1);
        EXPECT_EQ(b.skeleton.names, a.skeleton.names);
        for (int j = 0; j < 2; ++j) EXPECT_EQ(b.local_rotations[j], a.local_rotations[j]);
        EXPECT_EQ(b.root_positions[0], a.root_positions[0]);
        EXPECT_EQ(b.skeleton.end_sites[1], a.skeleton.end_sites[1]);
    }
    expect_near(a.root_positions[0], {0.01, 0.2, -3.5});
    // Names with spaces are joined with '_' (as Blender does); "{" may end the header line.
    const auto n = vmdm::read_bvh_string(
        "HIERARCHY\nROOT my root {\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 0\nFrame Time: 0.01\n", "n.bvh", 1.0);
    EXPECT_EQ(n.skeleton.names[0], "my_root");
    EXPECT_EQ(n.num_frames, 0);
    EXPECT_DOUBLE_EQ(n.fps, 100.0);
}

TEST(Bvh, CrlfFileEqualsLfFile) {
    const std::string lf = chain("Xposition Yposition Zposition Yrotation Xrotation Zrotation", "Yrotation Xrotation Zrotation",
                                 "1 90 3 10 20 30 40 50 60");
    std::string crlf;
    for (char c : lf) crlf += c == '\n' ? std::string("\r\n") : std::string(1, c);
    const fs::path dir = fs::temp_directory_path() / ("vmdm_bvh_" + std::to_string(std::random_device{}()));
    fs::create_directories(dir);
    std::ofstream(dir / "lf.bvh", std::ios::binary) << lf;
    std::ofstream(dir / "crlf.bvh", std::ios::binary) << crlf;
    const auto a = vmdm::read_bvh((dir / "lf.bvh").string());
    const auto b = vmdm::read_bvh((dir / "crlf.bvh").string());
    fs::remove_all(dir);
    EXPECT_EQ(a.world_positions(), b.world_positions());
    EXPECT_EQ(a.local_rotations, b.local_rotations);
    EXPECT_EQ(a.skeleton.offsets, b.skeleton.offsets);
}

TEST(Bvh, UnitsGivenOrDetected) {
    // A 170-unit tall figure: centimetres; 1.7: metres; 1700: millimetres. The root (far away,
    // as a floor marker may be) does not count.
    auto figure = [](double height, double root_y) {
        const std::string h = std::to_string(height / 2);
        return "HIERARCHY\nROOT base\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\nJOINT hips\n{\nOFFSET 0 " +
               std::to_string(root_y) + " 0\nCHANNELS 3 Zrotation Xrotation Yrotation\nJOINT head\n{\nOFFSET 0 " + h +
               " 0\nCHANNELS 3 Zrotation Xrotation Yrotation\nEnd Site\n{\nOFFSET 0 " + h + " 0\n}\n}\n}\n}\nMOTION\nFrames: 1\nFrame Time: 0.0333333\n0 0 0 0 0 0 0 0 0\n";
    };
    EXPECT_DOUBLE_EQ(vmdm::detect_bvh_length_scale(vmdm::read_bvh_string(figure(170, 1), "x", 1.0)), 0.01);
    EXPECT_DOUBLE_EQ(vmdm::detect_bvh_length_scale(vmdm::read_bvh_string(figure(1.7, 5000), "x", 1.0)), 1.0);
    EXPECT_DOUBLE_EQ(vmdm::detect_bvh_length_scale(vmdm::read_bvh_string(figure(1700, 0), "x", 1.0)), 0.001);
    const auto cm = vmdm::read_bvh_string(figure(170, 90), "cm.bvh");
    expect_near(cm.world_positions()[2], {0, 0.9 + 0.85, 0}, 1e-12);
    expect_near(cm.skeleton.end_sites[2], {0, 0.85, 0}, 1e-12);
    const auto given = vmdm::read_bvh_string(figure(170, 90), "cm.bvh", 0.001);
    expect_near(given.world_positions()[2], {0, 0.175, 0}, 1e-12);
    EXPECT_THROW(vmdm::read_bvh_string(figure(170, 90), "x", 0.0), std::invalid_argument);
    EXPECT_THROW(vmdm::read_bvh_string(figure(170, 90), "x", -1.0), std::invalid_argument);
    EXPECT_THROW(vmdm::read_bvh_string(figure(170, 90), "x", NAN), std::invalid_argument);
}

TEST(Bvh, EveryMalformedInputIsRejectedWithFileAndLine) {
    const std::string good = chain("Xposition Yposition Zposition Zrotation Xrotation Yrotation", "Zrotation Xrotation Yrotation",
                                   "1 2 3 4 5 6 7 8 9");
    // Lines of `good`: 1 HIERARCHY, 2 ROOT a, 3 {, 4 OFFSET, 5 CHANNELS, 6 JOINT b, 7 {, 8 OFFSET,
    // 9 CHANNELS, 10 End Site, 11 {, 12 OFFSET, 13 }, 14 }, 15 }, 16 MOTION, 17 Frames, 18 Frame Time, 19 values.
    ASSERT_NO_THROW(vmdm::read_bvh_string(good, "good.bvh"));
    auto with_line = [&](int n, const std::string& replacement) {
        std::istringstream in(good);
        std::string out, line;
        for (int i = 1; std::getline(in, line); ++i) out += (i == n ? replacement : line) + (i == n && replacement.empty() ? "" : "\n");
        return out;
    };
    auto first_lines = [&](int n) {
        std::istringstream in(good);
        std::string out, line;
        for (int i = 1; i <= n && std::getline(in, line); ++i) out += line + "\n";
        return out;
    };
    expect_error("", 0, "expected HIERARCHY, got an empty file");
    expect_error("ROOT a\n", 1, "expected HIERARCHY");
    expect_error(first_lines(9), 9, "unexpected end of file: expected '}' closing joint 'b' (opened at line 6)");
    expect_error(first_lines(11), 11, "unexpected end of file: expected '}' closing the End Site");
    expect_error(first_lines(16), 16, "expected 'Frames: <count>'");
    expect_error(first_lines(18), 18, "unexpected end of file: expected 1 frames (Frames: at line 17), got 0");
    expect_error(with_line(19, "1 2 3 4 5 6 7 8"), 19, "expected 9 channel values on motion line 1 (one per channel of the 2 joints), got 8");
    expect_error(with_line(19, "1 2 3 4 5 6 7 8 9 10"), 19, "expected 9 channel values");
    expect_error(with_line(19, "1 2 3 4 nan 6 7 8 9"), 19, "expected a finite number as channel value 5, got 'nan'");
    expect_error(with_line(19, "1 2 3 4 5 6 7 8 inf"), 19, "expected a finite number as channel value 9");
    expect_error(with_line(19, "1 2 3 4 5 6 7 8 x9"), 19, "expected a number as channel value 9, got 'x9'");
    expect_error(with_line(19, "1 2 3 4 5 6 7 8 9\n1 2 3 4 5 6 7 8 9"), 20, "expected 1 frames (Frames: at line 17), got more motion lines");
    expect_error(with_line(17, "Frames: 10000001"), 17, "expected at most 10000000 frames, got 10000001");
    expect_error(with_line(17, "Frames: -1"), 17, "expected a frame count");
    expect_error(with_line(17, "Frames: 1.5"), 17, "expected a frame count");
    expect_error(with_line(18, "Frame Time: 0"), 18, "expected a positive Frame Time");
    expect_error(with_line(18, "Frame Time: nan"), 18, "expected a finite number (Frame Time)");
    expect_error(with_line(8, "    OFFSET 0 1 nan"), 8, "expected a finite number (OFFSET z)");
    expect_error(with_line(8, "    OFFSET 0 1"), 8, "expected OFFSET with 3 numbers");
    expect_error(with_line(8, "    OFFSET 0 1 0\n    OFFSET 0 1 0"), 9, "expected one OFFSET in joint 'b'");
    expect_error(with_line(8, "    OFSET 0 1 0"), 8, "unknown keyword 'OFSET' in joint 'b': expected OFFSET, CHANNELS, JOINT, End Site or '}'");
    expect_error(with_line(7, ""), 7, "expected '{' opening joint 'b', got 'OFFSET 0 1 0'");
    expect_error(with_line(14, ""), 15, "expected '}' closing joint 'a' (opened at line 2), got MOTION");  // one '}' short
    expect_error(with_line(14, "  }\n}"), 16, "expected MOTION after the hierarchy, got '}'");  // one too many
    expect_error(with_line(9, "    CHANNELS 3 Zrotation Xrotation"), 9, "expected 3 channel names after CHANNELS 3, got 2");
    expect_error(with_line(9, "    CHANNELS 3 Zrotation Xrotation Wrotation"), 9, "expected a channel name (Xposition ... Zrotation), got 'Wrotation'");
    expect_error(with_line(9, "    CHANNELS 3 Zrotation Xrotation Zrotation"), 9, "expected each channel at most once");
    expect_error(with_line(9, "    CHANNELS 7 Zrotation"), 9, "expected CHANNELS followed by a count from 0 to 6");
    expect_error(with_line(9, ""), 13, "expected CHANNELS in joint 'b' before its '}'");
    expect_error(with_line(6, "  JOINT a"), 6, "expected unique joint names, got a second joint 'a' (first at line 2)");
    expect_error(with_line(6, "  ROOT b"), 6, "expected one ROOT per file");
    expect_error(with_line(12, "      CHANNELS 0"), 12, "expected OFFSET or '}' in the End Site of 'b'");
    expect_error(with_line(10, "    End Site\n    {\n      OFFSET 0 1 0\n    }\n    End Site"), 14, "expected at most one End Site");
    expect_error(with_line(16, "ROOT c"), 16, "expected MOTION, got a second ROOT");
}

TEST(Bvh, AbsurdFrameCountsFailFastWithoutMemory) {
    // Declares 9,999,999 frames but has one line: an error at the end, not a 10M-frame allocation.
    const std::string text = "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n}\nMOTION\n"
                             "Frames: 9999999\nFrame Time: 0.01\n1 2 3\n";
    const auto t0 = std::chrono::steady_clock::now();
    expect_error(text, 10, "unexpected end of file: expected 9999999 frames (Frames: at line 8), got 1");
    EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 1.0);
}

TEST(Bvh, FileErrorsNameThePath) {
    const fs::path dir = fs::temp_directory_path() / ("vmdm_bvh_" + std::to_string(std::random_device{}()));
    fs::create_directories(dir);
    const fs::path p = dir / "truncated.bvh";
    std::ofstream(p) << "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\n";
    try {
        vmdm::read_bvh(p.string());
        ADD_FAILURE() << "no error";
    } catch (const vmdm::MotionFileError& e) {
        EXPECT_NE(std::string(e.what()).find(p.string() + ":4: unexpected end of file"), std::string::npos) << e.what();
    }
    fs::remove_all(dir);
    EXPECT_THROW(vmdm::read_bvh((dir / "missing.bvh").string()), vmdm::MotionFileError);
}

// ---- real files -------------------------------------------------------------------------------

TEST(Bvh, RealBandaiNamcoAnd100StyleFiles) {
    const fs::path data = shared_dir() / "data";
    if (!fs::is_directory(data)) GTEST_SKIP() << "SKIPPED: shared data not found at " << data << " (set VMDM_SHARED)";
    const auto bn = vmdm::read_bvh((data / "bandai-namco/dataset-1/data/dataset-1_bow_active_001.bvh").string());
    EXPECT_EQ(bn.skeleton.num_joints(), 22);
    EXPECT_EQ(bn.num_frames, 128);
    EXPECT_DOUBLE_EQ(bn.fps, 30.0);
    EXPECT_EQ(bn.animated_offsets.size(), size_t(128 * 22));
    // cm detected: the Spine OFFSET 15.7357 cm.
    EXPECT_NEAR(bn.skeleton.offsets[bn.skeleton.find("Spine")].x(), 0.157357, 1e-12);
    const auto st = vmdm::read_bvh((data / "100style/example_100style_skeleton.bvh").string());
    EXPECT_EQ(st.skeleton.num_joints(), 23);
    EXPECT_EQ(st.num_frames, 2540);
    EXPECT_TRUE(st.animated_offsets.empty());
    EXPECT_NEAR(st.skeleton.end_sites[st.skeleton.find("Head")].y(), 0.17121337, 1e-12);
    // Standing figure: ~1.6-1.9 m between the lowest and highest joint at frame 0.
    const auto P = st.world_positions();
    double lo = 1e9, hi = -1e9;
    for (int j = 0; j < 23; ++j) lo = std::min(lo, P[j].y()), hi = std::max(hi, P[j].y());
    EXPECT_GT(hi - lo, 1.4);
    EXPECT_LT(hi - lo, 2.0);
}

// ---- writer -----------------------------------------------------------------------------------

namespace {

// SMPL FK in plain Eigen: positions (F x 24) in SMPL joint order.
std::vector<Vector3d> smpl_fk(const std::vector<double>& poses, const std::vector<double>& trans) {
    const auto& s = vmdm::Skeleton::smpl24();
    const auto off = s.offsets();
    const size_t F = trans.size() / 3;
    std::vector<Vector3d> P(F * 24);
    for (size_t f = 0; f < F; ++f) {
        std::vector<Matrix3d> G(24);
        for (int j = 0; j < 24; ++j) {
            const Vector3d aa = Eigen::Map<const Vector3d>(&poses[(f * 24 + j) * 3]);
            const Matrix3d L = aa.norm() > 0 ? Matrix3d(Eigen::AngleAxisd(aa.norm(), aa.normalized())) : Matrix3d::Identity();
            const int p = s.parents[j];
            G[j] = p < 0 ? L : Matrix3d(G[p] * L);
            const Vector3d offset = Eigen::Map<const Vector3d>(&off[3 * j]);
            P[f * 24 + j] = p < 0 ? Vector3d(Eigen::Map<const Vector3d>(&trans[3 * f])) : Vector3d(P[f * 24 + p] + G[p] * offset);
        }
    }
    return P;
}

void random_motion(int F, std::vector<double>& poses, std::vector<double>& trans) {
    std::mt19937 rng(7);
    std::normal_distribution<double> n;
    std::uniform_real_distribution<double> u(0.0, M_PI);
    poses.assign(F * 72, 0.0);
    trans.assign(F * 3, 0.0);
    for (int f = 1; f < F; ++f)
        for (int j = 0; j < 24; ++j) {
            Vector3d a(n(rng), n(rng), n(rng));
            a = a.normalized() * u(rng);
            if (f == 1) a = {0, M_PI / 2, 0};   // gimbal lock of Z Y X, both signs
            if (f == 2) a = {0, -M_PI / 2, 0};
            if (f == 3) a = {M_PI, 0, 0};       // half turn
            for (int k = 0; k < 3; ++k) poses[(f * 24 + j) * 3 + k] = a[k];
        }
    for (auto& t : trans) t = n(rng);
}

}  // namespace

TEST(BvhWriter, SmplRoundTripGivesTheSameJointPositions) {
    std::vector<double> poses, trans;
    random_motion(12, poses, trans);
    const auto expected = smpl_fk(poses, trans);
    const auto& s = vmdm::Skeleton::smpl24();
    for (double units : {100.0, 1.0}) {
        const auto m = vmdm::read_bvh_string(vmdm::bvh_smpl_to_string(poses, trans, 30.0, units), "smpl.bvh", 1.0 / units);
        ASSERT_EQ(m.num_frames, 12);
        ASSERT_EQ(m.skeleton.num_joints(), 24);
        EXPECT_DOUBLE_EQ(m.fps, 30.0);
        const auto P = m.world_positions();
        double err = 0;
        for (int f = 0; f < 12; ++f)
            for (int j = 0; j < 24; ++j) err = std::max(err, (P[f * 24 + m.skeleton.find(s.names[j])] - expected[f * 24 + j]).norm());
        EXPECT_LT(err, 1e-5) << "units per metre " << units;
        for (int j : {10, 11, 15, 22, 23}) EXPECT_GT(m.skeleton.end_sites[m.skeleton.find(s.names[j])].norm(), 0.01);
    }
    // Auto units read the centimetre file as centimetres.
    const auto cm = vmdm::read_bvh_string(vmdm::bvh_smpl_to_string(poses, trans, 30.0), "smpl.bvh");
    EXPECT_NEAR(cm.root_positions[5].x(), trans[15], 1e-7);
}

TEST(BvhWriter, EulerAnglesStayContinuous) {
    // A joint turning steadily about Z through several turns: written angles never jump.
    const int F = 200;
    std::vector<double> poses(F * 72, 0.0), trans(F * 3, 0.0);
    for (int f = 0; f < F; ++f) {
        const Matrix3d R = rot(2, 7.3 * f) * rot(1, 20) * rot(0, 10);
        const Eigen::AngleAxisd aa(R);
        for (int k = 0; k < 3; ++k) poses[f * 72 + k] = aa.axis()[k] * aa.angle();
    }
    const std::string text = vmdm::bvh_smpl_to_string(poses, trans, 30.0);
    std::istringstream in(text.substr(text.find("Frame Time:")));
    std::string line;
    std::getline(in, line);
    double prev_z = 0;
    for (int f = 0; f < F; ++f) {
        std::getline(in, line);
        std::istringstream v(line);
        double x, y, z;
        v >> x >> y >> z >> z;  // root position, then Zrotation
        if (f > 0) EXPECT_NEAR(z - prev_z, 7.3, 1e-4) << "frame " << f;
        prev_z = z;
    }
}

TEST(BvhWriter, WritesAtomicallyAndRejectsBadInput) {
    std::vector<double> poses, trans;
    random_motion(4, poses, trans);
    const fs::path dir = fs::temp_directory_path() / ("vmdm_bvhw_" + std::to_string(std::random_device{}()));
    fs::create_directories(dir);
    const fs::path p = dir / "out.bvh";
    std::ofstream(p) << "old";
    vmdm::write_bvh_smpl(p.string(), poses, trans, 30.0);
    EXPECT_EQ(std::distance(fs::directory_iterator(dir), fs::directory_iterator()), 1);  // no temporary left
    EXPECT_EQ(vmdm::read_bvh(p.string()).num_frames, 4);
    std::vector<double> bad = poses;
    bad[100] = NAN;
    EXPECT_THROW(vmdm::write_bvh_smpl(p.string(), bad, trans, 30.0), std::invalid_argument);
    EXPECT_THROW(vmdm::write_bvh_smpl(p.string(), std::vector<double>(poses.begin(), poses.end() - 3), trans, 30.0), std::invalid_argument);
    EXPECT_THROW(vmdm::write_bvh_smpl(p.string(), poses, trans, 0.0), std::invalid_argument);
    EXPECT_THROW(vmdm::write_bvh_smpl(p.string(), poses, trans, 30.0, -1.0), std::invalid_argument);
    EXPECT_THROW(vmdm::write_bvh_smpl((dir / "no" / "such" / "dir.bvh").string(), poses, trans, 30.0), std::runtime_error);
    EXPECT_EQ(vmdm::read_bvh(p.string()).num_frames, 4);  // the good file is untouched by the failures
    fs::remove_all(dir);
}

// ---- size limits (issue 13) ----

namespace {
// ROOT with one rotation channel, then `joints - 1` children of the root without channels.
std::string flat_hierarchy(int joints) {
    std::string s = "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 1 Zrotation\n";
    for (int j = 1; j < joints; ++j) s += "JOINT j" + std::to_string(j) + "\n{\nOFFSET 0 1 0\nCHANNELS 0\n}\n";
    return s + "}\n";
}
std::string with_frames(const std::string& hierarchy, int frames) {
    std::string s = hierarchy + "MOTION\nFrames: " + std::to_string(frames) + "\nFrame Time: 0.01\n";
    for (int f = 0; f < frames; ++f) s += "0\n";
    return s;
}
}  // namespace

TEST(BvhLimits, JointFramesAreBoundedByTheFileSize) {
    // 400 joints without values: each 2-byte motion line would add 400 poses (~40 kB).
    const std::string h = flat_hierarchy(400);
    EXPECT_EQ(vmdm::read_bvh_string(with_frames(h, 100), "ok.bvh", 1.0).num_frames, 100);
    const std::string big = with_frames(h, 20000);
    try {
        vmdm::read_bvh_string(big, "big.bvh", 1.0);
        FAIL() << "a file of " << big.size() << " bytes asking for 400 x 20000 poses was read";
    } catch (const vmdm::MotionFileError& e) {
        EXPECT_EQ(e.file(), "big.bvh");
        EXPECT_GT(e.line(), 0);
        EXPECT_NE(std::string(e.what()).find("joint-frames per byte"), std::string::npos) << e.what();
        EXPECT_NE(std::string(e.what()).find("for 400 joints"), std::string::npos) << e.what();
    }
}

TEST(BvhLimits, HierarchyDepthAndJointCount) {
    auto chain = [](int joints) {
        std::string s = "HIERARCHY\nROOT j0\n{\nOFFSET 0 0 0\nCHANNELS 1 Zrotation\n";
        for (int j = 1; j < joints; ++j) s += "JOINT j" + std::to_string(j) + "\n{\nOFFSET 0 1 0\nCHANNELS 0\n";
        for (int j = 0; j < joints; ++j) s += "}\n";
        return s + "MOTION\nFrames: 1\nFrame Time: 0.01\n5\n";
    };
    EXPECT_EQ(vmdm::read_bvh_string(chain(1000), "deep.bvh", 1.0).skeleton.num_joints(), 1000);
    try {
        vmdm::read_bvh_string(chain(1001), "deeper.bvh", 1.0);
        FAIL() << "a hierarchy 1001 deep was read";
    } catch (const vmdm::MotionFileError& e) {
        EXPECT_NE(std::string(e.what()).find("at most 1000 joints deep"), std::string::npos) << e.what();
        EXPECT_EQ(e.line(), 5 + 4 * 999 + 1);  // the JOINT line of the 1001st joint
    }
    EXPECT_EQ(vmdm::read_bvh_string(with_frames(flat_hierarchy(10000), 0), "wide.bvh", 1.0).skeleton.num_joints(), 10000);
    try {
        vmdm::read_bvh_string(with_frames(flat_hierarchy(10001), 0), "wider.bvh", 1.0);
        FAIL() << "10001 joints were read";
    } catch (const vmdm::MotionFileError& e) {
        EXPECT_NE(std::string(e.what()).find("at most 10000 joints"), std::string::npos) << e.what();
    }
}
