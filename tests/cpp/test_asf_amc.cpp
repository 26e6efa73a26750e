// ASF/AMC reader: closed-form cases, units, every malformed-input kind, CMU subject 02.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>

#include "vmdm/io/asf_amc.h"
#include "test_support.h"

namespace fs = std::filesystem;
using vmdm::test::shared_dir;
using vmdm::test::rot;
using vmdm::test::expect_near;
using Eigen::Matrix3d;
using Eigen::Vector3d;

namespace {

// Root, bone "up" (0 1 0, length 1, dof rz) and its child "side" (1 0 0, length 2, axis `side_axis`,
// dof `side_dof`).
std::string asf(const std::string& side_axis = "0 0 0 XYZ", const std::string& side_dof = "rx",
                const std::string& root_order = "TX TY TZ RX RY RZ", const std::string& units = "length 1\n  angle deg") {
    return "# test skeleton\n:version 1.10\n:name test\n:units\n  mass 1.0\n  " + units +
           "\n:documentation\n  free text : here\n:root\n   order " + root_order +
           "\n   axis XYZ\n   position 0 0 0\n   orientation 0 0 0\n:bonedata\n  begin\n     id 1\n     name up\n"
           "     direction 0 1 0\n     length 1\n     axis 0 0 0  XYZ\n    dof rz\n    limits (-180.0 180.0)\n  end\n"
           "  begin\n     id 2\n     name side\n     direction 1 0 0\n     length 2\n     axis " + side_axis +
           "\n    dof " + side_dof + "\n    limits (-inf inf)\n" + (side_dof.find(' ') != std::string::npos ? "           (-10 10)\n" : "") +
           "  end\n:hierarchy\n  begin\n    root up\n    up side\n  end\n";
}

// Expects a MotionFileError naming `file`, `line` and `what`.
template <class F>
void expect_error(F&& read, const std::string& file, int line, const std::string& what) {
    try {
        read();
        ADD_FAILURE() << "no error; expected " << file << ":" << line << ": " << what;
    } catch (const vmdm::MotionFileError& e) {
        const std::string msg = e.what();
        EXPECT_NE(msg.find(file + ":" + std::to_string(line) + ":"), std::string::npos) << msg;
        EXPECT_NE(msg.find(what), std::string::npos) << msg;
    }
}

}  // namespace

TEST(AsfAmc, ChainWithKnownRotations) {
    // Frame 1: "up" turned +90 deg about Z, so its segment (0, 1, 0) points to -X; "side" not turned.
    // Frame 2: the root moved and turned 90 deg about Y; "side" turned 90 deg about X (no effect on its
    // segment along X).
    const std::string amc = ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\nup 90\nside 0\n2\nroot 1 2 3 0 90 0\nup 0\nside 90\n";
    const auto m = vmdm::read_asf_amc_strings(asf(), amc, "t.asf", "t.amc", 120.0, 1.0);
    ASSERT_EQ(m.num_frames, 2);
    EXPECT_EQ(m.skeleton.names, (std::vector<std::string>{"root", "up", "side"}));
    EXPECT_EQ(m.skeleton.parents, (std::vector<int>{-1, 0, 1}));
    // Joints sit where their bones start: "up" at the root, "side" at the end of "up".
    expect_near(m.skeleton.offsets[1], {0, 0, 0});
    expect_near(m.skeleton.offsets[2], {0, 1, 0});
    expect_near(m.skeleton.end_sites[2], {2, 0, 0});  // the leaf bone's own segment
    expect_near(m.skeleton.end_sites[1], {0, 0, 0});
    const auto P = m.world_positions();
    const auto G = m.world_rotations();
    expect_near(P[0], {0, 0, 0});
    expect_near(P[2], {-1, 0, 0});
    expect_near(P[2] + G[2] * m.skeleton.end_sites[2], {-1, 2, 0});
    // Frame 2: Ry(90) maps (0,1,0) to itself and (2,0,0) to (0,0,-2).
    expect_near(P[3], {1, 2, 3});
    expect_near(P[5], {1, 3, 3});
    expect_near(P[5] + G[5] * m.skeleton.end_sites[2], {1, 3, 1});
    EXPECT_DOUBLE_EQ(m.fps, 120.0);
}

