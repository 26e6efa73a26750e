// BVH reader (any hierarchy, channel layout and unit) and SMPL BVH writer. See bvh.h for the rules.
#include "vmdm/io/bvh.h"

#include "vmdm/io/atomic_file.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <stdexcept>
#include <unordered_map>

#include "text_lines.h"
#include "vmdm/geometry/skeleton.h"

namespace vmdm {

namespace {

using namespace io_detail;
constexpr double kPi = 3.14159265358979323846;
constexpr double kDegToRad = kPi / 180.0;

// A channel is an axis (0, 1, 2 = X, Y, Z) of either a translation or a rotation.
struct Channel {
    bool rotation;
    int axis;
};

struct BvhJoint {
    std::string name;
    int parent = -1;
    Eigen::Vector3d offset = Eigen::Vector3d::Zero();
    bool has_offset = false;
    bool has_channels = false;
    std::vector<Channel> channels;
    int first_channel = 0;  // index of its first value on a motion line
    bool has_position = false;
    Eigen::Vector3d end_site = Eigen::Vector3d::Zero();
    bool has_end_site = false;
};

Eigen::Matrix3d axis_rotation(int axis, double radians) {
    return Eigen::AngleAxisd(radians, Eigen::Vector3d::Unit(axis)).toRotationMatrix();
}

class BvhParser {
public:
    BvhParser(std::string_view text, std::string name) : lines_(text), name_(std::move(name)), bytes_(text.size()) {}

    // Parses the whole file; lengths stay in file units.
    SourceMotion parse() {
        parse_hierarchy();
        parse_motion_header();
        SourceMotion m = build_skeleton();
        parse_frames(m);
        return m;
    }

private:
    LineReader lines_;
    std::string name_;
    size_t bytes_;  // size of the text, for the size limits
    std::string_view line_;
    std::vector<std::string_view> tokens_;
    std::vector<BvhJoint> joints_;
    std::unordered_map<std::string, int> name_lines_;  // joint name -> line declaring it
    int num_channels_ = 0;
    long long declared_frames_ = 0;
    int frames_line_ = 0;
    double frame_time_ = 0.0;

    [[noreturn]] void fail(const std::string& what) const { throw MotionFileError(name_, lines_.line_number(), what); }

    // Advances to the next line with any tokens; false at the end of the file.
    bool next_line() {
        while (lines_.next(line_)) {
            tokens_ = split_tokens(line_);
            if (!tokens_.empty()) return true;
        }
        tokens_.clear();
        return false;
    }

    std::string keyword() const { return lower(tokens_[0]); }

    double number(std::string_view tok, const char* what) const {
        double v;
        if (!parse_double(tok, v)) fail(std::string("expected a number (") + what + "), got " + show(tok));
        if (!std::isfinite(v)) fail(std::string("expected a finite number (") + what + "), got " + show(tok));
        return v;
    }

    Eigen::Vector3d offset_values(const std::string& whose) const {
        if (tokens_.size() != 4)
            fail("expected OFFSET with 3 numbers for " + whose + ", got " + std::to_string(tokens_.size() - 1) + " values");
        return {number(tokens_[1], "OFFSET x"), number(tokens_[2], "OFFSET y"), number(tokens_[3], "OFFSET z")};
    }

    // One open block of the hierarchy: a joint or an End Site, with or without its '{' seen yet.
    struct Block {
        int joint;
        bool end_site;
        bool opened;
        bool has_offset;
        int line;
    };

