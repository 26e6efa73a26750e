// Acclaim ASF/AMC reader (CMU mocap). See asf_amc.h for the conventions.
#include "vmdm/io/asf_amc.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <stdexcept>

#include "text_lines.h"

namespace vmdm {

namespace {

using namespace io_detail;
constexpr double kPi = 3.14159265358979323846;

// A degree of freedom: a rotation or translation about/along axis 0, 1, 2 (X, Y, Z).
struct Dof {
    bool rotation;
    int axis;
};

struct AsfBone {
    std::string name;
    int line = 0;
    Eigen::Vector3d direction = Eigen::Vector3d::Zero();
    double length = 0.0;
    Eigen::Vector3d axis_angles = Eigen::Vector3d::Zero();  // x, y, z, in the file's angle unit
    std::string axis_order = "XYZ";
    std::vector<Dof> dofs;
    bool has_direction = false, has_length = false;
    int parent = -1;  // bone index; -1: the root
    std::vector<int> children;
};

struct Asf {
    double length_unit = 1.0;  // `:units length`
    bool degrees = true;
    std::vector<Dof> root_order;
    std::string root_axis = "XYZ";
    Eigen::Vector3d root_position = Eigen::Vector3d::Zero();
    Eigen::Vector3d root_orientation = Eigen::Vector3d::Zero();
    bool has_root = false, has_hierarchy = false;
    std::vector<AsfBone> bones;
    std::map<std::string, int> bone_index;
    std::vector<int> root_children;
};

Eigen::Matrix3d axis_rotation(int axis, double radians) {
    return Eigen::AngleAxisd(radians, Eigen::Vector3d::Unit(axis)).toRotationMatrix();
}

// Rotation applying the x, y, z angles (radians) in the order of the letters of `order`.
Eigen::Matrix3d euler_in_order(const Eigen::Vector3d& xyz, const std::string& order) {
    Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
    for (char c : order) {
        const int a = c - 'X';
        R = axis_rotation(a, xyz[a]) * R;  // later rotations act after (to the left of) earlier ones
    }
    return R;
}

// Shared line handling: '#' comments stripped, blank lines skipped, errors with file and line.
class Reader {
public:
    Reader(std::string_view text, std::string name) : lines_(text), name_(std::move(name)) {}

    bool next_line() {
        while (lines_.next(line_)) {
            const size_t hash = line_.find('#');
            if (hash != std::string_view::npos) line_ = line_.substr(0, hash);
            tokens_ = split_tokens(line_);
            if (!tokens_.empty()) return true;
        }
        tokens_.clear();
        return false;
    }
    [[noreturn]] void fail(const std::string& what) const { throw MotionFileError(name_, lines_.line_number(), what); }
    double number(std::string_view tok, const std::string& what, bool allow_inf = false) const {
        double v;
        if (!parse_double(tok, v)) fail("expected a number (" + what + "), got " + show(tok));
        if (std::isnan(v) || (!allow_inf && !std::isfinite(v))) fail("expected a finite number (" + what + "), got " + show(tok));
        return v;
    }
    Eigen::Vector3d vector3(size_t first, const std::string& what) const {
        if (tokens_.size() < first + 3) fail("expected 3 numbers after " + show(tokens_[0]) + ", got " + describe_line(line_));
        return {number(tokens_[first], what + " x"), number(tokens_[first + 1], what + " y"),
                number(tokens_[first + 2], what + " z")};
    }
    void expect_count(size_t n) const {
        if (tokens_.size() != n)
            fail("expected " + std::to_string(n - 1) + " value(s) after " + show(tokens_[0]) + ", got " + describe_line(line_));
    }
    bool is_section() const { return !tokens_.empty() && tokens_[0][0] == ':'; }
    int line_number() const { return lines_.line_number(); }
    const std::vector<std::string_view>& tokens() const { return tokens_; }
    std::string_view line() const { return line_; }
    std::string keyword() const { return lower(tokens_[0]); }

private:
    LineReader lines_;
    std::string name_;
    std::string_view line_;
    std::vector<std::string_view> tokens_;
};

// "XYZ", "zyx", ... -> upper-case permutation of XYZ, or "" when not one.
std::string axis_order(std::string_view tok) {
    std::string s = lower(tok);
    for (auto& c : s) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
    if (s.size() != 3) return "";
    for (char c : std::string("XYZ"))
        if (s.find(c) == std::string::npos) return "";
    return s;
}

// "rx", "TY", ... -> Dof; false for anything else (including the length dof "l").
bool parse_dof(std::string_view tok, Dof& d) {
    const std::string s = lower(tok);
    if (s.size() != 2 || (s[0] != 'r' && s[0] != 't') || s[1] < 'x' || s[1] > 'z') return false;
    d = {s[0] == 'r', s[1] - 'x'};
    return true;
}

class AsfParser {
public:
    AsfParser(std::string_view text, std::string name) : r_(text, std::move(name)) {}