TEST(AsfAmc, AxisFrameConjugatesTheDofRotation) {
    // side's axis frame C = Rz(90): its local x axis is world +Y, so "rx 90" turns about world Y,
    // taking the segment (2, 0, 0) to (0, 0, -2): L = C Rx(90) C^-1 = Ry(90).
    const std::string amc = "1\nroot 0 0 0 0 0 0\nup 0\nside 90\n";
    const auto m = vmdm::read_asf_amc_strings(asf("0 0 90 XYZ"), amc, "t.asf", "t.amc", 120.0, 1.0);
    EXPECT_LT((m.local_rotations[2] - rot(1, 90)).norm(), 1e-12);
    const auto P = m.world_positions();
    const auto G = m.world_rotations();
    expect_near(P[2] + G[2] * m.skeleton.end_sites[2], {0, 1, -2});
    // Axis angles are x, y, z applied in the order of the letters: ZYX gives Rx Ry Rz.
    const auto zyx = vmdm::read_asf_amc_strings(asf("90 0 90 ZYX", "rx"), "1\nroot 0 0 0 0 0 0\nup 0\nside 30\n", "t.asf",
                                                "t.amc", 120.0, 1.0);
    const Matrix3d C = rot(0, 90) * rot(1, 0) * rot(2, 90);
    EXPECT_LT((zyx.local_rotations[2] - C * rot(0, 30) * C.transpose()).norm(), 1e-12);
}

TEST(AsfAmc, DofOrderIsTheApplicationOrder) {
    // dof "rx ry" with values (90, 90): x first, then y (M = Ry Rx); "ry rx" with (90, 90): M = Rx Ry.
    const std::string amc = "1\nroot 0 0 0 0 0 0\nup 0\nside 90 90\n";
    const auto xy = vmdm::read_asf_amc_strings(asf("0 0 0 XYZ", "rx ry"), amc, "t.asf", "t.amc", 120.0, 1.0);
    const auto yx = vmdm::read_asf_amc_strings(asf("0 0 0 XYZ", "ry rx"), amc, "t.asf", "t.amc", 120.0, 1.0);
    EXPECT_LT((xy.local_rotations[2] - rot(1, 90) * rot(0, 90)).norm(), 1e-12);
    EXPECT_LT((yx.local_rotations[2] - rot(0, 90) * rot(1, 90)).norm(), 1e-12);
    // The root's values follow its order line, rotations applied in that order too.
    const auto root = vmdm::read_asf_amc_strings(asf("0 0 0 XYZ", "rx", "RZ RX TY"), "1\nroot 90 90 5\nup 0\nside 0\n",
                                                 "t.asf", "t.amc", 120.0, 1.0);
    EXPECT_LT((root.local_rotations[0] - rot(0, 90) * rot(2, 90)).norm(), 1e-12);
    expect_near(root.root_positions[0], {0, 5, 0});  // no TX/TZ dof: the ASF position's 0
}

