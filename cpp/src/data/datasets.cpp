#include "vmdm/data/datasets.h"

#include <ATen/Parallel.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cstring>
#include <chrono>
#include <condition_variable>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <mutex>
#include <regex>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "vmdm/data/motion_io.h"
#include "vmdm/data/retarget.h"
#include "vmdm/geometry/rotations.h"
#include "vmdm/geometry/skeleton.h"
#include "vmdm/io/asf_amc.h"
#include "vmdm/io/bvh.h"
#include "vmdm/io/npz.h"
#include "vmdm/process.h"
#include "vmdm/io/temp_folder.h"
#include "vmdm/progress.h"
#include "vmdm/runtime.h"

namespace vmdm {

namespace fs = std::filesystem;

const std::vector<std::string>& prepare_source_names() {
    static const std::vector<std::string> names = {"100style", "bandai-namco", "cmu", "bvh", "humanml3d", "humanact12", "smpl-npz"};
    return names;
}

UpAxis up_axis_from_name(const std::string& name) {
    if (name == "auto") return UpAxis::Auto;
    if (name == "y") return UpAxis::Y;
    if (name == "z") return UpAxis::Z;
    throw std::invalid_argument("unknown up axis '" + name + "'; valid: auto, y, z");
}

namespace {

std::string lower(std::string s) {
    std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
    return s;
}

bool has_ext(const fs::path& p, const std::string& ext) { return lower(p.extension().string()) == ext; }

// Files with extension `ext` under `root` (recursively when asked), sorted so runs are reproducible.
std::vector<fs::path> find_files(const fs::path& root, const std::string& ext, bool recursive) {
    std::vector<fs::path> out;
    std::error_code ec;
    if (fs::is_regular_file(root, ec)) {
        if (has_ext(root, ext)) out.push_back(root);
        return out;
    }
    auto opts = fs::directory_options::skip_permission_denied;
    if (recursive) {
        for (fs::recursive_directory_iterator it(root, opts, ec), end; !ec && it != end; it.increment(ec))
            if (it->is_regular_file(ec) && has_ext(it->path(), ext)) out.push_back(it->path());
    } else {
        for (fs::directory_iterator it(root, opts, ec), end; !ec && it != end; it.increment(ec))
            if (it->is_regular_file(ec) && has_ext(it->path(), ext)) out.push_back(it->path());
    }
    std::sort(out.begin(), out.end());
    return out;
}

void require_path(const std::string& path, const std::string& source) {
    if (path.empty()) throw std::invalid_argument("prepare --source " + source + ": --input is required");
    std::error_code ec;
    if (!fs::exists(path, ec)) throw std::invalid_argument("prepare --source " + source + ": input path does not exist: " + path);
}

std::string trim(std::string s) {
    while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.pop_back();
    size_t i = 0;
    while (i < s.size() && std::isspace(static_cast<unsigned char>(s[i]))) ++i;
    return s.substr(i);
}

std::vector<std::string> split_csv_line(const std::string& line) {
    // Frame_Cuts.csv has no quoted fields; a plain split keeps this simple
    std::vector<std::string> out;
    std::string cell;
    std::stringstream ss(line);
    while (std::getline(ss, cell, ',')) out.push_back(trim(cell));
    if (!line.empty() && line.back() == ',') out.push_back("");
    return out;
}

// A copy of frames [start, stop) of a source motion.
SourceMotion slice_frames(const SourceMotion& s, int start, int stop) {
    SourceMotion out;
    out.skeleton = s.skeleton;
    out.fps = s.fps;
    out.labels = s.labels;
    out.source_path = s.source_path;
    const size_t J = static_cast<size_t>(s.skeleton.num_joints());
    out.num_frames = stop - start;
    out.local_rotations.assign(s.local_rotations.begin() + start * J, s.local_rotations.begin() + stop * J);
    out.root_positions.assign(s.root_positions.begin() + start, s.root_positions.begin() + stop);
    if (!s.animated_offsets.empty())
        out.animated_offsets.assign(s.animated_offsets.begin() + start * J, s.animated_offsets.begin() + stop * J);
    return out;
}

// Labels for a clip from the --labels file: by stem, or by the path relative to the input root.
std::map<std::string, std::string> lookup_labels(const std::map<std::string, std::map<std::string, std::string>>& table,
                                                 const fs::path& file, const fs::path& root) {
    if (table.empty()) return {};
    auto it = table.find(file.stem().string());
    if (it != table.end()) return it->second;
    std::error_code ec;
    fs::path rel = fs::relative(file, fs::is_directory(root, ec) ? root : root.parent_path(), ec);
    if (!ec) {
        it = table.find(rel.replace_extension().generic_string());
        if (it != table.end()) return it->second;
    }
    return {};
}

// Shared, immutable state for the jobs of one run (preset loaded once, labels table).
struct Context {
    SourceOptions options;
    std::shared_ptr<RetargetPreset> preset;
    std::map<std::string, std::map<std::string, std::string>> labels;
};

std::shared_ptr<RetargetPreset> load_preset(const SourceOptions& o, const std::string& fallback) {
    std::string name = o.preset.empty() ? fallback : o.preset;
    if (name.empty())
        throw std::invalid_argument("prepare --source " + o.source + ": --preset is required (a preset name or a .json joint map; "
                                    "available presets: " + [] {
                                        std::string s;
                                        for (const auto& n : preset_names()) s += (s.empty() ? "" : ", ") + n;
                                        return s;
                                    }() + ")");
    return std::make_shared<RetargetPreset>(RetargetPreset::load(name));
}

Motion retarget(const SourceMotion& src, const Context& ctx) { return retarget_to_smpl(src, *ctx.preset); }

// ---------------- sources ----------------

std::vector<ClipJob> discover_100style(const std::shared_ptr<Context>& ctx) {
    const fs::path root = ctx->options.input;
    if (!fs::is_directory(root))
        throw std::invalid_argument("prepare --source 100style: --input must be the 100STYLE folder (<root>/<Style>/<Style>_<Content>.bvh), got " +
                                    root.string());
    auto cuts = std::make_shared<std::map<std::string, std::map<std::string, FrameCut>>>();
    fs::path csv = root / "Frame_Cuts.csv";
    if (fs::exists(csv)) *cuts = read_100style_frame_cuts(csv.string());
    std::vector<ClipJob> jobs;
    std::vector<fs::path> styles;
    for (const auto& e : fs::directory_iterator(root))
        if (e.is_directory()) styles.push_back(e.path());
    std::sort(styles.begin(), styles.end());
    for (const auto& dir : styles) {
        const std::string style = dir.filename().string();
        for (const auto& file : find_files(dir, ".bvh", false)) {
            std::string stem = file.stem().string();
            std::string content = stem.rfind(style + "_", 0) == 0 ? stem.substr(style.size() + 1)
                                                                  : stem.substr(stem.find_last_of('_') + 1);
            jobs.push_back({file.string(), [ctx, cuts, file, style, content]() {
                                SourceMotion src = read_bvh(file.string());
                                auto s = cuts->find(style);
                                if (s != cuts->end()) {
                                    auto c = s->second.find(content);
                                    if (c != s->second.end()) {
                                        int start = std::clamp(c->second.start, 0, src.num_frames);
                                        int stop = std::clamp(c->second.stop, 0, src.num_frames);
                                        if (stop <= start)
                                            throw std::runtime_error("Frame_Cuts.csv cut [" + std::to_string(c->second.start) + ", " +
                                                                     std::to_string(c->second.stop) + ") leaves no frames of the file's " +
                                                                     std::to_string(src.num_frames));
                                        src = slice_frames(src, start, stop);
                                    }
                                }
                                Motion m = retarget(src, *ctx);
                                m.labels = {{"style", style}, {"content", content}};
                                m.source = file.string();
                                return std::vector<Motion>{m};
                            }});
        }
    }
    if (jobs.empty())
        throw std::invalid_argument("prepare --source 100style: no <Style>/<Style>_<Content>.bvh files under " + root.string());
    return jobs;
}

std::string strip_dataset_prefix(const std::string& s) {
    static const std::regex prefix("^dataset-[0-9]+_");
    return std::regex_replace(s, prefix, "");
}

std::vector<ClipJob> discover_bandai_namco(const std::shared_ptr<Context>& ctx) {
    const fs::path root = ctx->options.input;
    std::vector<fs::path> datasets;
    auto is_dataset = [](const fs::path& d) { return fs::exists(d / "cfg" / "content_label.txt") && fs::is_directory(d / "data"); };
    if (is_dataset(root)) datasets.push_back(root);
    else if (fs::is_directory(root))
        for (const auto& e : fs::directory_iterator(root))
            if (e.is_directory() && is_dataset(e.path())) datasets.push_back(e.path());
    std::sort(datasets.begin(), datasets.end());
    if (datasets.empty())
        throw std::invalid_argument("prepare --source bandai-namco: no Bandai-Namco dataset at " + root.string() +
                                    " (expected data/*.bvh and cfg/content_label.txt, cfg/style_label.txt, or folders holding them)");
    std::vector<ClipJob> jobs;
    for (const auto& d : datasets) {
        auto contents = std::make_shared<std::vector<std::string>>(read_name_list((d / "cfg" / "content_label.txt").string()));
        auto styles = std::make_shared<std::vector<std::string>>(read_name_list((d / "cfg" / "style_label.txt").string()));
        for (const auto& file : find_files(d / "data", ".bvh", false)) {
            jobs.push_back({file.string(), [ctx, contents, styles, file]() {
                                std::map<std::string, std::string> labels;
                                fs::path json = fs::path(file).replace_extension(".json");
                                if (fs::exists(json)) {
                                    std::ifstream in(json);
                                    nlohmann::json j;
                                    try {
                                        in >> j;
                                    } catch (const std::exception& e) {
                                        throw std::runtime_error(json.string() + ": not valid JSON: " + e.what());
                                    }
                                    auto pick = [&](const char* key, const std::vector<std::string>& names) {
                                        if (!j.contains(key) || !j[key].is_number_integer())
                                            throw std::runtime_error(json.string() + ": expected an integer \"" + key + "\"");
                                        int i = j[key].get<int>();
                                        if (i < 0 || i >= static_cast<int>(names.size()))
                                            throw std::runtime_error(json.string() + ": \"" + key + "\": " + std::to_string(i) +
                                                                     " is outside the " + std::to_string(names.size()) +
                                                                     " names of cfg/" + key + "_label.txt");
                                        return strip_dataset_prefix(names[i]);
                                    };
                                    labels["content"] = pick("content", *contents);
                                    labels["style"] = pick("style", *styles);
                                } else {
                                    // the documented file name: dataset-N_<content>_<style>_<id>
                                    static const std::regex name("^dataset-[0-9]+_([^_]+)_([^_]+)_[0-9]+$");
                                    std::smatch mm;
                                    std::string stem = file.stem().string();
                                    if (!std::regex_match(stem, mm, name))
                                        throw std::runtime_error("no " + json.filename().string() +
                                                                 " and the file name is not dataset-N_<content>_<style>_<id>");
                                    labels["content"] = mm[1];
                                    labels["style"] = mm[2];
                                }
                                Motion m = retarget(read_bvh(file.string()), *ctx);
                                m.labels = labels;
                                m.source = file.string();
                                return std::vector<Motion>{m};
                            }});
        }
    }
    if (jobs.empty()) throw std::invalid_argument("prepare --source bandai-namco: no .bvh files in " + root.string());
    return jobs;
}

std::vector<ClipJob> discover_cmu(const std::shared_ptr<Context>& ctx) {
    const fs::path root = ctx->options.input;
    std::vector<ClipJob> jobs;
    for (const auto& amc : find_files(root, ".amc", true)) {
        // 02_01.amc -> 02.asf; otherwise the only .asf beside it
        std::string stem = amc.stem().string();
        fs::path asf = amc.parent_path() / (stem.substr(0, stem.find('_')) + ".asf");
        if (!fs::exists(asf)) {
            auto asfs = find_files(amc.parent_path(), ".asf", false);
            asf = asfs.size() == 1 ? asfs[0] : fs::path();
        }
        jobs.push_back({amc.string(), [ctx, amc, asf]() {
                            if (asf.empty())
                                throw std::runtime_error("no ASF skeleton for it (expected " + amc.stem().string().substr(0, amc.stem().string().find('_')) +
                                                         ".asf, or a single .asf in its folder)");
                            Motion m = retarget(read_asf_amc(asf.string(), amc.string()), *ctx);
                            m.source = amc.string();
                            return std::vector<Motion>{m};
                        }});
    }
    if (jobs.empty()) throw std::invalid_argument("prepare --source cmu: no .amc files under " + root.string());
    return jobs;
}

std::vector<ClipJob> discover_bvh(const std::shared_ptr<Context>& ctx) {
    const fs::path root = ctx->options.input;
    std::vector<ClipJob> jobs;
    for (const auto& file : find_files(root, ".bvh", true)) {
        auto labels = lookup_labels(ctx->labels, file, root);
        jobs.push_back({file.string(), [ctx, file, labels]() {
                            Motion m = retarget(read_bvh(file.string()), *ctx);
                            m.labels = labels;
                            m.source = file.string();
                            return std::vector<Motion>{m};
                        }});
    }
    if (jobs.empty()) throw std::invalid_argument("prepare --source bvh: no .bvh files under " + root.string());
    return jobs;
}

std::vector<ClipJob> discover_humanml3d(const std::shared_ptr<Context>& ctx) {
    fs::path root = ctx->options.input;
    fs::path dir = fs::is_directory(root / "new_joints") ? root / "new_joints" : root;
    std::vector<ClipJob> jobs;
    for (const auto& file : find_files(dir, ".npy", false)) {
        auto labels = lookup_labels(ctx->labels, file, dir);
        jobs.push_back({file.string(), [ctx, file, labels]() {
                            Motion m = load_humanml3d_joints(file.string(), ctx->options.humanml3d_fps);
                            m.labels = labels;
                            return std::vector<Motion>{m};
                        }});
    }
    if (jobs.empty())
        throw std::invalid_argument("prepare --source humanml3d: no .npy files in " + dir.string() +
                                    " (expected <root>/new_joints/*.npy)");
    return jobs;
}

std::vector<ClipJob> discover_smpl_npz(const std::shared_ptr<Context>& ctx) {
    const fs::path root = ctx->options.input;
    std::vector<ClipJob> jobs;
    for (const auto& file : find_files(root, ".npz", true)) {
        auto labels = lookup_labels(ctx->labels, file, root);
        jobs.push_back({file.string(), [ctx, file, labels]() {
                            Motion m = load_smpl_npz(file.string(), ctx->options.up);
                            if (m.labels.empty()) m.labels = labels;
                            return std::vector<Motion>{m};
                        }});
    }
    if (jobs.empty()) throw std::invalid_argument("prepare --source smpl-npz: no .npz files under " + root.string());
    return jobs;
}


std::vector<ClipJob> discover_humanact12(const std::shared_ptr<Context>& ctx) {
    fs::path input = ctx->options.input;
    if (fs::is_directory(input)) input /= "humanact12poses.pkl";
    if (!fs::exists(input))
        throw std::invalid_argument("prepare --source humanact12: no humanact12poses.pkl at " + input.string());
    // The pickle is read in Python (restricted unpickler, python/vmdm/datasets.py) and handed over as a
    // motion collection .npz: unpickling in C++ would mean reimplementing pickle for one file.
    auto tmp = std::make_shared<TempFolder>("vmdm-prepare");  // removed with its files when the last job holding it is gone
    std::string out = tmp->file("humanact12.npz");
    std::vector<std::string> argv = {ctx->options.python, "-m", "vmdm.datasets", "humanact12", "--input", input.string(),
                                     "--out", out, "--fps", std::to_string(ctx->options.humanact12_fps)};
    int rc = run_program(argv, {ctx->options.python_path});
    if (rc != 0)
        throw std::runtime_error("prepare --source humanact12: '" + ctx->options.python + " -m vmdm.datasets humanact12' failed (exit " +
                                 std::to_string(rc) + "); its message is above");
    auto clips = std::make_shared<std::vector<Motion>>(load_motions_npz(out));
    std::vector<ClipJob> jobs;
    for (size_t i = 0; i < clips->size(); ++i)
        jobs.push_back({(*clips)[i].source, [clips, tmp, i]() { return std::vector<Motion>{(*clips)[i]}; }});
    return jobs;
}

}  // namespace

std::vector<ClipJob> discover_clips(const SourceOptions& options) {
    const auto& names = prepare_source_names();
    if (std::find(names.begin(), names.end(), options.source) == names.end()) {
        std::string valid;
        for (const auto& n : names) valid += (valid.empty() ? "" : ", ") + n;
        throw std::invalid_argument("unknown source '" + options.source + "'; valid sources: " + valid);
    }
    require_path(options.input, options.source);
    auto ctx = std::make_shared<Context>();
    ctx->options = options;
    if (!options.labels_file.empty()) ctx->labels = read_labels_file(options.labels_file);
    const std::string& s = options.source;
    if (s == "100style") ctx->preset = load_preset(options, "100style");
    if (s == "bandai-namco") ctx->preset = load_preset(options, "bandai-namco");
    if (s == "cmu") ctx->preset = load_preset(options, "cmu");
    if (s == "bvh") ctx->preset = load_preset(options, "");
    if (s == "100style") return discover_100style(ctx);
    if (s == "bandai-namco") return discover_bandai_namco(ctx);
    if (s == "cmu") return discover_cmu(ctx);
    if (s == "bvh") return discover_bvh(ctx);
    if (s == "humanml3d") return discover_humanml3d(ctx);
    if (s == "humanact12") return discover_humanact12(ctx);
    return discover_smpl_npz(ctx);
}

PrepareSummary prepare_dataset(const SourceOptions& source, const PrepareOptions& options, const std::string& out_path,
                               bool progress, int threads) {
    auto t0 = std::chrono::steady_clock::now();
    auto jobs = discover_clips(source);
    DatasetBuilder builder(options);  // checks the options before any work
    if (threads <= 0) threads = available_cpus();
    threads = std::max(1, std::min<int>(threads, static_cast<int>(jobs.size())));

    // Reading, retargeting and windowing a clip is a long series of small tensor ops: they run
    // fastest on one intra-op thread each (OpenMP's pool only adds overhead, and spins badly on a
    // busy machine), so the parallelism is across clips: `threads` workers, each on its own
    // clip, with the results appended in file order so the output does not depend on timing.
    const int saved_threads = at::get_num_threads();
    at::set_num_threads(1);
    struct Result {
        bool ready = false;
        std::vector<ProcessedClip> clips;
        std::string error;
    };
    std::vector<Result> results(jobs.size());
    std::mutex mu;
    std::condition_variable cv;
    size_t next = 0, consumed = 0;
    bool stop = false;
    const size_t max_ahead = 4 * static_cast<size_t>(threads);  // bounds the clips held in memory
    auto worker = [&]() {
        while (true) {
            size_t i;
            {
                std::unique_lock<std::mutex> lock(mu);
                cv.wait(lock, [&] { return stop || next >= jobs.size() || next < consumed + max_ahead; });
                if (stop || next >= jobs.size()) return;
                i = next++;
            }
            Result r;
            try {
                for (const auto& m : jobs[i].load()) r.clips.push_back(process_clip(m, options));
            } catch (const std::exception& e) {
                r.error = e.what();
            }
            jobs[i].load = nullptr;  // frees what the job captured (e.g. a collection's clip)
            {
                std::lock_guard<std::mutex> lock(mu);
                results[i] = std::move(r);
                results[i].ready = true;
            }
            cv.notify_all();
        }
    };
    std::vector<std::thread> pool;
    auto join_all = [&]() {
        {
            std::lock_guard<std::mutex> lock(mu);
            stop = true;
        }
        cv.notify_all();
        for (auto& t : pool) t.join();
        pool.clear();
        at::set_num_threads(saved_threads);
    };
    for (int t = 0; t < threads; ++t) pool.emplace_back(worker);
    try {
        ProgressBar bar("prepare " + source.source, static_cast<long long>(jobs.size()), "clips", progress);
        for (size_t i = 0; i < jobs.size(); ++i) {
            Result r;
            {
                std::unique_lock<std::mutex> lock(mu);
                cv.wait(lock, [&] { return results[i].ready; });
                r = std::move(results[i]);
                consumed = i + 1;
            }
            cv.notify_all();
            if (!r.error.empty()) builder.skip(jobs[i].name, r.error);
            for (auto& c : r.clips) builder.add(std::move(c));
            bar.tick();
        }
    } catch (...) {
        join_all();
        throw;
    }
    join_all();
    TrainingData data = builder.finish();
    save_training_data(out_path, data);
    PrepareSummary s = builder.summary();
    s.elapsed_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return s;
}

// ---------------- readers ----------------

Motion load_smpl_npz(const std::string& path, UpAxis up) {
    NpzFile f = read_npz(path);
    if (f.contains("format")) {  // a vMDM motion file: already Y up, SMPL order
        auto clips = load_motions_npz(path);
        if (clips.size() != 1) throw NpzError(path, "", "holds " + std::to_string(clips.size()) + " clips; expected one");
        Motion m = clips[0];
        if (m.source.empty()) m.source = path;
        return m;
    }
    if (!f.contains("poses"))
        throw NpzError(path, "poses", "no 'poses' entry (not a motion: an AMASS shape.npz holds only betas)");
    const NpyArray& pa = f.at("poses");
    int64_t F = pa.ndim() >= 1 ? pa.shape[0] : 0;
    int64_t K = pa.ndim() == 2 ? pa.shape[1] : (pa.ndim() == 3 && pa.shape[2] == 3 ? pa.shape[1] * 3 : -1);
    if (K < 66 || K % 3 != 0)
        throw NpzError(path, "poses", "expected (F, 156 | 72 | 66 | 165) or (F, J, 3) with J >= 22 axis-angle values, got " + pa.shape_string());
    double fps = 0;
    for (const char* key : {"mocap_framerate", "mocap_frame_rate", "fps"})
        if (f.contains(key)) {
            fps = f.at(key).scalar_value();
            break;
        }
    if (!(fps > 0)) throw NpzError(path, "mocap_framerate", "no frame rate (expected mocap_framerate, mocap_frame_rate or fps)");
    std::vector<double> raw = pa.to_doubles();
    std::vector<double> trans(F * 3, 0.0);
    if (f.contains("trans")) {
        const NpyArray& ta = f.at("trans");
        if (ta.shape != std::vector<int64_t>{F, 3}) throw NpzError(path, "trans", "expected (F, 3) with F = " + std::to_string(F) + ", got " + ta.shape_string());
        trans = ta.to_doubles();
    }
    Motion m;
    m.num_frames = static_cast<int>(F);
    m.num_joints = 24;
    m.fps = fps;
    m.source = path;
    m.poses.assign(static_cast<size_t>(F) * 24 * 3, 0.0);
    const int keep = K == 72 ? 24 : 22;  // only SMPL's own layout has its two hand joints
    for (int64_t t = 0; t < F; ++t)
        for (int j = 0; j < keep; ++j)
            for (int k = 0; k < 3; ++k) m.poses[(t * 24 + j) * 3 + k] = raw[t * K + j * 3 + k];
    // the pelvis position: AMASS's trans moves the body whose pelvis rests at rest_pelvis
    const auto& rest = Skeleton::smpl24().rest_joints[0];
    m.trans.resize(F * 3);
    for (int64_t t = 0; t < F; ++t)
        for (int k = 0; k < 3; ++k) m.trans[t * 3 + k] = trans[t * 3 + k] + rest[k];
    if (up != UpAxis::Y) {
        // Z up -> Y up: C = Rx(-90 deg), (x, y, z) -> (x, z, -y), on the root rotation and the pelvis position
        auto opts = at::TensorOptions().dtype(at::kDouble);
        auto root = at::from_blob(m.poses.data(), {F, 24, 3}, opts).select(1, 0);
        auto C = at::tensor(std::vector<double>{1, 0, 0, 0, 0, 1, 0, -1, 0}, opts).view({3, 3});
        auto rotated = matrix_to_axis_angle(at::matmul(C, axis_angle_to_matrix(root)));
        root.copy_(rotated);
        for (int64_t t = 0; t < F; ++t) {
            double y = m.trans[t * 3 + 1], z = m.trans[t * 3 + 2];
            m.trans[t * 3 + 1] = z;
            m.trans[t * 3 + 2] = -y;
        }
    }
    check_motion(m);
    return m;
}

Motion load_humanml3d_joints(const std::string& path, double fps) {
    NpyArray a = read_npy(path);
    if (!((a.ndim() == 3 && a.shape[1] == 22 && a.shape[2] == 3) || (a.ndim() == 2 && a.shape[1] == 66)))
        throw NpzError(path, "", "expected HumanML3D joints (F, 22, 3) or (F, 66), got " + a.shape_string());
    Motion m;
    m.num_frames = static_cast<int>(a.shape[0]);
    m.num_joints = 22;
    m.fps = fps;
    m.source = path;
    try {
        m.positions = a.to_doubles();
    } catch (const std::exception& e) {
        throw NpzError(path, "", e.what());
    }
    try {
        check_motion(m);
    } catch (const std::invalid_argument& e) {
        throw NpzError(path, "", e.what());
    }
    return m;
}

std::vector<std::string> read_name_list(const std::string& path) {
    std::ifstream in(path);
    if (!in) throw std::runtime_error("cannot open " + path);
    std::vector<std::string> out;
    std::string line;
    while (std::getline(in, line)) out.push_back(trim(line));
    // a file that ends with a newline has no extra empty name
    while (!out.empty() && out.back().empty()) out.pop_back();
    return out;
}

std::map<std::string, std::map<std::string, FrameCut>> read_100style_frame_cuts(const std::string& csv_path) {
    std::ifstream in(csv_path);
    if (!in) throw std::runtime_error("cannot open " + csv_path);
    std::string line;
    if (!std::getline(in, line)) throw std::runtime_error(csv_path + ": empty file (expected a STYLE_NAME,..._START,..._STOP header)");
    auto header = split_csv_line(line);
    if (header.empty() || (lower(header[0]) != "style_name" && lower(header[0]) != "\xef\xbb\xbfstyle_name"))
        throw std::runtime_error(csv_path + ":1: expected the first column STYLE_NAME, got '" + (header.empty() ? "" : header[0]) + "'");
    // content -> (start column, stop column)
    std::map<std::string, std::pair<int, int>> columns;
    for (size_t c = 1; c < header.size(); ++c) {
        const std::string& h = header[c];
        auto us = h.find_last_of('_');
        if (us == std::string::npos) continue;
        std::string content = h.substr(0, us), what = lower(h.substr(us + 1));
        auto& col = columns.emplace(content, std::make_pair(-1, -1)).first->second;
        if (what == "start") col.first = static_cast<int>(c);
        if (what == "stop") col.second = static_cast<int>(c);
    }
    std::map<std::string, std::map<std::string, FrameCut>> out;
    int line_no = 1;
    while (std::getline(in, line)) {
        ++line_no;
        auto cells = split_csv_line(trim(line));
        if (cells.empty() || cells[0].empty()) continue;
        auto& row = out[cells[0]];
        for (const auto& [content, col] : columns) {
            if (col.first < 0 || col.second < 0) continue;
            auto cell = [&](int i) { return i < static_cast<int>(cells.size()) ? cells[i] : std::string(); };
            std::string a = cell(col.first), b = cell(col.second);
            if (a.empty() || b.empty() || lower(a) == "n/a" || lower(b) == "n/a" || lower(a) == "nan" || lower(b) == "nan") continue;
            try {
                size_t pa = 0, pb = 0;
                double sa = std::stod(a, &pa), sb = std::stod(b, &pb);
                if (pa != a.size() || pb != b.size()) throw std::invalid_argument("trailing text");
                row[content] = {static_cast<int>(std::lround(sa)), static_cast<int>(std::lround(sb))};
            } catch (const std::exception&) {
                throw std::runtime_error(csv_path + ":" + std::to_string(line_no) + ": expected frame numbers for " + content +
                                         "_START/_STOP, got '" + a + "', '" + b + "'");
            }
        }
    }
    return out;
}

std::map<std::string, std::map<std::string, std::string>> read_labels_file(const std::string& path) {
    std::ifstream in(path);
    if (!in) throw std::invalid_argument("--labels: cannot open " + path);
    nlohmann::json j;
    try {
        in >> j;
    } catch (const std::exception& e) {
        throw std::invalid_argument("--labels " + path + ": not valid JSON: " + e.what());
    }
    if (!j.is_object()) throw std::invalid_argument("--labels " + path + ": expected an object {\"<clip stem>\": {\"field\": \"value\"}}");
    std::map<std::string, std::map<std::string, std::string>> out;
    for (auto it = j.begin(); it != j.end(); ++it) {
        auto& row = out[it.key()];
        if (it->is_string()) row["action"] = it->get<std::string>();
        else if (it->is_object())
            for (auto f = it->begin(); f != it->end(); ++f) row[f.key()] = f->is_string() ? f->get<std::string>() : f->dump();
        else
            throw std::invalid_argument("--labels " + path + ": entry '" + it.key() + "' must be a string or an object");
    }
    return out;
}

}  // namespace vmdm
