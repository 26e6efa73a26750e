#include "vmdm/data/prepare.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <random>
#include <set>
#include <sstream>
#include <stdexcept>

#include "vmdm/data/motion_io.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/mirror.h"
#include "vmdm/geometry/rotations.h"
#include "vmdm/io/npz.h"

namespace vmdm {

namespace {

at::TensorOptions f64() { return at::TensorOptions().dtype(at::kDouble); }

// Tensor view of a vector (no copy; the vector must outlive the tensor).
at::Tensor view(std::vector<double>& v, at::IntArrayRef shape) { return at::from_blob(v.data(), shape, f64()); }

std::vector<double> to_vector(const at::Tensor& t) {
    auto c = t.to(at::kDouble).contiguous();
    return std::vector<double>(c.data_ptr<double>(), c.data_ptr<double>() + c.numel());
}

void append_float(std::vector<float>& out, const at::Tensor& t) {
    auto c = t.to(at::kFloat).contiguous();
    out.insert(out.end(), c.data_ptr<float>(), c.data_ptr<float>() + c.numel());
}

// Spherical linear interpolation of unit quaternions (..., 4) with weights a (...), along the
// shorter arc (q and -q are the same rotation). Falls back to normalised lerp for nearly equal
// rotations, where sin(theta) ~ 0 would divide by zero.
at::Tensor slerp(const at::Tensor& q0, at::Tensor q1, const at::Tensor& a) {
    auto dot = (q0 * q1).sum(-1);
    q1 = at::where((dot < 0).unsqueeze(-1), -q1, q1);
    dot = dot.abs().clamp_max(1.0);
    auto theta = at::acos(dot);
    auto sin_theta = at::sin(theta);
    auto near = sin_theta < 1e-6;
    auto safe_sin = at::where(near, at::ones_like(sin_theta), sin_theta);
    auto w0 = at::where(near, 1.0 - a, at::sin((1.0 - a) * theta) / safe_sin);
    auto w1 = at::where(near, a, at::sin(a * theta) / safe_sin);
    auto q = w0.unsqueeze(-1) * q0 + w1.unsqueeze(-1) * q1;
    return q / q.norm(2, -1, true);
}

std::string json_list(const std::vector<std::string>& v, size_t max_items) {
    std::string s;
    for (size_t i = 0; i < v.size() && i < max_items; ++i) s += (i ? ", " : "") + v[i];
    if (v.size() > max_items) s += ", ... (" + std::to_string(v.size() - max_items) + " more)";
    return s;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Building blocks
// ---------------------------------------------------------------------------------------------

Motion resample_motion(const Motion& m, double fps) {
    check_motion(m);
    if (!(fps > 0) || !std::isfinite(fps)) throw std::invalid_argument("resample_motion: fps must be positive");
    Motion out = m;
    out.fps = fps;
    if (has_rotations(m)) out.positions.clear();  // recomputed by FK from the resampled poses
    if (m.num_frames <= 1 || std::abs(fps - m.fps) < 1e-9 * fps) return out;

    const int F = m.num_frames, J = m.num_joints;
    // frames k / fps for every k inside the clip's time span (F - 1) / m.fps; the epsilon keeps an
    // exact end time (e.g. 61 frames at 60 fps -> 31 at 30 fps) from being lost to rounding
    const int Fo = static_cast<int>(std::floor((F - 1) * fps / m.fps + 1e-6)) + 1;
    std::vector<int64_t> i0(Fo), i1(Fo);
    std::vector<double> alpha(Fo);
    for (int k = 0; k < Fo; ++k) {
        double s = k * m.fps / fps;  // position in source frames
        int lo = std::min(static_cast<int>(std::floor(s + 1e-9)), F - 1);
        i0[k] = lo;
        i1[k] = std::min(lo + 1, F - 1);
        alpha[k] = lo == F - 1 ? 0.0 : std::clamp(s - lo, 0.0, 1.0);
    }
    auto idx0 = at::tensor(i0, at::kLong), idx1 = at::tensor(i1, at::kLong);
    auto a = at::tensor(alpha, f64());
    auto lerp = [&](std::vector<double> v, int64_t width) {
        auto t = view(v, {F, width});
        auto r = t.index_select(0, idx0) * (1.0 - a).unsqueeze(-1) + t.index_select(0, idx1) * a.unsqueeze(-1);
        return to_vector(r);
    };
    out.num_frames = Fo;
    if (has_rotations(m)) {
        std::vector<double> poses = m.poses;
        auto q = axis_angle_to_quaternion(view(poses, {F, J, 3}));  // (F, J, 4)
        auto q0 = q.index_select(0, idx0), q1 = q.index_select(0, idx1);
        auto qk = slerp(q0, q1, a.unsqueeze(-1).expand({Fo, J}));
        out.poses = to_vector(quaternion_to_axis_angle(qk));
        out.trans = lerp(m.trans, 3);
    } else {
        out.positions = lerp(m.positions, static_cast<int64_t>(J) * 3);
        if (!m.trans.empty()) out.trans = lerp(m.trans, 3);
    }
    return out;
}

std::vector<int> window_starts(int frames, int window, int stride) {
    if (window < 1 || stride < 1) throw std::invalid_argument("window_starts: window and stride must be >= 1");
    std::vector<int> out;
    for (int s = 0; s + window <= frames; s += stride) out.push_back(s);
    return out;
}

std::vector<int32_t> mirrored_label_ids(const std::vector<std::string>& vocab) {
    auto swap_sides = [](const std::string& name) {
        std::string out;
        for (size_t i = 0; i < name.size();) {
            if (name.compare(i, 4, "left") == 0) {
                out += "right";
                i += 4;
            } else if (name.compare(i, 5, "right") == 0) {
                out += "left";
                i += 5;
            } else {
                out += name[i++];
            }
        }
        return out;
    };
    std::vector<int32_t> ids(vocab.size());
    for (size_t k = 0; k < vocab.size(); ++k) {
        const auto it = std::find(vocab.begin(), vocab.end(), swap_sides(vocab[k]));
        ids[k] = static_cast<int32_t>(it == vocab.end() ? k : static_cast<size_t>(it - vocab.begin()));
    }
    return ids;
}

int64_t append_mirrored_training_windows(TrainingData& d) {
    const int64_t N = d.num_windows, W = d.window, J = d.num_joints;
    std::vector<int64_t> train;
    for (int64_t n = 0; n < N; ++n)
        if (d.split[static_cast<size_t>(n)] == 0) train.push_back(n);
    if (train.empty()) return 0;
    const Skeleton& skel = Skeleton::by_joint_count(static_cast<int>(J));
    auto idx = at::tensor(train, at::kLong);
    const int64_t M = idx.size(0);
    auto rows = [&](std::vector<float>& v, at::IntArrayRef shape) {
        return at::from_blob(v.data(), shape, at::kFloat).index_select(0, idx);
    };
    auto append = [](std::vector<float>& v, const at::Tensor& t) {
        auto c = t.to(at::kFloat).contiguous();
        v.insert(v.end(), c.data_ptr<float>(), c.data_ptr<float>() + c.numel());
    };
    auto trans = mirror_trans(rows(d.trans, {N, W, 3}));
    at::Tensor positions;
    if (d.rotations) {
        auto poses = mirror_rotations(rows(d.poses, {N, W, J, 3}), skel);
        positions = forward_kinematics_axis_angle(poses.to(at::kDouble), trans.to(at::kDouble), skel).positions;
        append(d.poses, poses);
    } else {
        positions = mirror_positions(rows(d.positions, {N, W, J, 3}), skel);
    }
    append(d.trans, trans);
    append(d.positions, positions);
    auto contacts = at::from_blob(d.contacts.data(), {N, W, 4}, at::kByte).index_select(0, idx);
    auto swapped = mirror_contacts(contacts).contiguous();
    d.contacts.insert(d.contacts.end(), swapped.data_ptr<uint8_t>(), swapped.data_ptr<uint8_t>() + swapped.numel());
    std::map<std::string, std::vector<int32_t>> mirrored;
    for (const auto& [field, ids] : d.labels) {
        const auto v = d.vocab.find(field);
        if (v != d.vocab.end()) mirrored[field] = mirrored_label_ids(v->second);
    }
    for (int64_t n : train) {
        d.split.push_back(0);
        d.clip.push_back(d.clip[static_cast<size_t>(n)]);
        d.start.push_back(d.start[static_cast<size_t>(n)]);
        for (auto& [field, ids] : d.labels) {
            const int32_t id = ids[static_cast<size_t>(n)];
            const auto& map = mirrored[field];
            ids.push_back(id >= 0 && static_cast<size_t>(id) < map.size() ? map[static_cast<size_t>(id)] : id);
        }
    }
    d.num_windows = N + M;
    return M;
}

std::vector<uint8_t> split_by_clip(int clips, double test_fraction, uint64_t seed) {
    if (!(test_fraction >= 0 && test_fraction <= 1)) throw std::invalid_argument("split_by_clip: test_fraction must be in [0, 1]");
    std::vector<uint8_t> out(std::max(clips, 0), 0);
    if (clips <= 0) return out;
    int n_test = static_cast<int>(std::lround(test_fraction * clips));
    if (test_fraction > 0 && n_test == 0 && clips >= 2) n_test = 1;  // a requested test split is never empty
    if (test_fraction < 1 && n_test >= clips) n_test = clips - 1;    // nor the train split
    std::vector<int> order(clips);
    for (int i = 0; i < clips; ++i) order[i] = i;
    // Fisher-Yates with mt19937_64 (fully specified by the standard, unlike std::shuffle)
    std::mt19937_64 rng(seed);
    for (int i = clips - 1; i > 0; --i) std::swap(order[i], order[rng() % static_cast<uint64_t>(i + 1)]);
    for (int i = 0; i < n_test; ++i) out[order[i]] = 1;
    return out;
}

// ---------------------------------------------------------------------------------------------
// DatasetBuilder
// ---------------------------------------------------------------------------------------------

DatasetBuilder::DatasetBuilder(PrepareOptions options) : options_(std::move(options)) {
    const auto& o = options_;
    if (!(o.fps > 0)) throw std::invalid_argument("prepare: --fps must be positive, got " + std::to_string(o.fps));
    if (o.window < 2) throw std::invalid_argument("prepare: --window must be at least 2 frames, got " + std::to_string(o.window));
    if (o.stride < 1) throw std::invalid_argument("prepare: --stride must be at least 1, got " + std::to_string(o.stride));
    if (!(o.test_fraction >= 0 && o.test_fraction <= 1))
        throw std::invalid_argument("prepare: --test-fraction must be in [0, 1], got " + std::to_string(o.test_fraction));
    data_.window = o.window;
    data_.stride = o.stride;
    data_.fps = o.fps;
}

void DatasetBuilder::skip(const std::string& source, const std::string& reason) {
    ++summary_.clips_read;
    summary_.skipped.push_back({source, reason});
}

ProcessedClip process_clip(const Motion& clip, const PrepareOptions& options) {
    ProcessedClip out;
    out.name = clip.source.empty() ? std::string("<unnamed clip>") : clip.source;
    out.labels = clip.labels;
    out.num_joints = clip.num_joints;
    out.rotations = has_rotations(clip);
    Motion m;
    try {
        m = resample_motion(clip, options.fps);  // checks the clip first
    } catch (const std::exception& e) {
        out.skip_reason = e.what();
        return out;
    }
    out.frames = m.num_frames;
    const int W = options.window;
    auto starts = window_starts(m.num_frames, W, options.stride);
    if (starts.empty()) {
        std::ostringstream r;
        r << "too short: " << m.num_frames << " frames at " << options.fps << " fps, a window needs " << W;
        out.skip_reason = r.str();
        return out;
    }
    const int64_t N = static_cast<int64_t>(starts.size()), J = m.num_joints, F = m.num_frames;
    std::vector<int64_t> idx;
    idx.reserve(N * W);
    for (int s : starts)
        for (int t = 0; t < W; ++t) idx.push_back(s + t);
    auto frames = at::tensor(idx, at::kLong);
    const Skeleton& skel = motion_skeleton(m.num_joints);
    at::Tensor positions;
    try {
        if (out.rotations) {
            auto poses = view(m.poses, {F, J, 3}).index_select(0, frames).view({N, W, J, 3});
            auto trans = view(m.trans, {F, 3}).index_select(0, frames).view({N, W, 3});
            auto canon = canonicalize(poses, trans, skel);
            positions = forward_kinematics_axis_angle(canon.poses, canon.trans, skel).positions;
            append_float(out.poses, canon.poses);
            append_float(out.trans, canon.trans);
        } else {
            auto p = view(m.positions, {F, J, 3}).index_select(0, frames).view({N, W, J, 3});
            positions = canonicalize_positions(p);
            append_float(out.trans, positions.select(-2, 0));
        }
    } catch (const std::exception& e) {
        out.poses.clear();
        out.trans.clear();
        out.skip_reason = std::string("canonicalisation failed: ") + e.what();
        return out;
    }
    append_float(out.positions, positions);
    auto contacts = foot_contacts(positions, options.fps, options.contact, "prepare").to(at::kByte).contiguous();
    out.contacts.assign(contacts.data_ptr<uint8_t>(), contacts.data_ptr<uint8_t>() + contacts.numel());
    out.starts.assign(starts.begin(), starts.end());
    out.num_windows = N;
    return out;
}

int DatasetBuilder::add_clip(const Motion& clip) { return add(process_clip(clip, options_)); }

int DatasetBuilder::add(ProcessedClip c) {
    ++summary_.clips_read;
    if (!c.skip_reason.empty()) {
        summary_.skipped.push_back({c.name, c.skip_reason});
        return 0;
    }
    if (kind_known_ && (c.num_joints != data_.num_joints || c.rotations != data_.rotations)) {
        summary_.skipped.push_back({c.name, "has " + std::to_string(c.num_joints) + " joints" + (c.rotations ? " with" : " without") +
                                                " rotations; the dataset so far has " + std::to_string(data_.num_joints) +
                                                (data_.rotations ? " with" : " without") + " rotations"});
        return 0;
    }
    if (!kind_known_) {
        data_.num_joints = c.num_joints;
        data_.rotations = c.rotations;
        kind_known_ = true;
    }
    const int32_t id = static_cast<int32_t>(clips_.size());
    data_.poses.insert(data_.poses.end(), c.poses.begin(), c.poses.end());
    data_.trans.insert(data_.trans.end(), c.trans.begin(), c.trans.end());
    data_.positions.insert(data_.positions.end(), c.positions.begin(), c.positions.end());
    data_.contacts.insert(data_.contacts.end(), c.contacts.begin(), c.contacts.end());
    data_.start.insert(data_.start.end(), c.starts.begin(), c.starts.end());
    data_.clip.insert(data_.clip.end(), static_cast<size_t>(c.num_windows), id);
    clips_.push_back({c.name, std::move(c.labels), data_.num_windows, c.num_windows});
    data_.num_windows += c.num_windows;
    ++summary_.clips_used;
    summary_.frames += c.frames;
    summary_.seconds += c.frames / options_.fps;
    return static_cast<int>(c.num_windows);
}

TrainingData DatasetBuilder::finish() {
    if (clips_.empty()) {
        std::string why = summary_.skipped.empty() ? std::string("no clips were given")
                                                   : "every clip was skipped; first: " + summary_.skipped[0].source + ": " +
                                                         summary_.skipped[0].reason;
        throw std::runtime_error("prepare: no training windows (" + why + ")");
    }
    TrainingData d = std::move(data_);
    data_ = TrainingData{};
    const int C = static_cast<int>(clips_.size());

    // split by clip
    d.clip_split = split_by_clip(C, options_.test_fraction, options_.seed);
    d.source_names = {options_.sources.empty() ? std::string("unnamed source") : options_.sources[0]};
    for (size_t i = 1; i < options_.sources.size(); ++i) d.source_names[0] += ", " + options_.sources[i];
    d.clip_source.assign(C, 0);
    d.split.assign(d.num_windows, 0);
    for (int c = 0; c < C; ++c) {
        d.clip_names.push_back(clips_[c].name);
        for (int64_t w = 0; w < clips_[c].num_windows; ++w) d.split[clips_[c].first_window + w] = d.clip_split[c];
        (d.clip_split[c] ? summary_.clips_test : summary_.clips_train)++;
        (d.clip_split[c] ? summary_.windows_test : summary_.windows_train) += clips_[c].num_windows;
    }

    // vocabularies: sorted unique values per field; "none" where a clip lacks the field
    std::set<std::string> fields;
    for (const auto& c : clips_)
        for (const auto& kv : c.labels) fields.insert(kv.first);
    for (const auto& field : fields) {
        std::set<std::string> values;
        for (const auto& c : clips_) {
            auto it = c.labels.find(field);
            values.insert(it == c.labels.end() ? "none" : it->second);
        }
        std::vector<std::string> vocab(values.begin(), values.end());
        std::vector<int32_t> ids(d.num_windows);
        for (const auto& c : clips_) {
            auto it = c.labels.find(field);
            const std::string& v = it == c.labels.end() ? std::string("none") : it->second;
            int32_t id = static_cast<int32_t>(std::lower_bound(vocab.begin(), vocab.end(), v) - vocab.begin());
            std::fill(ids.begin() + c.first_window, ids.begin() + c.first_window + c.num_windows, id);
        }
        d.labels[field] = std::move(ids);
        d.vocab[field] = vocab;
        summary_.vocabularies[field] = vocab;
    }

    nlohmann::json meta;
    meta["format"] = "vmdm.training-data";
    meta["version"] = 1;
    meta["sources"] = options_.sources;
    meta["command"] = options_.command;
    meta["fps"] = options_.fps;
    meta["window"] = options_.window;
    meta["stride"] = options_.stride;
    meta["test_fraction"] = options_.test_fraction;
    meta["seed"] = options_.seed;
    meta["contact"] = {{"joints", {kFootJoints[0], kFootJoints[1], kFootJoints[2], kFootJoints[3]}},
                       {"joint_names", {"left_ankle", "right_ankle", "left_foot", "right_foot"}},
                       {"rule", "low and vertically still (vmdm/geometry/contacts.h), as the foot-skating metric"},
                       {"max_height_m", options_.contact.max_height},
                       {"ankle_height", "max_height plus the ankle's rest height above the toe"},
                       {"max_vertical_speed_m_per_s", options_.contact.max_vertical_speed},
                       {"vertical_speed", "forward difference |y[t+1] - y[t]| * fps"},
                       {"height", "above the window floor (lowest foot joint over the window, y = 0)"}};
    meta["canonical"] = "frame-0 pelvis at x = z = 0, frame 0 facing +Z, floor y = 0 (SPEC 3)";
    meta["resampling"] = "slerp on quaternions for joint rotations, linear for trans and positions";
    meta["split"] = "by clip: mt19937_64(seed) Fisher-Yates, round(test_fraction * clips) to test";
    meta["summary"] = {{"clips_read", summary_.clips_read},
                       {"clips_used", summary_.clips_used},
                       {"clips_train", summary_.clips_train},
                       {"clips_test", summary_.clips_test},
                       {"windows_train", summary_.windows_train},
                       {"windows_test", summary_.windows_test},
                       {"frames", summary_.frames},
                       {"seconds", summary_.seconds}};
    nlohmann::json skipped = nlohmann::json::array();
    for (const auto& s : summary_.skipped) skipped.push_back({{"source", s.source}, {"reason", s.reason}});
    meta["skipped"] = skipped;
    // dump with replacement so a non-UTF-8 file name cannot make the whole file unwritable
    d.meta = meta.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
    clips_.clear();
    return d;
}

TrainingData prepare_training_data(const std::vector<Motion>& clips, const PrepareOptions& options, PrepareSummary* summary) {
    DatasetBuilder b(options);
    for (const auto& c : clips) b.add_clip(c);
    TrainingData d = b.finish();
    if (summary) *summary = b.summary();
    return d;
}

std::string format_summary(const PrepareSummary& s) {
    std::ostringstream o;
    o << "clips: " << s.clips_read << " read, " << s.clips_used << " used (" << s.clips_train << " train, " << s.clips_test
      << " test), " << s.skipped.size() << " skipped\n";
    o << "windows: " << s.windows_train << " train, " << s.windows_test << " test\n";
    o.setf(std::ios::fixed);
    o.precision(1);
    o << "motion: " << s.frames << " frames, " << s.seconds << " s (" << s.seconds / 60.0 << " min)\n";
    for (const auto& [field, vocab] : s.vocabularies)
        o << "vocab " << field << " (" << vocab.size() << "): " << json_list(vocab, 40) << "\n";
    if (!s.skipped.empty()) {
        o << "skipped:\n";
        for (size_t i = 0; i < s.skipped.size() && i < 20; ++i)
            o << "  " << s.skipped[i].source << ": " << s.skipped[i].reason << "\n";
        if (s.skipped.size() > 20) o << "  ... and " << s.skipped.size() - 20 << " more (all are listed in the file's meta)\n";
    }
    if (s.elapsed_seconds > 0) {
        o << "time: " << s.elapsed_seconds << " s (" << s.clips_read / s.elapsed_seconds << " clips/s, "
          << static_cast<double>(s.frames) / s.elapsed_seconds << " output frames/s)\n";
    }
    return o.str();
}

// ---------------------------------------------------------------------------------------------
// File
// ---------------------------------------------------------------------------------------------

void save_training_data(const std::string& path, const TrainingData& d) {
    const int64_t N = d.num_windows, W = d.window, J = d.num_joints;
    NpzFile f(path);
    f.set("format", NpyArray::scalar_string("vmdm.training-data"));
    f.set("poses", d.rotations ? NpyArray::from({N, W, J, 3}, d.poses) : NpyArray::empty(DType::Float32, {N, W, 0, 3}));
    f.set("trans", NpyArray::from({N, W, 3}, d.trans));
    f.set("positions", NpyArray::from({N, W, J, 3}, d.positions));
    f.set("contacts", NpyArray::from({N, W, 4}, d.contacts));
    f.set("split", NpyArray::from({N}, d.split));
    f.set("clip", NpyArray::from({N}, d.clip));
    f.set("start", NpyArray::from({N}, d.start));
    for (const auto& [field, ids] : d.labels) {
        f.set("label_" + field, NpyArray::from({N}, ids));
        f.set("vocab_" + field, NpyArray::from_strings({static_cast<int64_t>(d.vocab.at(field).size())}, d.vocab.at(field)));
    }
    f.set("clip_names", NpyArray::from_strings({static_cast<int64_t>(d.clip_names.size())}, d.clip_names));
    f.set("clip_split", NpyArray::from({static_cast<int64_t>(d.clip_split.size())}, d.clip_split));
    if (!d.source_names.empty()) {
        f.set("clip_source", NpyArray::from({static_cast<int64_t>(d.clip_source.size())}, d.clip_source));
        f.set("source_names", NpyArray::from_strings({static_cast<int64_t>(d.source_names.size())}, d.source_names));
    }
    f.set("fps", NpyArray::scalar(d.fps));
    f.set("window", NpyArray::scalar(static_cast<double>(d.window), DType::Int64));
    f.set("stride", NpyArray::scalar(static_cast<double>(d.stride), DType::Int64));
    f.set("skeleton", NpyArray::scalar_string(motion_skeleton_name(d.num_joints)));
    f.set("meta", NpyArray::scalar_string(d.meta));
    write_npz(path, f);
}

namespace {
template <class T>
std::vector<T> typed(const NpzFile& f, const std::string& key, std::vector<int64_t> shape) {
    const NpyArray& a = f.at(key);
    if (a.shape != shape)
        throw NpzError(f.source(), key, "expected shape " + NpyArray{DType::Float32, shape, {}, {}}.shape_string() + ", got " +
                                            a.shape_string());
    if (a.dtype != dtype_of<T>())
        throw NpzError(f.source(), key, "expected dtype " + dtype_name(dtype_of<T>()) + ", got " + dtype_name(a.dtype));
    const T* p = a.data<T>();
    return std::vector<T>(p, p + a.size());
}
}  // namespace

TrainingData load_training_data(const std::string& path) {
    NpzFile f = read_npz(path);
    if (!f.contains("format") || f.at("format").string_value() != "vmdm.training-data")
        throw NpzError(path, "format", "not a vMDM training-data file (vmdm prepare writes them)");
    TrainingData d;
    const NpyArray& pos = f.at("positions");
    if (pos.ndim() != 4 || pos.shape[3] != 3) throw NpzError(path, "positions", "expected (N, W, J, 3), got " + pos.shape_string());
    const int64_t N = pos.shape[0], W = pos.shape[1], J = pos.shape[2];
    d.num_windows = N;
    d.window = static_cast<int>(W);
    d.num_joints = static_cast<int>(J);
    d.fps = f.at("fps").scalar_value();
    d.stride = f.contains("stride") ? static_cast<int>(f.at("stride").scalar_value()) : d.window;
    d.rotations = f.at("poses").ndim() == 4 && f.at("poses").shape[2] == J;
    if (d.rotations) d.poses = typed<float>(f, "poses", {N, W, J, 3});
    d.trans = typed<float>(f, "trans", {N, W, 3});
    d.positions = typed<float>(f, "positions", {N, W, J, 3});
    d.contacts = typed<uint8_t>(f, "contacts", {N, W, 4});
    d.split = typed<uint8_t>(f, "split", {N});
    d.clip = typed<int32_t>(f, "clip", {N});
    if (f.contains("start")) d.start = typed<int32_t>(f, "start", {N});
    for (const auto& name : f.names()) {
        if (name.rfind("label_", 0) != 0) continue;
        std::string field = name.substr(6);
        d.labels[field] = typed<int32_t>(f, name, {N});
        d.vocab[field] = f.at("vocab_" + field).strings;
    }
    if (f.contains("clip_names")) d.clip_names = f.at("clip_names").strings;
    if (f.contains("clip_split")) {
        const NpyArray& cs = f.at("clip_split");
        d.clip_split = typed<uint8_t>(f, "clip_split", cs.shape);
    }
    if (f.contains("source_names")) {
        d.source_names = f.at("source_names").strings;
        d.clip_source = typed<int32_t>(f, "clip_source", {static_cast<int64_t>(d.clip_names.size())});
        for (int32_t s : d.clip_source)
            if (s < 0 || s >= static_cast<int32_t>(d.source_names.size()))
                throw NpzError(path, "clip_source", "id " + std::to_string(s) + " is outside source_names (" +
                                                        std::to_string(d.source_names.size()) + " entries)");
    }
    d.meta = f.contains("meta") ? f.at("meta").string_value() : "{}";
    return d;
}

TrainingData merge_training_data(const std::vector<TrainingData>& parts, const std::vector<std::string>& names) {
    if (parts.empty()) throw std::invalid_argument("merge: no inputs");
    if (names.size() != parts.size()) throw std::invalid_argument("merge: one name per input is needed");
    const TrainingData& first = parts[0];
    for (size_t i = 1; i < parts.size(); ++i) {
        const TrainingData& p = parts[i];
        auto mismatch = [&](const std::string& what, const std::string& a, const std::string& b) {
            throw std::invalid_argument("merge: " + names[i] + " has " + what + " " + b + ", but " + names[0] + " has " + a +
                                        " (prepare both with the same settings)");
        };
        if (p.fps != first.fps) mismatch("fps", std::to_string(first.fps), std::to_string(p.fps));
        if (p.window != first.window) mismatch("window", std::to_string(first.window), std::to_string(p.window));
        if (p.num_joints != first.num_joints) mismatch("joint count", std::to_string(first.num_joints), std::to_string(p.num_joints));
        if (p.rotations != first.rotations)
            mismatch("data kind", first.rotations ? "rotations" : "positions only", p.rotations ? "rotations" : "positions only");
    }
    TrainingData d;
    d.window = first.window;
    d.stride = first.stride;
    d.num_joints = first.num_joints;
    d.rotations = first.rotations;
    d.fps = first.fps;

    // merged vocabularies: union of fields, sorted union of values ("none" for a part without the field)
    std::set<std::string> fields;
    for (const auto& p : parts)
        for (const auto& kv : p.vocab) fields.insert(kv.first);
    for (const auto& field : fields) {
        std::set<std::string> values;
        for (const auto& p : parts) {
            auto it = p.vocab.find(field);
            if (it == p.vocab.end()) values.insert("none");
            else values.insert(it->second.begin(), it->second.end());
        }
        d.vocab[field] = std::vector<std::string>(values.begin(), values.end());
    }

    nlohmann::json inputs = nlohmann::json::array();
    std::set<int> strides;
    for (size_t i = 0; i < parts.size(); ++i) {
        const TrainingData& p = parts[i];
        const int64_t n = p.num_windows;
        if (static_cast<int64_t>(p.split.size()) != n || static_cast<int64_t>(p.clip.size()) != n)
            throw std::invalid_argument("merge: " + names[i] + ": split or clip arrays do not have one entry per window");
        strides.insert(p.stride);
        const int32_t clip_offset = static_cast<int32_t>(d.clip_names.size());
        const int32_t source_offset = static_cast<int32_t>(d.source_names.size());
        d.poses.insert(d.poses.end(), p.poses.begin(), p.poses.end());
        d.trans.insert(d.trans.end(), p.trans.begin(), p.trans.end());
        d.positions.insert(d.positions.end(), p.positions.begin(), p.positions.end());
        d.contacts.insert(d.contacts.end(), p.contacts.begin(), p.contacts.end());
        d.split.insert(d.split.end(), p.split.begin(), p.split.end());
        if (p.start.empty()) d.start.insert(d.start.end(), static_cast<size_t>(n), 0);
        else d.start.insert(d.start.end(), p.start.begin(), p.start.end());
        for (int32_t c : p.clip) d.clip.push_back(clip_offset + c);
        // clips: names, splits and provenance (a part merged before keeps its own sources)
        int64_t clips = static_cast<int64_t>(p.clip_names.size());
        for (int32_t c : p.clip) clips = std::max<int64_t>(clips, c + 1);
        for (int64_t c = 0; c < clips; ++c) {
            d.clip_names.push_back(c < static_cast<int64_t>(p.clip_names.size()) ? p.clip_names[c] : names[i] + "#" + std::to_string(c));
            d.clip_split.push_back(c < static_cast<int64_t>(p.clip_split.size()) ? p.clip_split[c] : 0);
            d.clip_source.push_back(source_offset + (p.source_names.empty() ? 0 : p.clip_source.at(c)));
        }
        if (p.source_names.empty()) d.source_names.push_back(names[i]);
        else d.source_names.insert(d.source_names.end(), p.source_names.begin(), p.source_names.end());
        // labels remapped by name
        for (const auto& [field, vocab] : d.vocab) {
            auto& out = d.labels[field];
            auto vit = p.vocab.find(field);
            auto lit = p.labels.find(field);
            if (vit == p.vocab.end() || lit == p.labels.end()) {
                int32_t none = static_cast<int32_t>(std::lower_bound(vocab.begin(), vocab.end(), "none") - vocab.begin());
                out.insert(out.end(), static_cast<size_t>(n), none);
                continue;
            }
            std::vector<int32_t> remap(vit->second.size());
            for (size_t k = 0; k < remap.size(); ++k)
                remap[k] = static_cast<int32_t>(std::lower_bound(vocab.begin(), vocab.end(), vit->second[k]) - vocab.begin());
            for (int32_t id : lit->second) {
                if (id < 0 || id >= static_cast<int32_t>(remap.size()))
                    throw std::invalid_argument("merge: " + names[i] + ": label_" + field + " id " + std::to_string(id) +
                                                " is outside its vocabulary");
                out.push_back(remap[id]);
            }
        }
        d.num_windows += n;
        nlohmann::json part_meta = nlohmann::json::parse(p.meta.empty() ? "{}" : p.meta, nullptr, false);
        if (part_meta.is_discarded()) part_meta = p.meta;
        inputs.push_back({{"name", names[i]}, {"windows", n}, {"clips", clips}, {"meta", part_meta}});
    }
    nlohmann::json meta;
    meta["format"] = "vmdm.training-data";
    meta["version"] = 1;
    meta["merged_from"] = inputs;
    meta["sources"] = d.source_names;
    meta["fps"] = d.fps;
    meta["window"] = d.window;
    meta["stride"] = d.stride;
    if (strides.size() > 1) meta["note"] = "inputs have different strides; 'stride' is the first input's";
    meta["labels"] = "merged by name; an input without a field has the value 'none' for it (read as no label)";
    int64_t train = 0;
    for (uint8_t s : d.split) train += s == 0;
    meta["summary"] = {{"windows_train", train}, {"windows_test", d.num_windows - train}, {"clips", d.clip_names.size()}};
    d.meta = meta.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
    return d;
}

}  // namespace vmdm