TEST(AsfAmc, UnitsLengthAndAngle) {
    // CMU convention: metres = value * 0.0254 / length. A bone of length 0.45 with length 0.45 is one inch.
    const std::string amc = "1\nroot 0.45 0 0 0 0 0\nup 0\nside 0\n";
    auto m = vmdm::read_asf_amc_strings(asf("0 0 0 XYZ", "rx", "TX TY TZ RX RY RZ", "length 0.45\n  angle deg"), amc);
    expect_near(m.skeleton.offsets[2], {0, 0.0254 / 0.45, 0}, 1e-15);
    expect_near(m.root_positions[0], {0.0254, 0, 0}, 1e-15);
    // Radians from the ASF; an AMC :DEGREES line overrides it.
    const std::string amc_rad = "1\nroot 0 0 0 0 0 0\nup 1.5707963267948966\nside 0\n";
    m = vmdm::read_asf_amc_strings(asf("0 0 0 XYZ", "rx", "TX TY TZ RX RY RZ", "length 1\n  angle rad"), amc_rad, "a", "b", 120, 1.0);
    EXPECT_LT((m.local_rotations[1] - rot(2, 90)).norm(), 1e-12);
    m = vmdm::read_asf_amc_strings(asf("0 0 0 XYZ", "rx", "TX TY TZ RX RY RZ", "length 1\n  angle rad"), ":DEGREES\n1\nroot 0 0 0 0 0 0\nup 90\nside 0\n",
                                   "a", "b", 120, 1.0);
    EXPECT_LT((m.local_rotations[1] - rot(2, 90)).norm(), 1e-12);
    EXPECT_THROW(vmdm::read_asf_amc_strings(asf(), amc, "a", "b", 0.0), std::invalid_argument);
    EXPECT_THROW(vmdm::read_asf_amc_strings(asf(), amc, "a", "b", 120.0, -1.0), std::invalid_argument);
    // An empty AMC: the skeleton alone.
    EXPECT_EQ(vmdm::read_asf_amc_strings(asf(), "").num_frames, 0);
}

TEST(AsfAmc, CrlfFilesEqualLfFiles) {
    const std::string amc = ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 1 2 3 10 20 30\nup 40\nside 50\n2\nroot 1 2 3 -10 -20 -30\nup -40\nside -50\n";
    auto crlf = [](const std::string& s) {
        std::string out;
        for (char c : s) out += c == '\n' ? std::string("\r\n") : std::string(1, c);
        return out;
    };
    const fs::path dir = fs::temp_directory_path() / ("vmdm_asf_" + std::to_string(std::random_device{}()));
    fs::create_directories(dir);
    std::ofstream(dir / "a.asf", std::ios::binary) << asf();
    std::ofstream(dir / "a.amc", std::ios::binary) << amc;
    std::ofstream(dir / "b.asf", std::ios::binary) << crlf(asf());
    std::ofstream(dir / "b.amc", std::ios::binary) << crlf(amc);
    const auto a = vmdm::read_asf_amc((dir / "a.asf").string(), (dir / "a.amc").string());
    const auto b = vmdm::read_asf_amc((dir / "b.asf").string(), (dir / "b.amc").string());
    EXPECT_EQ(a.world_positions(), b.world_positions());
    EXPECT_EQ(a.local_rotations, b.local_rotations);
    EXPECT_EQ(a.num_frames, 2);
    expect_error([&] { vmdm::read_asf_amc((dir / "a.asf").string(), (dir / "missing.amc").string()); },
                 (dir / "missing.amc").string(), 0, "cannot open");
    std::ofstream(dir / "bad.amc", std::ios::binary) << crlf("1\nroot 1 2 3\n");
    expect_error([&] { vmdm::read_asf_amc((dir / "a.asf").string(), (dir / "bad.amc").string()); }, (dir / "bad.amc").string(), 2,
                 "expected 6 value(s) for 'root'");
    fs::remove_all(dir);
}