    Asf parse() {
        bool have = r_.next_line();
        if (!have) r_.fail("expected an ASF file (:version, :units, :root, :bonedata, :hierarchy), got an empty file");
        while (have) {
            if (!r_.is_section())
                r_.fail("expected a section keyword (:units, :root, :bonedata, :hierarchy, ...), got " + describe_line(r_.line()));
            const std::string kw = r_.keyword();
            if (kw == ":version" || kw == ":name") have = r_.next_line();
            else if (kw == ":units") have = parse_units();
            else if (kw == ":documentation" || kw == ":skin") have = skip_section();
            else if (kw == ":root") have = parse_root();
            else if (kw == ":bonedata") have = parse_bonedata();
            else if (kw == ":hierarchy") have = parse_hierarchy();
            else r_.fail("unknown section " + show(r_.tokens()[0]) + ": expected :version, :name, :units, :documentation, :root, :bonedata, :hierarchy or :skin");
        }
        if (!a_.has_root) r_.fail("unexpected end of file: expected a :root section");
        if (!a_.bones.empty() && !a_.has_hierarchy) r_.fail("unexpected end of file: expected a :hierarchy section");
        return a_;
    }

private:
    Reader r_;
    Asf a_;

    bool skip_section() {
        bool have;
        while ((have = r_.next_line()) && !r_.is_section()) {
        }
        return have;
    }

    bool parse_units() {
        bool have;
        while ((have = r_.next_line()) && !r_.is_section()) {
            const std::string kw = r_.keyword();
            r_.expect_count(2);
            if (kw == "mass") r_.number(r_.tokens()[1], "mass");
            else if (kw == "length") {
                a_.length_unit = r_.number(r_.tokens()[1], "length");
                if (a_.length_unit <= 0) r_.fail("expected a positive length unit, got " + show(r_.tokens()[1]));
            } else if (kw == "angle") {
                const std::string u = lower(r_.tokens()[1]);
                if (u != "deg" && u != "rad") r_.fail("expected 'angle deg' or 'angle rad', got " + describe_line(r_.line()));
                a_.degrees = u == "deg";
            } else r_.fail("unknown keyword " + show(r_.tokens()[0]) + " in :units: expected mass, length or angle");
        }
        return have;
    }

    bool parse_root() {
        if (a_.has_root) r_.fail("expected one :root section, got a second one");
        a_.has_root = true;
        bool have;
        while ((have = r_.next_line()) && !r_.is_section()) {
            const std::string kw = r_.keyword();
            const auto& t = r_.tokens();
            if (kw == "order") {
                a_.root_order.clear();
                bool seen[2][3] = {{false, false, false}, {false, false, false}};
                for (size_t i = 1; i < t.size(); ++i) {
                    Dof d;
                    if (!parse_dof(t[i], d)) r_.fail("expected TX, TY, TZ, RX, RY or RZ in the root order, got " + show(t[i]));
                    if (seen[d.rotation][d.axis]) r_.fail("expected each root dof at most once, got " + show(t[i]) + " twice");
                    seen[d.rotation][d.axis] = true;
                    a_.root_order.push_back(d);
                }
            } else if (kw == "axis") {
                r_.expect_count(2);
                a_.root_axis = axis_order(t[1]);
                if (a_.root_axis.empty()) r_.fail("expected an axis order such as XYZ, got " + show(t[1]));
            } else if (kw == "position") {
                r_.expect_count(4);
                a_.root_position = r_.vector3(1, "root position");
            } else if (kw == "orientation") {
                r_.expect_count(4);
                a_.root_orientation = r_.vector3(1, "root orientation");
            } else {
                r_.fail("unknown keyword " + show(t[0]) + " in :root: expected order, axis, position or orientation");
            }
        }
        return have;
    }