    void start_joint(int parent, std::vector<Block>& stack) {
        // The name is every token after the keyword, joined with '_' as Blender does; a trailing
        // '{' on the same line opens the block.
        std::vector<std::string_view> parts(tokens_.begin() + 1, tokens_.end());
        const bool opened = !parts.empty() && parts.back() == "{";
        if (opened) parts.pop_back();
        if (parts.empty()) fail("expected a joint name after " + std::string(tokens_[0]));
        if (joints_.size() >= static_cast<size_t>(kMaxJoints))
            fail("expected at most " + std::to_string(kMaxJoints) + " joints, got more");
        if (stack.size() >= static_cast<size_t>(kMaxHierarchyDepth))
            fail("expected a hierarchy at most " + std::to_string(kMaxHierarchyDepth) + " joints deep, got a deeper joint");
        std::string name(parts[0]);
        for (size_t i = 1; i < parts.size(); ++i) name += "_" + std::string(parts[i]);
        const auto [it, inserted] = name_lines_.emplace(name, lines_.line_number());
        if (!inserted)
            fail("expected unique joint names, got a second joint " + show(name) + " (first at line " +
                 std::to_string(it->second) + ")");
        BvhJoint j;
        j.name = name;
        j.parent = parent;
        joints_.push_back(j);
        stack.push_back({static_cast<int>(joints_.size()) - 1, false, opened, false, lines_.line_number()});
    }

    void parse_channels(BvhJoint& j) {
        if (j.has_channels) fail("expected one CHANNELS line for joint " + show(j.name) + ", got a second one");
        long long n;
        if (tokens_.size() < 2 || !parse_integer(tokens_[1], n) || n < 0 || n > 6)
            fail("expected CHANNELS followed by a count from 0 to 6, got " + describe_line(line_));
        if (static_cast<long long>(tokens_.size()) != n + 2)
            fail("expected " + std::to_string(n) + " channel names after CHANNELS " + std::to_string(n) + ", got " +
                 std::to_string(tokens_.size() - 2));
        bool seen[2][3] = {{false, false, false}, {false, false, false}};
        for (size_t i = 2; i < tokens_.size(); ++i) {
            const std::string c = lower(tokens_[i]);
            if (c.size() != 9 || (c[0] != 'x' && c[0] != 'y' && c[0] != 'z') ||
                (c.substr(1) != "position" && c.substr(1) != "rotation"))
                fail("expected a channel name (Xposition ... Zrotation), got " + show(tokens_[i]));
            Channel ch{c.substr(1) == "rotation", c[0] - 'x'};
            if (seen[ch.rotation][ch.axis]) fail("expected each channel at most once, got " + show(tokens_[i]) + " twice");
            seen[ch.rotation][ch.axis] = true;
            j.has_position = j.has_position || !ch.rotation;
            j.channels.push_back(ch);
        }
        // Values on a motion line follow the order in which CHANNELS lines appear in the file.
        j.first_channel = num_channels_;
        num_channels_ += static_cast<int>(n);
        j.has_channels = true;
    }