TEST(AsfAmc, EveryMalformedAsfIsRejectedWithFileAndLine) {
    const std::string good = asf();
    auto replace = [&](const std::string& from, const std::string& to) {
        std::string s = good;
        const size_t pos = s.find(from);
        EXPECT_NE(pos, std::string::npos) << from;
        return s.replace(pos, from.size(), to);
    };
    auto read = [](const std::string& text) { return [text] { vmdm::read_asf_amc_strings(text, "", "s.asf", "m.amc"); }; };
    // Line numbers of `good`: 1 comment, 2 :version, 3 :name, 4 :units, 5 mass, 6 length, 7 angle,
    // 8 :documentation, 9 text, 10 :root, 11 order, 12 axis, 13 position, 14 orientation, 15 :bonedata,
    // 16 begin, 17 id, 18 name up, 19 direction, 20 length, 21 axis, 22 dof, 23 limits, 24 end, 25 begin,
    // 26 id, 27 name side, 28 direction, 29 length, 30 axis, 31 dof, 32 limits, 33 end, 34 :hierarchy,
    // 35 begin, 36 root up, 37 up side, 38 end.
    expect_error(read(""), "s.asf", 0, "got an empty file");
    expect_error(read(replace(":units", ":unit")), "s.asf", 4, "unknown section ':unit'");
    expect_error(read(replace("angle deg", "angle grad")), "s.asf", 7, "expected 'angle deg' or 'angle rad'");
    expect_error(read(replace("length 1\n  angle", "length 0\n  angle")), "s.asf", 6, "expected a positive length unit");
    expect_error(read(replace("   axis XYZ", "   axis XYY")), "s.asf", 12, "expected an axis order such as XYZ");
    expect_error(read(replace("order TX", "order QX")), "s.asf", 11, "expected TX, TY, TZ, RX, RY or RZ");
    expect_error(read(replace("position 0 0 0", "position 0 0 nan")), "s.asf", 13, "expected a finite number (root position z)");
    expect_error(read(replace("     length 1\n", "     lenght 1\n")), "s.asf", 20, "unknown keyword 'lenght' in a bone");
    expect_error(read(replace("     direction 0 1 0\n", "     direction 0 1\n")), "s.asf", 19, "expected 3 value(s) after 'direction'");
    expect_error(read(replace("dof rz", "dof tz")), "s.asf", 22, "expected rotation dofs rx, ry, rz on a bone");
    expect_error(read(replace("dof rz", "dof rz rz")), "s.asf", 22, "expected each dof at most once");
    expect_error(read(replace("limits (-180.0 180.0)", "limits (-180.0)")), "s.asf", 24, "expected 2 limit values");
    expect_error(read(replace("limits (-180.0 180.0)", "limits (-180.0 180.0 3)")), "s.asf", 23, "expected 2 limit values (a (min max) pair per dof), got more");
    expect_error(read(replace("name side", "name up")), "s.asf", 27, "expected unique bone names, got a second bone 'up' (first at line 16)");
    expect_error(read(replace("  end\n  begin\n     id 2", "  begin\n     id 2")), "s.asf", 24, "expected 'end' closing the bone begun at line 16");
    expect_error(read(replace("  end\n:hierarchy", ":hierarchy")), "s.asf", 33, "expected 'end' closing the bone begun at line 25, got ':hierarchy'");
    expect_error(read(replace("    up side\n  end\n", "    up side\n")), "s.asf", 37, "unexpected end of file: expected 'end' closing :hierarchy");
    expect_error(read(replace("    up side\n", "    up sider\n")), "s.asf", 37, "unknown bone 'sider' in :hierarchy");
    expect_error(read(replace("    up side\n", "    up side\n    root side\n")), "s.asf", 38, "expected each bone to have one parent, got a second parent for 'side'");
    expect_error(read(replace("    up side\n", "")), "s.asf", 25, "expected bone 'side' to be connected to the root in :hierarchy");
    expect_error(read(replace("    root up\n    up side\n", "    up side\n    side up\n")), "s.asf", 16, "expected bone 'up' to be connected to the root");
    expect_error(read(good.substr(0, good.find(":hierarchy"))), "s.asf", 33, "unexpected end of file: expected a :hierarchy section");
    expect_error(read(good.substr(0, good.find("     length 1\n     axis 0 0 0  XYZ\n    dof rz"))), "s.asf", 19, "unexpected end of file: expected 'end' closing the bone begun at line 16");
    expect_error(read(replace(":hierarchy\n  begin", ":hierarchy\n  start")), "s.asf", 35, "expected 'begin' after :hierarchy");
}