    bool parse_bonedata() {
        bool have;
        while ((have = r_.next_line()) && !r_.is_section()) {
            if (r_.keyword() != "begin" || r_.tokens().size() != 1)
                r_.fail("expected 'begin' starting a bone in :bonedata, got " + describe_line(r_.line()));
            parse_bone();
        }
        return have;
    }

    void parse_bone() {
        AsfBone b;
        b.line = r_.line_number();
        if (a_.bones.size() + 1 >= static_cast<size_t>(kMaxJoints))
            r_.fail("expected at most " + std::to_string(kMaxJoints - 1) + " bones, got more");
        bool has_name = false, has_dof = false;
        for (;;) {
            if (!r_.next_line()) r_.fail("unexpected end of file: expected 'end' closing the bone begun at line " + std::to_string(b.line));
            if (r_.is_section()) r_.fail("expected 'end' closing the bone begun at line " + std::to_string(b.line) + ", got " + describe_line(r_.line()));
            const std::string kw = r_.keyword();
            const auto& t = r_.tokens();
            if (kw == "end") {
                r_.expect_count(1);
                break;
            } else if (kw == "begin") {
                r_.fail("expected 'end' closing the bone begun at line " + std::to_string(b.line) + ", got 'begin'");
            } else if (kw == "id") {
                r_.expect_count(2);
            } else if (kw == "name") {
                r_.expect_count(2);
                b.name = std::string(t[1]);
                has_name = true;
                if (lower(b.name) == "root") r_.fail("expected a bone name other than 'root', got " + show(t[1]));
                if (a_.bone_index.count(b.name))
                    r_.fail("expected unique bone names, got a second bone " + show(b.name) + " (first at line " +
                            std::to_string(a_.bones[a_.bone_index[b.name]].line) + ")");
            } else if (kw == "direction") {
                r_.expect_count(4);
                b.direction = r_.vector3(1, "direction");
                b.has_direction = true;
            } else if (kw == "length") {
                r_.expect_count(2);
                b.length = r_.number(t[1], "length");
                if (b.length < 0) r_.fail("expected a bone length >= 0, got " + show(t[1]));
                b.has_length = true;
            } else if (kw == "axis") {
                r_.expect_count(5);
                b.axis_angles = r_.vector3(1, "axis");
                b.axis_order = axis_order(t[4]);
                if (b.axis_order.empty()) r_.fail("expected an axis order such as XYZ after the axis angles, got " + show(t[4]));
            } else if (kw == "dof") {
                if (has_dof) r_.fail("expected one dof line per bone, got a second one");
                has_dof = true;
                bool seen[3] = {false, false, false};
                for (size_t i = 1; i < t.size(); ++i) {
                    Dof d;
                    if (!parse_dof(t[i], d) || !d.rotation)
                        r_.fail("expected rotation dofs rx, ry, rz on a bone (translation and length dofs are not supported), got " + show(t[i]));
                    if (seen[d.axis]) r_.fail("expected each dof at most once, got " + show(t[i]) + " twice");
                    seen[d.axis] = true;
                    b.dofs.push_back(d);
                }
            } else if (kw == "limits") {
                parse_limits(b);
            } else if (kw == "bodymass" || kw == "cofmass") {
                r_.expect_count(2);
                r_.number(t[1], kw);
            } else {
                r_.fail("unknown keyword " + show(t[0]) + " in a bone: expected id, name, direction, length, axis, dof, limits or end");
            }
        }
        if (!has_name) r_.fail("expected a name in the bone begun at line " + std::to_string(b.line));
        if (!b.has_direction || !b.has_length)
            r_.fail("expected direction and length in bone " + show(b.name));
        // `length` is the bone's length; files print the unit direction with 6 digits, so normalise it.
        if (b.direction.norm() > 0) b.direction.normalize();
        else if (b.length > 0) r_.fail("expected a non-zero direction in bone " + show(b.name) + " of length " + fmt_number(b.length));
        a_.bone_index[b.name] = static_cast<int>(a_.bones.size());
        a_.bones.push_back(b);
    }