    void parse_hierarchy() {
        if (!next_line()) fail("expected HIERARCHY, got an empty file");
        if (tokens_.size() != 1 || keyword() != "hierarchy") fail("expected HIERARCHY, got " + describe_line(line_));
        if (!next_line()) fail("unexpected end of file: expected ROOT <name>");
        if (keyword() != "root") fail("expected ROOT <name>, got " + describe_line(line_));
        std::vector<Block> stack;
        start_joint(-1, stack);
        while (!stack.empty()) {
            Block& top = stack.back();
            const std::string what = top.end_site ? "the End Site of " + show(joints_[top.joint].name)
                                                  : "joint " + show(joints_[top.joint].name);
            if (!next_line())
                fail("unexpected end of file: expected '}' closing " + what + " (opened at line " + std::to_string(top.line) + ")");
            const std::string kw = keyword();
            if (!top.opened) {
                if (tokens_.size() != 1 || kw != "{") fail("expected '{' opening " + what + ", got " + describe_line(line_));
                top.opened = true;
                continue;
            }
            BvhJoint& joint = joints_[top.joint];
            if (kw == "offset") {
                if (top.has_offset) fail("expected one OFFSET in " + what + ", got a second one");
                (top.end_site ? joint.end_site : joint.offset) = offset_values(what);
                top.has_offset = true;
                if (!top.end_site) joint.has_offset = true;
            } else if (kw == "}") {
                if (tokens_.size() != 1) fail("expected '}' alone on its line, got " + describe_line(line_));
                if (!top.has_offset) fail("expected OFFSET in " + what + " before its '}'");
                if (!top.end_site && !joint.has_channels) fail("expected CHANNELS in " + what + " before its '}'");
                stack.pop_back();
            } else if (top.end_site) {
                fail("expected OFFSET or '}' in " + what + ", got " + describe_line(line_));
            } else if (kw == "channels") {
                parse_channels(joint);
            } else if (kw == "joint") {
                if (!joint.has_offset) fail("expected OFFSET in " + what + " before its first child joint");
                start_joint(top.joint, stack);
            } else if (kw == "end" && tokens_.size() >= 2 && lower(tokens_[1]) == "site") {
                if (joint.has_end_site) fail("expected at most one End Site in " + what + ", got a second one");
                joint.has_end_site = true;
                // Blender ignores a name after "End Site"; so do we. A trailing '{' opens the block.
                const bool opened = tokens_.size() >= 3 && tokens_.back() == "{";
                stack.push_back({top.joint, true, opened, false, lines_.line_number()});
            } else if (kw == "root") {
                fail("expected one ROOT per file, got a ROOT inside " + what);
            } else if (kw == "motion") {
                fail("expected '}' closing " + what + " (opened at line " + std::to_string(top.line) + "), got MOTION");
            } else {
                fail("unknown keyword " + show(tokens_[0]) + " in " + what +
                     ": expected OFFSET, CHANNELS, JOINT, End Site or '}'");
            }
        }
    }

    void parse_motion_header() {
        if (!next_line()) fail("unexpected end of file: expected MOTION after the hierarchy");
        if (keyword() == "root") fail("expected MOTION, got a second ROOT (only one skeleton per file is supported)");
        if (tokens_.size() != 1 || keyword() != "motion") fail("expected MOTION after the hierarchy, got " + describe_line(line_));

        if (!next_line()) fail("unexpected end of file: expected 'Frames: <count>'");
        std::string_view count;
        if (tokens_.size() == 2 && keyword() == "frames:") count = tokens_[1];
        else if (tokens_.size() == 3 && keyword() == "frames" && tokens_[1] == ":") count = tokens_[2];
        else fail("expected 'Frames: <count>', got " + describe_line(line_));
        if (!parse_integer(count, declared_frames_) || declared_frames_ < 0)
            fail("expected a frame count (a whole number >= 0), got " + show(count));
        if (declared_frames_ > kMaxBvhFrames)
            fail("expected at most " + std::to_string(kMaxBvhFrames) + " frames, got " + std::to_string(declared_frames_));
        frames_line_ = lines_.line_number();

        if (!next_line()) fail("unexpected end of file: expected 'Frame Time: <seconds>'");
        std::string_view dt;
        if (tokens_.size() == 3 && keyword() == "frame" && lower(tokens_[1]) == "time:") dt = tokens_[2];
        else fail("expected 'Frame Time: <seconds>', got " + describe_line(line_));
        frame_time_ = number(dt, "Frame Time");
        if (frame_time_ <= 0.0) fail("expected a positive Frame Time, got " + show(dt));
    }

    SourceMotion build_skeleton() const {
        SourceMotion m;
        m.source_path = name_;
        const double fps = 1.0 / frame_time_;
        const double rounded = std::round(fps);
        m.fps = (rounded > 0 && std::abs(fps - rounded) <= 1e-5 * rounded) ? rounded : fps;
        auto& s = m.skeleton;
        for (const auto& j : joints_) {
            s.names.push_back(j.name);
            s.parents.push_back(j.parent);
            s.offsets.push_back(j.offset);
            s.end_sites.push_back(j.end_site);
        }
        return m;
    }

