#include "vmdm/data/motion_io.h"

#include <nlohmann/json.hpp>

#include <cmath>
#include <stdexcept>

#include "vmdm/geometry/kinematics.h"
#include "vmdm/io/npz.h"

namespace vmdm {

const Skeleton& motion_skeleton(int num_joints) {
    try {
        return Skeleton::by_joint_count(num_joints);
    } catch (const std::invalid_argument& e) {
        throw std::invalid_argument(std::string("motion: ") + e.what());
    }
}

std::string motion_skeleton_name(int num_joints) {
    motion_skeleton(num_joints);
    return Skeleton::name_for_joint_count(num_joints);
}

void check_motion(const Motion& m) {
    const std::string who = "motion '" + (m.source.empty() ? std::string("<unnamed>") : m.source) + "': ";
    auto fail = [&](const std::string& what) { throw std::invalid_argument(who + what); };
    if (m.num_frames < 0) fail("negative frame count");
    if (!(m.fps > 0) || !std::isfinite(m.fps)) fail("fps must be positive, got " + std::to_string(m.fps));
    if (m.num_joints != 24 && m.num_joints != 22) fail("expected 24 or 22 joints, got " + std::to_string(m.num_joints));
    const size_t F = static_cast<size_t>(m.num_frames), J = static_cast<size_t>(m.num_joints);
    auto check = [&](const std::vector<double>& v, size_t n, const char* name, bool optional) {
        if (v.empty() && optional) return;
        if (v.size() != n)
            fail(std::string(name) + " has " + std::to_string(v.size()) + " values, expected " + std::to_string(n));
        for (double x : v)
            if (!std::isfinite(x)) fail(std::string(name) + " holds NaN or infinite values");
    };
    check(m.poses, F * J * 3, "poses", true);
    check(m.positions, F * J * 3, "positions", true);
    check(m.trans, F * 3, "trans", m.poses.empty());
    if (m.poses.empty() && m.positions.empty() && F > 0) fail("has neither poses nor positions");
}

void compute_positions(Motion& m, bool force) {
    if (m.poses.empty() || (!m.positions.empty() && !force)) return;
    check_motion(m);
    const int64_t F = m.num_frames, J = m.num_joints;
    auto opts = at::TensorOptions().dtype(at::kDouble);
    auto poses = at::from_blob(m.poses.data(), {F, J, 3}, opts);
    auto trans = at::from_blob(m.trans.data(), {F, 3}, opts);
    auto p = forward_kinematics_axis_angle(poses, trans, motion_skeleton(m.num_joints)).positions.contiguous();
    m.positions.assign(p.data_ptr<double>(), p.data_ptr<double>() + p.numel());
}

namespace {

nlohmann::json labels_json(const Motion& m) {
    nlohmann::json j = nlohmann::json::object();
    for (const auto& [k, v] : m.labels) j[k] = v;
    return j;
}

std::map<std::string, std::string> parse_labels(const std::string& text, const std::string& file) {
    std::map<std::string, std::string> out;
    nlohmann::json j;
    try {
        j = nlohmann::json::parse(text);
    } catch (const std::exception& e) {
        throw NpzError(file, "labels", std::string("not valid JSON: ") + e.what());
    }
    if (!j.is_object()) throw NpzError(file, "labels", "expected a JSON object of label fields");
    for (auto it = j.begin(); it != j.end(); ++it)
        out[it.key()] = it->is_string() ? it->get<std::string>() : it->dump();
    return out;
}

// Motion arrays as float32, with the joint axis 0 for position-only motions.
NpyArray poses_array(const std::vector<double>& poses, int64_t F, int64_t J) {
    if (poses.empty()) return NpyArray::empty(DType::Float32, {F, 0, 3});
    return NpyArray::convert(DType::Float32, {F, J, 3}, poses);
}

// Reads a float array of the expected shape (a leading -1 matches any length) from an npz entry.
std::vector<double> read_floats(const NpzFile& f, const std::string& key, std::vector<int64_t> expect) {
    const NpyArray& a = f.at(key);
    bool ok = a.ndim() == static_cast<int>(expect.size());
    for (size_t i = 0; ok && i < expect.size(); ++i) ok = expect[i] < 0 || a.shape[i] == expect[i];
    if (!ok) {
        std::string e = "(";
        for (size_t i = 0; i < expect.size(); ++i) e += (i ? ", " : "") + (expect[i] < 0 ? std::string("N") : std::to_string(expect[i]));
        throw NpzError(f.source(), key, "expected shape " + e + (expect.size() == 1 ? ",)" : ")") + ", got " + a.shape_string());
    }
    try {
        return a.to_doubles();
    } catch (const std::exception& ex) {
        throw NpzError(f.source(), key, ex.what());
    }
}

}  // namespace

void save_motion_npz(const std::string& path, const Motion& motion) {
    Motion m = motion;
    check_motion(m);
    compute_positions(m);
    const int64_t F = m.num_frames, J = m.num_joints;
    NpzFile f(path);
    f.set("format", NpyArray::scalar_string("vmdm.motion"));
    f.set("poses", poses_array(m.poses, F, J));
    std::vector<double> trans = m.trans;
    if (trans.empty())  // position-only: the pelvis is the root position
        for (int64_t t = 0; t < F; ++t)
            for (int k = 0; k < 3; ++k) trans.push_back(m.positions[(t * J) * 3 + k]);
    f.set("trans", NpyArray::convert(DType::Float32, {F, 3}, trans));
    f.set("positions", NpyArray::convert(DType::Float32, {F, J, 3}, m.positions));
    f.set("fps", NpyArray::scalar(m.fps));
    f.set("skeleton", NpyArray::scalar_string(motion_skeleton_name(m.num_joints)));
    f.set("labels", NpyArray::scalar_string(labels_json(m).dump()));
    f.set("source", NpyArray::scalar_string(m.source));
    write_npz(path, f);
}

Motion load_motion_npz(const std::string& path) {
    auto clips = load_motions_npz(path);
    if (clips.size() != 1)
        throw NpzError(path, "", "holds " + std::to_string(clips.size()) + " motions; use load_motions_npz");
    return clips[0];
}

void save_motions_npz(const std::string& path, const std::vector<Motion>& motions) {
    if (motions.empty()) throw std::invalid_argument("save_motions_npz: no motions to save to " + path);
    int J = motions[0].num_joints;
    bool rot = has_rotations(motions[0]);
    std::vector<double> poses, trans, positions, fps;
    std::vector<int64_t> lengths;
    std::vector<std::string> labels, sources;
    int64_t total = 0;
    for (const auto& in : motions) {
        Motion m = in;
        check_motion(m);
        if (m.num_joints != J || has_rotations(m) != rot)
            throw std::invalid_argument("save_motions_npz: every motion needs the same skeleton and kind; '" + m.source +
                                        "' differs from '" + motions[0].source + "'");
        compute_positions(m);
        poses.insert(poses.end(), m.poses.begin(), m.poses.end());
        if (m.trans.empty())
            for (int t = 0; t < m.num_frames; ++t)
                for (int k = 0; k < 3; ++k) trans.push_back(m.positions[(static_cast<size_t>(t) * J) * 3 + k]);
        else
            trans.insert(trans.end(), m.trans.begin(), m.trans.end());
        positions.insert(positions.end(), m.positions.begin(), m.positions.end());
        lengths.push_back(m.num_frames);
        fps.push_back(m.fps);
        labels.push_back(labels_json(m).dump());
        sources.push_back(m.source);
        total += m.num_frames;
    }
    const int64_t C = static_cast<int64_t>(motions.size());
    NpzFile f(path);
    f.set("format", NpyArray::scalar_string("vmdm.motions"));
    f.set("lengths", NpyArray::from({C}, lengths));
    f.set("fps", NpyArray::from({C}, fps));
    f.set("poses", poses_array(poses, total, J));
    f.set("trans", NpyArray::convert(DType::Float32, {total, 3}, trans));
    f.set("positions", NpyArray::convert(DType::Float32, {total, J, 3}, positions));
    f.set("skeleton", NpyArray::scalar_string(motion_skeleton_name(J)));
    f.set("labels", NpyArray::from_strings({C}, labels));
    f.set("sources", NpyArray::from_strings({C}, sources));
    write_npz(path, f);
}

std::vector<Motion> load_motions_npz(const std::string& path) {
    NpzFile f = read_npz(path);
    std::string format = f.contains("format") ? f.at("format").string_value() : "";
    if (format != "vmdm.motion" && format != "vmdm.motions")
        throw NpzError(path, "format", "not a vMDM motion file (expected format 'vmdm.motion' or 'vmdm.motions', got '" +
                                           format + "'); AMASS-style files are read by the smpl-npz source");
    const NpyArray& pa = f.at("poses");
    if (pa.ndim() != 3 || pa.shape[2] != 3) throw NpzError(path, "poses", "expected shape (F, J, 3), got " + pa.shape_string());
    const int64_t total = pa.shape[0];
    const int64_t pose_joints = pa.shape[1];
    int64_t J = pose_joints;
    if (J == 0) {  // position-only: the joint count comes from positions
        const NpyArray& pos = f.at("positions");
        if (pos.ndim() != 3) throw NpzError(path, "positions", "expected shape (F, J, 3), got " + pos.shape_string());
        J = pos.shape[1];
    }
    try {
        motion_skeleton(static_cast<int>(J));
    } catch (const std::invalid_argument& e) {
        throw NpzError(path, "poses", e.what());
    }
    std::vector<double> poses = pose_joints ? read_floats(f, "poses", {total, J, 3}) : std::vector<double>{};
    std::vector<double> trans = read_floats(f, "trans", {total, 3});
    std::vector<double> positions = f.contains("positions") ? read_floats(f, "positions", {total, J, 3}) : std::vector<double>{};

    std::vector<int64_t> lengths;
    std::vector<double> fps;
    std::vector<std::string> labels, sources;
    if (format == "vmdm.motion") {
        lengths = {total};
        fps = {f.at("fps").scalar_value()};
        labels = {f.contains("labels") ? f.at("labels").string_value() : "{}"};
        sources = {f.contains("source") ? f.at("source").string_value() : path};
    } else {
        lengths = f.at("lengths").to_int64s();
        fps = f.at("fps").to_doubles();
        labels = f.contains("labels") ? f.at("labels").strings : std::vector<std::string>(lengths.size(), "{}");
        sources = f.contains("sources") ? f.at("sources").strings : std::vector<std::string>(lengths.size(), path);
        if (fps.size() != lengths.size() || labels.size() != lengths.size() || sources.size() != lengths.size())
            throw NpzError(path, "lengths", "lengths, fps, labels and sources must have one entry per clip");
        int64_t sum = 0;
        for (auto n : lengths) {
            if (n < 0) throw NpzError(path, "lengths", "negative clip length");
            sum += n;
        }
        if (sum != total)
            throw NpzError(path, "lengths", "clip lengths add up to " + std::to_string(sum) + " frames, poses has " +
                                                std::to_string(total));
    }
    std::vector<Motion> out;
    int64_t start = 0;
    for (size_t c = 0; c < lengths.size(); ++c) {
        Motion m;
        m.num_frames = static_cast<int>(lengths[c]);
        m.num_joints = static_cast<int>(J);
        m.fps = fps[c];
        auto slice = [&](const std::vector<double>& v, int64_t per_frame) {
            if (v.empty()) return std::vector<double>{};
            return std::vector<double>(v.begin() + start * per_frame, v.begin() + (start + lengths[c]) * per_frame);
        };
        m.poses = slice(poses, J * 3);
        m.trans = slice(trans, 3);
        m.positions = slice(positions, J * 3);
        m.labels = parse_labels(labels[c], path);
        m.source = sources[c];
        try {
            check_motion(m);
        } catch (const std::invalid_argument& e) {
            throw NpzError(path, "", e.what());
        }
        compute_positions(m);
        out.push_back(std::move(m));
        start += lengths[c];
    }
    return out;
}

}  // namespace vmdm