TEST(AsfAmc, EveryMalformedAmcIsRejectedWithFileAndLine) {
    const std::string a = asf();
    auto read = [&](const std::string& amc) { return [&a, amc] { vmdm::read_asf_amc_strings(a, amc, "s.asf", "m.amc"); }; };
    const std::string f1 = "1\nroot 0 0 0 0 0 0\nup 0\nside 0\n";
    EXPECT_NO_THROW(read(f1)());
    expect_error(read("root 0 0 0 0 0 0\n"), "m.amc", 1, "expected a frame number before bone values");
    expect_error(read(":FULLY-SPECIFIED\n:METRES\n"), "m.amc", 2, "unknown keyword ':METRES'");
    expect_error(read(f1 + "2\nroot 0 0 0 0 0\n"), "m.amc", 6, "expected 6 value(s) for 'root' (its dofs in the ASF), got 5");
    expect_error(read(f1 + "2\nroot 0 0 0 0 0 0\nup 0 1\n"), "m.amc", 7, "expected 1 value(s) for 'up'");
    expect_error(read(f1 + "2\nroot 0 0 0 0 0 0\nup nan\n"), "m.amc", 7, "expected a finite number (up value 1), got 'nan'");
    expect_error(read(f1 + "2\nroot 0 0 0 0 0 0\nup -inf\n"), "m.amc", 7, "expected a finite number");
    expect_error(read(f1 + "2\nroot 0 0 0 0 0 0\nup 1,5\n"), "m.amc", 7, "expected a number (up value 1), got '1,5'");
    expect_error(read(f1 + "2\nroot 0 0 0 0 0 0\nhand 0\n"), "m.amc", 7, "unknown bone 'hand': not in the ASF skeleton");
    expect_error(read(f1 + "2\nroot 0 0 0 0 0 0\nup 0\nup 0\n"), "m.amc", 8, "expected one line for 'up' in frame 2, got a second one");
    expect_error(read(f1 + "3\nroot 0 0 0 0 0 0\nup 0\nside 0\n"), "m.amc", 5, "expected frame number 2, got '3'");
    expect_error(read(f1 + "2\nroot 0 0 0 0 0 0\nside 0\n"), "m.amc", 5, "expected values for 'up' in frame 2, got none");  // truncated frame
    expect_error(read(f1 + "2\n"), "m.amc", 5, "expected values for 'root' in frame 2, got none");                       // truncated file
}

TEST(AsfAmc, CmuSubject02WalkIsPlausible) {
    const fs::path dir = shared_dir() / "data" / "cmu" / "02";
    if (!fs::is_directory(dir)) GTEST_SKIP() << "SKIPPED: shared data not found at " << dir << " (set VMDM_SHARED)";
    const auto m = vmdm::read_asf_amc((dir / "02.asf").string(), (dir / "02_01.amc").string());
    const auto& s = m.skeleton;
    ASSERT_EQ(s.num_joints(), 31);  // the root and 30 bones
    EXPECT_EQ(m.num_frames, 343);
    const int J = s.num_joints();
    const auto P = m.world_positions();
    const auto G = m.world_rotations();
    // Floor near y = 0, head top 1.5-1.9 m above it, bones rigid over the frames.
    double floor = 1e9, max_bone_change = 0;
    for (int f = 0; f < m.num_frames; ++f)
        for (const char* foot : {"lfoot", "rfoot", "ltoes", "rtoes"}) floor = std::min(floor, P[f * J + s.find(foot)].y());
    const int head = s.find("head");
    const double head_top = (P[head] + G[head] * s.end_sites[head]).y();
    EXPECT_NEAR(floor, 0.0, 0.05);
    EXPECT_GT(head_top - floor, 1.5);
    EXPECT_LT(head_top - floor, 1.9);
    for (int f = 1; f < m.num_frames; ++f)
        for (int j = 1; j < J; ++j) {
            const double l0 = (P[j] - P[s.parents[j]]).norm(), l = (P[f * J + j] - P[f * J + s.parents[j]]).norm();
            max_bone_change = std::max(max_bone_change, std::abs(l - l0));
        }
    EXPECT_LT(max_bone_change, 1e-9);
    // The femur is 7.59371 file units = 0.4286 m; the tibia 7.28717 = 0.4113 m.
    EXPECT_NEAR((P[s.find("ltibia")] - P[s.find("lfemur")]).norm(), 7.59371 * 0.0254 / 0.45, 1e-9);
    EXPECT_NEAR((P[s.find("lfoot")] - P[s.find("ltibia")]).norm(), 7.28717 * 0.0254 / 0.45, 1e-9);
}