    void parse_frames(SourceMotion& m) {
        const int J = static_cast<int>(joints_.size());
        bool animated_offsets = false;
        for (int j = 1; j < J; ++j) animated_offsets = animated_offsets || joints_[j].has_position;
        if (num_channels_ == 0 && declared_frames_ > 0)
            fail("expected no frames: the hierarchy declares no channels, but Frames is " + std::to_string(declared_frames_));
        std::vector<double> values(num_channels_);
        long long frames = 0;
        // Poses are stored per joint and frame: their number is bounded by the file's size (text_lines.h).
        const long long max_frames = joint_frame_budget(bytes_) / J;
        while (next_line()) {
            if (frames == declared_frames_)
                fail("expected " + std::to_string(declared_frames_) + " frames (Frames: at line " +
                     std::to_string(frames_line_) + "), got more motion lines");
            if (frames == max_frames)
                fail("expected at most " + std::to_string(max_frames) + " frames for " + std::to_string(J) +
                     " joints in a file of " + std::to_string(bytes_) + " bytes (at most " +
                     std::to_string(kJointFramesPerByte) + " joint-frames per byte), got more");
            if (static_cast<int>(tokens_.size()) != num_channels_)
                fail("expected " + std::to_string(num_channels_) + " channel values on motion line " + std::to_string(frames + 1) +
                     " (one per channel of the " + std::to_string(J) + " joints), got " + std::to_string(tokens_.size()));
            for (int c = 0; c < num_channels_; ++c) {
                if (!parse_double(tokens_[c], values[c]))
                    fail("expected a number as channel value " + std::to_string(c + 1) + ", got " + show(tokens_[c]));
                if (!std::isfinite(values[c]))
                    fail("expected a finite number as channel value " + std::to_string(c + 1) + ", got " + show(tokens_[c]));
            }
            for (int j = 0; j < J; ++j) {
                const BvhJoint& joint = joints_[j];
                Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
                Eigen::Vector3d t = Eigen::Vector3d::Zero();
                for (size_t c = 0; c < joint.channels.size(); ++c) {
                    const double v = values[joint.first_channel + c];
                    const Channel ch = joint.channels[c];
                    if (ch.rotation) R = R * axis_rotation(ch.axis, v * kDegToRad);  // listed order, left to right
                    else t[ch.axis] = v;
                }
                m.local_rotations.push_back(R);
                const Eigen::Vector3d offset = joint.has_position ? t : joint.offset;
                if (j == 0) m.root_positions.push_back(offset);
                if (animated_offsets) m.animated_offsets.push_back(offset);
            }
            ++frames;
        }
        if (frames < declared_frames_)
            fail("unexpected end of file: expected " + std::to_string(declared_frames_) + " frames (Frames: at line " +
                 std::to_string(frames_line_) + "), got " + std::to_string(frames));
        m.num_frames = static_cast<int>(frames);
    }
};

void scale_lengths(SourceMotion& m, double s) {
    for (auto& v : m.skeleton.offsets) v *= s;
    for (auto& v : m.skeleton.end_sites) v *= s;
    for (auto& v : m.root_positions) v *= s;
    for (auto& v : m.animated_offsets) v *= s;
}

}  // namespace

double detect_bvh_length_scale(const SourceMotion& m) {
    const auto& s = m.skeleton;
    const int J = s.num_joints();
    const bool posed = m.num_frames > 0;
    std::vector<Eigen::Matrix3d> G(J);
    std::vector<Eigen::Vector3d> P(J);
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(INFINITY), hi = Eigen::Vector3d::Constant(-INFINITY);
    for (int j = 0; j < J; ++j) {
        const int p = s.parents[j];
        const Eigen::Matrix3d L = posed ? m.local_rotations[j] : Eigen::Matrix3d::Identity();
        const Eigen::Vector3d offset = posed ? m.offset(0, j) : s.offsets[j];
        G[j] = p < 0 ? L : Eigen::Matrix3d(G[p] * L);
        P[j] = p < 0 ? (posed ? m.root_positions[0] : s.offsets[j]) : Eigen::Vector3d(P[p] + G[p] * offset);
        // The root is left out of the body's extent: it may be a floor marker or far from the body.
        if (p >= 0) {
            lo = lo.cwiseMin(P[j]);
            hi = hi.cwiseMax(P[j]);
        }
        if (s.end_sites[j] != Eigen::Vector3d::Zero()) {
            const Eigen::Vector3d e = P[j] + G[j] * s.end_sites[j];
            lo = lo.cwiseMin(e);
            hi = hi.cwiseMax(e);
        }
    }
    const double size = (hi.array() >= lo.array()).all() ? (hi - lo).maxCoeff() : 0.0;
    if (size >= 1000.0) return 0.001;
    if (size >= 10.0) return 0.01;
    return 1.0;
}

SourceMotion read_bvh_string(const std::string& text, const std::string& name, std::optional<double> length_scale) {
    if (length_scale && !(std::isfinite(*length_scale) && *length_scale > 0.0))
        throw std::invalid_argument("read_bvh: length_scale must be a positive number (metres per file unit), got " +
                                    fmt_number(*length_scale));
    SourceMotion m = BvhParser(text, name).parse();
    scale_lengths(m, length_scale ? *length_scale : detect_bvh_length_scale(m));
    return m;
}

SourceMotion read_bvh(const std::string& path, std::optional<double> length_scale) {
    return read_bvh_string(read_text_file(path), path, length_scale);
}

// ---------------------------------------------------------------------------------------------
// Writer

namespace {

// Angles (z, y, x) with R = Rz(z) Ry(y) Rx(x), the one closest to `prev` among the two families of
// solutions and their 2*pi turns, so that curves stay continuous across frames.
Eigen::Vector3d matrix_to_zyx_continuous(const Eigen::Matrix3d& R, const Eigen::Vector3d& prev) {
    const double sy = std::clamp(-R(2, 0), -1.0, 1.0);
    Eigen::Vector3d a;  // (z, y, x)
    if (std::abs(sy) > 1.0 - 1e-12) {
        // Gimbal lock (y = +-90 deg): only z - x or z + x is defined; keep z at its previous value.
        const double y = std::asin(sy);
        const double z = prev[0];
        // Solve for x from Rz(z)^T R = Ry(y) Rx(x), whose row 1 is (0, cos x, -sin x) for any y.
        const Eigen::Matrix3d Q = axis_rotation(2, z).transpose() * R;
        a = {z, y, std::atan2(-Q(1, 2), Q(1, 1))};
    } else {
        a = {std::atan2(R(1, 0), R(0, 0)), std::asin(sy), std::atan2(R(2, 1), R(2, 2))};
    }
    const Eigen::Vector3d b(a[0] + kPi, kPi - a[1], a[2] + kPi);  // the same rotation
    auto near = [&](Eigen::Vector3d v) {
        for (int k = 0; k < 3; ++k) v[k] -= 2 * kPi * std::round((v[k] - prev[k]) / (2 * kPi));
        return v;
    };
    const Eigen::Vector3d an = near(a), bn = near(b);
    return (an - prev).squaredNorm() <= (bn - prev).squaredNorm() ? an : bn;
}

void check_finite(const std::vector<double>& v, const char* what) {
    for (size_t i = 0; i < v.size(); ++i)
        if (!std::isfinite(v[i])) throw std::invalid_argument(std::string("write_bvh: ") + what + " has a non-finite value at index " + std::to_string(i));
}

}  // namespace

std::string bvh_smpl_to_string(const std::vector<double>& poses, const std::vector<double>& trans, double fps,
                               double units_per_metre) {
    const Skeleton& skel = Skeleton::smpl24();
    const int J = skel.num_joints();
    if (trans.size() % 3 != 0) throw std::invalid_argument("write_bvh: trans must be F x 3, got " + std::to_string(trans.size()) + " values");
    const size_t F = trans.size() / 3;
    if (poses.size() != F * J * 3)
        throw std::invalid_argument("write_bvh: poses must be F x 24 x 3 with F = " + std::to_string(F) + " (from trans), got " +
                                    std::to_string(poses.size()) + " values");
    if (!(std::isfinite(fps) && fps > 0)) throw std::invalid_argument("write_bvh: fps must be positive, got " + fmt_number(fps));
    if (!(std::isfinite(units_per_metre) && units_per_metre > 0))
        throw std::invalid_argument("write_bvh: units_per_metre must be positive, got " + fmt_number(units_per_metre));
    check_finite(poses, "poses");
    check_finite(trans, "trans");

    const std::vector<double> off = skel.offsets();
    std::vector<std::vector<int>> children(J);
    for (int j = 1; j < J; ++j) children[skel.parents[j]].push_back(j);

    std::string out;
    char buf[160];
    auto vec = [&](double x, double y, double z) {
        std::snprintf(buf, sizeof buf, "%.6f %.6f %.6f", x * units_per_metre, y * units_per_metre, z * units_per_metre);
        return std::string(buf);
    };
    // Hierarchy in depth-first order; `order` records it, since motion lines follow the same order.
    std::vector<int> order;
    auto write_joint = [&](auto&& self, int j, int depth) -> void {
        const std::string ind(depth, '\t');
        order.push_back(j);
        out += ind + (j == 0 ? "ROOT " : "JOINT ") + skel.names[j] + "\n" + ind + "{\n";
        out += ind + "\tOFFSET " + vec(off[3 * j], off[3 * j + 1], off[3 * j + 2]) + "\n";
        out += ind + (j == 0 ? "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
                             : "\tCHANNELS 3 Zrotation Yrotation Xrotation\n");
        for (int c : children[j]) self(self, c, depth + 1);
        if (children[j].empty()) {
            // Continue the bone by half its length so that importers draw a real bone.
            out += ind + "\tEnd Site\n" + ind + "\t{\n";
            out += ind + "\t\tOFFSET " + vec(0.5 * off[3 * j], 0.5 * off[3 * j + 1], 0.5 * off[3 * j + 2]) + "\n";
            out += ind + "\t}\n";
        }
        out += ind + "}\n";
    };
    out += "HIERARCHY\n";
    write_joint(write_joint, 0, 0);
    out += "MOTION\nFrames: " + std::to_string(F) + "\n";
    std::snprintf(buf, sizeof buf, "Frame Time: %.10g\n", 1.0 / fps);
    out += buf;

    std::vector<Eigen::Vector3d> prev(J, Eigen::Vector3d::Zero());
    for (size_t f = 0; f < F; ++f) {
        std::string line = vec(trans[3 * f], trans[3 * f + 1], trans[3 * f + 2]);
        for (int j : order) {
            const Eigen::Vector3d aa(poses[(f * J + j) * 3], poses[(f * J + j) * 3 + 1], poses[(f * J + j) * 3 + 2]);
            const double angle = aa.norm();
            const Eigen::Matrix3d R =
                angle > 0 ? Eigen::AngleAxisd(angle, aa / angle).toRotationMatrix() : Eigen::Matrix3d::Identity();
            prev[j] = matrix_to_zyx_continuous(R, prev[j]);
            std::snprintf(buf, sizeof buf, " %.6f %.6f %.6f", prev[j][0] / kDegToRad, prev[j][1] / kDegToRad,
                          prev[j][2] / kDegToRad);
            line += buf;
        }
        out += line + "\n";
    }
    return out;
}

void write_bvh_smpl(const std::string& path, const std::vector<double>& poses, const std::vector<double>& trans,
                    double fps, double units_per_metre) {
    const std::string text = bvh_smpl_to_string(poses, trans, fps, units_per_metre);
    AtomicFile file(path);
    file.write(text.data(), text.size());
    file.commit();
}

}  // namespace vmdm