    // limits (min max) per dof, possibly over several lines; the values are checked and dropped
    // (the motion is taken as captured).
    void parse_limits(const AsfBone& b) {
        if (b.dofs.empty()) r_.fail("expected dof before limits in bone " + show(b.name));
        const size_t want = 2 * b.dofs.size();
        size_t got = 0;
        size_t first = 1;
        for (;;) {
            for (size_t i = first; i < r_.tokens().size(); ++i) {
                std::string tok;
                for (char c : r_.tokens()[i])
                    if (c != '(' && c != ')') tok += c;
                if (tok.empty()) continue;
                r_.number(tok, "limit", /*allow_inf=*/true);
                ++got;
            }
            if (got > want)
                r_.fail("expected " + std::to_string(want) + " limit values (a (min max) pair per dof), got more");
            if (got == want) return;
            if (!r_.next_line()) r_.fail("unexpected end of file: expected " + std::to_string(want) + " limit values");
            if (r_.tokens()[0][0] != '(')
                r_.fail("expected " + std::to_string(want) + " limit values (a (min max) pair per dof), got " + std::to_string(got));
            first = 0;
        }
    }

    bool parse_hierarchy() {
        if (a_.has_hierarchy) r_.fail("expected one :hierarchy section, got a second one");
        a_.has_hierarchy = true;
        if (!r_.next_line() || r_.is_section() || r_.keyword() != "begin")
            r_.fail("expected 'begin' after :hierarchy, got " + (r_.tokens().empty() ? std::string("the end of the file") : describe_line(r_.line())));
        for (;;) {
            if (!r_.next_line()) r_.fail("unexpected end of file: expected 'end' closing :hierarchy");
            if (r_.is_section()) r_.fail("expected 'end' closing :hierarchy, got " + describe_line(r_.line()));
            const auto& t = r_.tokens();
            if (r_.keyword() == "end") {
                r_.expect_count(1);
                break;
            }
            const std::string parent(t[0]);
            const bool parent_is_root = lower(parent) == "root";
            if (!parent_is_root && !a_.bone_index.count(parent)) r_.fail("unknown bone " + show(parent) + " in :hierarchy");
            if (t.size() < 2) r_.fail("expected '<parent> <child>...' in :hierarchy, got " + describe_line(r_.line()));
            for (size_t i = 1; i < t.size(); ++i) {
                const auto it = a_.bone_index.find(std::string(t[i]));
                if (it == a_.bone_index.end()) r_.fail("unknown bone " + show(t[i]) + " in :hierarchy");
                AsfBone& child = a_.bones[it->second];
                const bool listed = child.parent != -1 || std::find(a_.root_children.begin(), a_.root_children.end(), it->second) != a_.root_children.end();
                if (listed) r_.fail("expected each bone to have one parent, got a second parent for " + show(t[i]));
                if (parent_is_root) a_.root_children.push_back(it->second);
                else {
                    if (it->second == a_.bone_index[parent]) r_.fail("expected a bone other than " + show(t[i]) + " as its parent");
                    child.parent = a_.bone_index[parent];
                    a_.bones[child.parent].children.push_back(it->second);
                }
            }
        }
        return r_.next_line();
    }
};

}  // namespace

SourceMotion read_asf_amc_strings(const std::string& asf_text, const std::string& amc_text, const std::string& asf_name,
                                  const std::string& amc_name, double fps, std::optional<double> length_scale) {
    if (!(std::isfinite(fps) && fps > 0)) throw std::invalid_argument("read_asf_amc: fps must be positive, got " + fmt_number(fps));
    if (length_scale && !(std::isfinite(*length_scale) && *length_scale > 0))
        throw std::invalid_argument("read_asf_amc: length_scale must be a positive number (metres per file unit), got " +
                                    fmt_number(*length_scale));
    const Asf asf = AsfParser(asf_text, asf_name).parse();
    const double scale = length_scale ? *length_scale : 0.0254 / asf.length_unit;

    // Normal-form joints: the root, then the bones depth first (an explicit stack: hierarchies
    // from files can be arbitrarily deep).
    SourceMotion m;
    m.fps = fps;
    m.source_path = amc_name;
    auto& s = m.skeleton;
    std::vector<int> bone_of_joint = {-1};  // joint -> bone index (-1: root)
    std::vector<int> joint_of_bone(asf.bones.size(), -1);
    s.names.push_back("root");
    s.parents.push_back(-1);
    s.offsets.push_back(asf.root_position * scale);
    s.end_sites.push_back(Eigen::Vector3d::Zero());
    std::vector<std::pair<int, int>> stack;  // (bone, parent joint)
    std::vector<int> depth = {0};            // per joint: the root is at depth 0
    for (auto it = asf.root_children.rbegin(); it != asf.root_children.rend(); ++it) stack.push_back({*it, 0});
    while (!stack.empty()) {
        const auto [b, parent_joint] = stack.back();
        stack.pop_back();
        const AsfBone& bone = asf.bones[b];
        const int j = s.num_joints();
        depth.push_back(depth[parent_joint] + 1);
        if (depth.back() > kMaxHierarchyDepth)
            throw MotionFileError(asf_name, bone.line, "expected a hierarchy at most " + std::to_string(kMaxHierarchyDepth) +
                                                           " bones deep, got " + show(bone.name) + " deeper");
        joint_of_bone[b] = j;
        bone_of_joint.push_back(b);
        s.names.push_back(bone.name);
        s.parents.push_back(parent_joint);
        // The joint is where the bone starts: the end of its parent bone.
        s.offsets.push_back(bone.parent < 0 ? Eigen::Vector3d::Zero()
                                            : Eigen::Vector3d(asf.bones[bone.parent].direction * asf.bones[bone.parent].length * scale));
        s.end_sites.push_back(bone.children.empty() ? Eigen::Vector3d(bone.direction * bone.length * scale)
                                                    : Eigen::Vector3d::Zero());
        for (auto it = bone.children.rbegin(); it != bone.children.rend(); ++it) stack.push_back({*it, j});
    }
    for (size_t b = 0; b < asf.bones.size(); ++b)
        if (joint_of_bone[b] < 0)
            throw MotionFileError(asf_name, asf.bones[b].line,
                                  "expected bone " + show(asf.bones[b].name) + " to be connected to the root in :hierarchy");

    // Axis frames C (world rest frame of each bone's dofs), as rotations.
    const int J = s.num_joints();
    const double asf_angle = asf.degrees ? kPi / 180.0 : 1.0;
    std::vector<Eigen::Matrix3d> C(J);
    C[0] = euler_in_order(asf.root_orientation * asf_angle, asf.root_axis);
    for (int j = 1; j < J; ++j) {
        const AsfBone& b = asf.bones[bone_of_joint[j]];
        C[j] = euler_in_order(b.axis_angles * asf_angle, b.axis_order);
    }

    // AMC frames.
    Reader r(amc_text, amc_name);
    double amc_angle = asf_angle;
    const int root_dofs = static_cast<int>(asf.root_order.size());
    std::vector<std::vector<double>> values(J);  // per joint, this frame's dof values
    std::vector<bool> seen(J, false);
    // Poses are stored per joint and frame: their number is bounded by the files' size (text_lines.h).
    const size_t input_bytes = asf_text.size() + amc_text.size();
    const long long max_frames = std::min<long long>(kMaxAmcFrames, joint_frame_budget(input_bytes) / J);
    long long frame_number = 0;
    int frame_line = 0;
    bool in_frame = false;
    auto dof_count = [&](int j) { return j == 0 ? root_dofs : static_cast<int>(asf.bones[bone_of_joint[j]].dofs.size()); };
    auto finish_frame = [&]() {
        for (int j = 0; j < J; ++j)
            if (!seen[j] && dof_count(j) > 0)
                throw MotionFileError(amc_name, frame_line, "expected values for " + show(s.names[j]) + " in frame " +
                                                                std::to_string(frame_number) + ", got none");
        Eigen::Vector3d t = asf.root_position;
        for (int j = 0; j < J; ++j) {
            const std::vector<Dof>& dofs = j == 0 ? asf.root_order : asf.bones[bone_of_joint[j]].dofs;
            Eigen::Matrix3d M = Eigen::Matrix3d::Identity();
            for (size_t k = 0; k < dofs.size(); ++k) {
                if (dofs[k].rotation) M = axis_rotation(dofs[k].axis, values[j][k] * amc_angle) * M;  // dof order
                else t[dofs[k].axis] = values[j][k];
            }
            m.local_rotations.push_back(C[j] * M * C[j].transpose());
        }
        m.root_positions.push_back(t * scale);
        ++m.num_frames;
        std::fill(seen.begin(), seen.end(), false);
    };
    std::map<std::string, int> joint_index;
    for (int j = 0; j < J; ++j) joint_index[s.names[j]] = j;
    while (r.next_line()) {
        const auto& t = r.tokens();
        if (r.is_section()) {
            const std::string kw = r.keyword();
            if (in_frame) r.fail("expected bone values or a frame number, got " + show(t[0]));
            if (kw == ":degrees") amc_angle = kPi / 180.0;
            else if (kw == ":radians") amc_angle = 1.0;
            else if (kw != ":fully-specified")
                r.fail("unknown keyword " + show(t[0]) + ": expected :FULLY-SPECIFIED, :DEGREES or :RADIANS");
            continue;
        }
        long long n;
        if (t.size() == 1 && parse_integer(t[0], n)) {
            if (in_frame) finish_frame();
            if (in_frame && n != frame_number + 1)
                r.fail("expected frame number " + std::to_string(frame_number + 1) + ", got " + show(t[0]));
            if (m.num_frames >= kMaxAmcFrames) r.fail("expected at most " + std::to_string(kMaxAmcFrames) + " frames, got more");
            if (m.num_frames >= max_frames)
                r.fail("expected at most " + std::to_string(max_frames) + " frames for " + std::to_string(J) +
                       " joints in files of " + std::to_string(input_bytes) + " bytes (at most " +
                       std::to_string(kJointFramesPerByte) + " joint-frames per byte), got more");
            frame_number = n;
            frame_line = r.line_number();
            in_frame = true;
            continue;
        }
        if (!in_frame) r.fail("expected a frame number before bone values, got " + describe_line(r.line()));
        const std::string name(t[0]);
        const auto it = joint_index.find(name);
        if (it == joint_index.end()) r.fail("unknown bone " + show(name) + ": not in the ASF skeleton");
        const int j = it->second;
        if (seen[j]) r.fail("expected one line for " + show(name) + " in frame " + std::to_string(frame_number) + ", got a second one");
        const int want = dof_count(j);
        if (static_cast<int>(t.size()) - 1 != want)
            r.fail("expected " + std::to_string(want) + " value(s) for " + show(name) + " (its dofs in the ASF), got " +
                   std::to_string(t.size() - 1));
        values[j].resize(want);
        for (int k = 0; k < want; ++k) values[j][k] = r.number(t[k + 1], name + " value " + std::to_string(k + 1));
        seen[j] = true;
    }
    if (in_frame) finish_frame();
    return m;
}

SourceMotion read_asf_amc(const std::string& asf_path, const std::string& amc_path, double fps,
                          std::optional<double> length_scale) {
    const std::string asf = read_text_file(asf_path);
    const std::string amc = read_text_file(amc_path);
    return read_asf_amc_strings(asf, amc, asf_path, amc_path, fps, length_scale);
}

}  // namespace vmdm