// ---- size limits (issue 13) ----

namespace {
// A root and `bones` bones without dofs, all children of the root (or a chain when `chain`).
std::string many_bones_asf(int bones, bool chain) {
    std::string s = ":units\n  length 1\n  angle deg\n:root\n  order TX TY TZ RX RY RZ\n  axis XYZ\n  position 0 0 0\n"
                    "  orientation 0 0 0\n:bonedata\n";
    for (int b = 0; b < bones; ++b)
        s += "begin\nname b" + std::to_string(b) + "\ndirection 0 1 0\nlength 1\naxis 0 0 0 XYZ\nend\n";
    s += ":hierarchy\nbegin\n";
    if (chain) {
        s += "root b0\n";
        for (int b = 1; b < bones; ++b) s += "b" + std::to_string(b - 1) + " b" + std::to_string(b) + "\n";
    } else {
        s += "root";
        for (int b = 0; b < bones; ++b) s += " b" + std::to_string(b);
        s += "\n";
    }
    return s + "end\n";
}
std::string root_only_frames(int frames) {
    std::string s = ":FULLY-SPECIFIED\n:DEGREES\n";
    for (int f = 1; f <= frames; ++f) s += std::to_string(f) + "\nroot 0 0 0 0 0 0\n";
    return s;
}
}  // namespace

TEST(AsfAmcLimits, JointFramesAreBoundedByTheFileSize) {
    const std::string asf = many_bones_asf(1000, false);  // 1001 joints, ~60 kB
    EXPECT_EQ(vmdm::read_asf_amc_strings(asf, root_only_frames(50)).num_frames, 50);
    const std::string amc = root_only_frames(5000);       // ~100 kB asking for 5 M poses
    try {
        vmdm::read_asf_amc_strings(asf, amc, "x.asf", "x.amc");
        FAIL() << "5000 frames of 1001 joints were read from " << asf.size() + amc.size() << " bytes";
    } catch (const vmdm::MotionFileError& e) {
        EXPECT_EQ(e.file(), "x.amc");
        EXPECT_GT(e.line(), 0);
        EXPECT_NE(std::string(e.what()).find("for 1001 joints"), std::string::npos) << e.what();
    }
}

TEST(AsfAmcLimits, HierarchyDepthAndBoneCount) {
    EXPECT_EQ(vmdm::read_asf_amc_strings(many_bones_asf(1000, true), "").skeleton.num_joints(), 1001);
    try {
        vmdm::read_asf_amc_strings(many_bones_asf(1001, true), "", "deep.asf");
        FAIL() << "a chain of 1001 bones was read";
    } catch (const vmdm::MotionFileError& e) {
        EXPECT_EQ(e.file(), "deep.asf");
        EXPECT_NE(std::string(e.what()).find("at most 1000 bones deep"), std::string::npos) << e.what();
        EXPECT_NE(std::string(e.what()).find("'b1000'"), std::string::npos) << e.what();
    }
    EXPECT_EQ(vmdm::read_asf_amc_strings(many_bones_asf(9999, false), "").skeleton.num_joints(), 10000);
    try {
        vmdm::read_asf_amc_strings(many_bones_asf(10000, false), "", "wide.asf");
        FAIL() << "10000 bones were read";
    } catch (const vmdm::MotionFileError& e) {
        EXPECT_NE(std::string(e.what()).find("at most 9999 bones"), std::string::npos) << e.what();
    }
}
