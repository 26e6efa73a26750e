// vmdm sample: generate motions from a checkpoint. See vmdm/diffusion/sampler.h.
#include <array>
#include <chrono>
#include <cmath>
#include <fstream>
#include <limits>
#include <sstream>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>

#include "commands.h"
#include "vmdm/data/motion_io.h"
#include "vmdm/data/retarget.h"
#include "vmdm/data/samples_file.h"
#include "vmdm/diffusion/control.h"
#include "vmdm/diffusion/sampler.h"
#include "vmdm/io/bvh.h"
#include "vmdm/io/npz.h"
#include "vmdm/progress.h"
#include "vmdm/runtime.h"

namespace fs = std::filesystem;

namespace vmdm::cli {

namespace {
struct SampleArgs {
    std::string model, out, precision = "fp32", device = "cpu";
    std::vector<std::string> labels;
    SampleConfig config;
    bool no_progress = false;
    // control (vmdm/diffusion/control.h)
    std::string schedule, keyframes, key_frames, path, keep_joints, source;
    int64_t overlap = 16;
    bool no_foot_lock = false;
    int64_t resample = 1;
    double smooth = -1;  // < 0: the model's own sigma (meta.smooth_sigma)
    bool no_root_follow = false;
    bool predicted_contacts = false;
};

// The model file, loaded. Inside `vmdm serve` the last one stays in memory and is used again while
// its file is unchanged (same inode, size and modification time).
std::shared_ptr<MotionModel> load_model_file(const std::string& path, const at::Device& device) {
    if (!serving()) return MotionModel::load(path, device);
    static std::string cached_key;
    static std::shared_ptr<MotionModel> cached;
    const std::string version = serve_protocol::file_identity(path);
    const std::string key = version.empty() ? std::string() : fs::absolute(path).string() + "|" + version + "|" + device.str();
    if (key.empty() || key != cached_key) {
        cached.reset();  // one model in memory at a time
        cached_key.clear();
        cached = MotionModel::load(path, device);
        cached_key = key;
    }
    return cached;
}

// A motion for keyframes or partial edits: a vMDM motion file, the first motion of a `vmdm sample`
// .npz, or a .bvh (retargeted to SMPL with the preset that fits its joint names: detect_preset).
Motion load_control_motion(const std::string& path, const char* what) {
    try {
        if (fs::path(path).extension() == ".bvh") {
            SourceMotion src = read_bvh(path);
            return retarget_to_smpl(src, detect_preset(src.skeleton.names, path));
        }
        const NpzFile f = read_npz(path);
        if (is_samples_file(f)) {
            Motion m = first_sample_motion(f);  // every shape checked before anything is sliced
            check_motion(m);
            return m;
        }
        return load_motion_npz(path);
    } catch (const std::exception& e) {
        throw std::invalid_argument(std::string(what) + " '" + path + "': " + e.what());
    }
}

// Root path: .npy (F, 2) x, z per frame (NaN rows free), or text lines "frame x z" / "x z"
// (comma or space separated; # comments).
at::Tensor load_path(const std::string& path) {
    if (fs::path(path).extension() == ".npy") {
        NpyArray a = read_npy(path);
        if (a.ndim() != 2 || a.shape[1] != 2) throw std::invalid_argument("--path '" + path + "': expected an array (frames, 2) of x, z");
        return at::tensor(a.to_doubles(), at::kDouble).view({a.shape[0], 2});
    }
    std::ifstream in(path);
    if (!in) throw std::invalid_argument("--path '" + path + "': cannot open it");
    std::vector<std::array<double, 3>> rows;
    std::string line;
    int lineno = 0;
    bool with_frames = false;
    while (std::getline(in, line)) {
        ++lineno;
        line = line.substr(0, line.find('#'));
        for (char& c : line)
            if (c == ',' || c == ';' || c == '\t') c = ' ';
        std::istringstream ls(line);
        std::vector<double> v;
        double x;
        while (ls >> x) v.push_back(x);
        if (!ls.eof()) throw std::invalid_argument("--path '" + path + "' line " + std::to_string(lineno) + ": not numbers");
        if (v.empty()) continue;
        if (v.size() != 2 && v.size() != 3)
            throw std::invalid_argument("--path '" + path + "' line " + std::to_string(lineno) + ": expected 'x z' or 'frame x z'");
        if (rows.empty()) with_frames = v.size() == 3;
        if ((v.size() == 3) != with_frames)
            throw std::invalid_argument("--path '" + path + "' line " + std::to_string(lineno) + ": mixes 'x z' and 'frame x z' rows");
        rows.push_back(with_frames ? std::array<double, 3>{v[0], v[1], v[2]} : std::array<double, 3>{double(rows.size()), v[0], v[1]});
    }
    if (rows.empty()) throw std::invalid_argument("--path '" + path + "': no points");
    int64_t frames = 0;
    for (const auto& r : rows) {
        if (r[0] < 0 || r[0] != std::floor(r[0])) throw std::invalid_argument("--path '" + path + "': frame numbers must be whole and >= 0");
        frames = std::max<int64_t>(frames, static_cast<int64_t>(r[0]) + 1);
    }
    auto out = at::full({frames, 2}, std::numeric_limits<double>::quiet_NaN(), at::kDouble);
    for (const auto& r : rows) {
        out[static_cast<int64_t>(r[0])][0] = r[1];
        out[static_cast<int64_t>(r[0])][1] = r[2];
    }
    return out;
}

std::vector<int64_t> parse_frames(const std::string& text) {
    std::vector<int64_t> out;
    std::stringstream in(text);
    std::string part;
    while (std::getline(in, part, ',')) {
        try {
            size_t used = 0;
            out.push_back(std::stoll(part, &used));
            if (used != part.size()) throw std::invalid_argument("");
        } catch (const std::exception&) {
            throw std::invalid_argument("--key-frames '" + text + "': expected frame numbers like 0,45,90");
        }
        const int64_t f = out.back();
        if (f < 0 || (out.size() > 1 && f <= out[out.size() - 2]))
            throw std::invalid_argument("--key-frames '" + text + "': frame numbers must be >= 0 and strictly increasing (" +
                                        (f < 0 ? std::to_string(f) + " is negative"
                                               : std::to_string(f) + " follows " + std::to_string(out[out.size() - 2])) + ")");
    }
    if (out.empty()) throw std::invalid_argument("--key-frames '" + text + "': expected frame numbers like 0,45,90");
    return out;
}

// The samples as one .npz (the keys: vmdm/data/samples_file.h, which reads them back).
void write_samples_npz(const std::string& path, const std::vector<Motion>& motions, const nlohmann::json& settings,
                       const std::string& skeleton) {
    const int64_t N = motions.size(), F = motions[0].num_frames, J = motions[0].num_joints;
    std::vector<double> poses, trans, positions;
    for (const auto& m : motions) {
        poses.insert(poses.end(), m.poses.begin(), m.poses.end());
        trans.insert(trans.end(), m.trans.begin(), m.trans.end());
        positions.insert(positions.end(), m.positions.begin(), m.positions.end());
    }
    NpzFile f(path);
    f.set("format", NpyArray::scalar_string("vmdm.samples"));
    f.set("poses", NpyArray::convert(DType::Float32, {N, F, J, 3}, poses));
    f.set("trans", NpyArray::convert(DType::Float32, {N, F, 3}, trans));
    f.set("positions", NpyArray::convert(DType::Float32, {N, F, J, 3}, positions));
    f.set("fps", NpyArray::scalar(motions[0].fps));
    f.set("skeleton", NpyArray::scalar_string(skeleton));
    f.set("labels", NpyArray::scalar_string(nlohmann::json(motions[0].labels).dump()));
    f.set("settings", NpyArray::scalar_string(settings.dump()));
    write_npz(path, f);
}
}  // namespace

void add_sample_command(CLI::App& app) {
    auto a = std::make_shared<SampleArgs>();
    CLI::App* cmd = app.add_subcommand("sample", "Generate motions with a trained model (DDPM or DDIM, guidance, smoothing).");
    cmd->footer(
        "Output: FILE.npz (all motions: poses, trans, positions, fps, labels, settings) or FILE.bvh\n"
        "(SMPL skeleton; with --num > 1, FILE_000.bvh, FILE_001.bvh, ...).\n"
        "Example: vmdm sample --model runs/jp_v/checkpoint.pt --out walk.bvh --label content=walk --label style=tired");
    cmd->add_option("--model", a->model, "checkpoint (.pt)")->required()->check(CLI::ExistingFile);
    cmd->add_option("--out", a->out, "output .npz or .bvh")->required();
    cmd->add_option("--num", a->config.num, "number of motions")->capture_default_str()->check(number_in(1));
    cmd->add_option("--sampler", a->config.sampler, "ddpm (1000 steps) or ddim")->capture_default_str();
    cmd->add_option("--steps", a->config.steps, "DDIM steps")->capture_default_str()->check(number_in(1));
    cmd->add_option("--eta", a->config.eta, "DDIM eta (0 deterministic, 1 = DDPM-like)")->capture_default_str()->check(number_in(0));
    cmd->add_option("--label", a->labels, "label as field=value (repeatable), e.g. --label content=walk");
    cmd->add_option("--guidance", a->config.guidance, "classifier-free guidance scale (1 = conditional only)")->capture_default_str()->check(number_in(-1e6, 1e6));
    cmd->add_option("--seed", a->config.seed, "random seed: motion i draws the noise of (seed, first row + i); seeds share no motions")->capture_default_str();
    cmd->add_option("--first-row", a->config.first_row, "row of the first motion: --num 1 --first-row I remakes motion I of a batch alone")
        ->capture_default_str();
    cmd->add_option("--smooth", a->smooth, "Gaussian filter sigma in frames (0 = off; default: the model's own, `vmdm info` shows it)")
        ->check(number_in(0, 1e4));
    cmd->add_option("--frames", a->config.frames,
                    "frames per motion (default: the model's window; longer motions are made window by window)")->check(number_in(1));
    cmd->add_option("--schedule", a->schedule, "labels along the motion: FRAME:field=value[;field=value],... (see below)");
    cmd->add_option("--overlap", a->overlap, "frames each window continues from the previous one")->capture_default_str()->check(number_in(0));
    cmd->add_flag("--no-foot-lock", a->no_foot_lock,
                  "leave sliding feet as sampled (default: feet in contact pinned by foot-contact IK; not with --keyframes or --keep-joints)");
    cmd->add_flag("--no-root-follow", a->no_root_follow,
                  "with foot locking: lock the legs alone (default: first move the root so planted feet stay put; not on paths)");
    cmd->add_flag("--predicted-contacts", a->predicted_contacts,
                  "with foot locking and a model with contact channels: lock on the contacts it predicted (default: found from the toes' height and speed)");
    cmd->add_option("--resample", a->resample, "with control: each sampler step taken this many times (RePaint), so known values reach the rest")
        ->capture_default_str()->check(number_in(1));
    cmd->add_option("--keyframes", a->keyframes, "motion whose poses at --key-frames are kept (.npz motion or samples, .bvh)");
    cmd->add_option("--key-frames", a->key_frames, "frames of --keyframes that are keys, e.g. 0,45,90 (default: its first and last)");
    cmd->add_option("--path", a->path, "root path on the floor: .npy (F, 2) x,z per frame, or text lines 'frame x z'");
    cmd->add_option("--keep-joints", a->keep_joints, "joints kept from --source: names or groups (legs, upper_body, arms, spine, head)");
    cmd->add_option("--source", a->source, "motion the kept joints come from (.npz motion or samples, .bvh)");
    cmd->footer(
        "Long motions and control (one mechanism: sampling with known values):\n"
        "  --frames N beyond the model's window is generated in overlapping windows; each continues\n"
        "  from the last --overlap frames of the one before.\n"
        "  --schedule \"0:content=walk,120:content=run,210:content=kick\" changes labels along the way\n"
        "  (frame numbers at the model's fps; fields joined by ';', e.g. 0:content=walk;style=tired).\n"
        "  --keyframes FILE --key-frames 0,60,120: the motion passes through FILE's poses at those frames.\n"
        "  --path FILE: the pelvis follows the floor points (x, z) given per frame (others are free).\n"
        "  --keep-joints legs --source WALK.npz: keeps those joints (pelvis: with the root trajectory) and\n"
        "  regenerates the rest with the given labels.\n"
        "Example: vmdm sample --model models/default.pt --out long.bvh --frames 900 \\\n"
        "           --schedule \"0:content=walk,300:content=run\"");
    cmd->add_option("--ik-refine", a->config.ik_refine_iterations, "jp models: gradient IK steps after the closed form");
    cmd->add_option("--precision", a->precision,
                    "fp32, or bf16: the network's matrix products in bfloat16 (fp32 accumulation), ~2x faster on CPUs "
                    "with AVX-512-BF16 or AMX")
        ->check(CLI::IsMember({"fp32", "bf16"}))
        ->capture_default_str();
    cmd->add_option("--device", a->device, "cpu or cuda[:N] (where LibTorch has CUDA)")->capture_default_str();
    cmd->add_flag("--no-progress", a->no_progress, "no progress bar");
    cmd->callback([a] {
        configure_runtime();
        for (const auto& l : a->labels) {
            auto eq = l.find('=');
            if (eq == std::string::npos || eq == 0)
                throw std::invalid_argument("--label '" + l + "': expected field=value, e.g. content=walk");
            a->config.labels[l.substr(0, eq)] = l.substr(eq + 1);
        }
        const auto ext = fs::path(a->out).extension().string();
        if (ext != ".npz" && ext != ".bvh") throw std::invalid_argument("--out must end in .npz or .bvh, got '" + a->out + "'");
        const at::Device device = parse_device(a->device);
        auto model = load_model_file(a->model, device);
        auto t0 = std::chrono::steady_clock::now();
        std::unique_ptr<ProgressBar> bar;
        SampleProgress progress;
        if (!a->no_progress)
            progress = [&](int64_t done, int64_t total) {
                if (!bar) bar = std::make_unique<ProgressBar>("sample", total, "steps");
                bar->tick(done - bar->done());
            };
        a->config.precision = precision_from_name(a->precision);
        a->config.foot_lock = !a->no_foot_lock;
        if (a->smooth >= 0) a->config.smooth_sigma = a->smooth;
        a->config.root_follow = !a->no_root_follow;
        a->config.predicted_contacts = a->predicted_contacts;
        if (a->keep_joints.empty() != a->source.empty()) throw std::invalid_argument("--keep-joints and --source go together");
        if (!a->key_frames.empty() && a->keyframes.empty()) throw std::invalid_argument("--key-frames needs --keyframes FILE");
        const bool controlled = !a->schedule.empty() || !a->keyframes.empty() || !a->path.empty() || !a->keep_joints.empty() ||
                                a->config.frames > model->meta.window;
        if (controlled && a->predicted_contacts)
            throw std::invalid_argument("--predicted-contacts: only for motions of one window (--frames up to " + std::to_string(model->meta.window) +
                                        ") without --schedule, --keyframes, --path or --keep-joints; those lock on contacts found from the toes");
        SampleResult result;
        std::vector<int64_t> window_starts;
        if (controlled) {
            ControlConfig cc;
            cc.sample = a->config;
            cc.frames = a->config.frames;
            cc.overlap = a->overlap;
            cc.foot_lock = !a->no_foot_lock;
            cc.sample.inpaint_resample = a->resample;
            if (!a->schedule.empty()) {
                try {
                    cc.schedule = parse_label_schedule(a->schedule, a->config.frames);
                } catch (const std::invalid_argument& e) {
                    throw std::invalid_argument(std::string("--schedule: ") + e.what());
                }
            }
            if (!a->keyframes.empty()) {
                Motion keys = load_control_motion(a->keyframes, "--keyframes");
                // default: the first and last frame (one key when the motion has one frame)
                if (!a->key_frames.empty()) cc.key_frames = parse_frames(a->key_frames);
                else if (keys.num_frames > 1) cc.key_frames = {0, keys.num_frames - 1};
                else cc.key_frames = {0};
                auto poses = at::tensor(keys.poses, at::kDouble).view({keys.num_frames, keys.num_joints, 3});
                auto trans = at::tensor(keys.trans, at::kDouble).view({keys.num_frames, 3});
                for (int64_t f : cc.key_frames)
                    if (f < 0 || f >= keys.num_frames)
                        throw std::invalid_argument("--key-frames: frame " + std::to_string(f) + " is outside " + a->keyframes + " (" +
                                                    std::to_string(keys.num_frames) + " frames)");
                auto idx = at::tensor(cc.key_frames, at::kLong);
                cc.key_poses = poses.index_select(0, idx);
                cc.key_trans = trans.index_select(0, idx);
            }
            if (!a->path.empty()) cc.path = load_path(a->path);
            if (!a->keep_joints.empty()) {
                cc.keep_joints = joints_from_names(a->keep_joints);
                cc.source = load_control_motion(a->source, "--source");
            }
            std::unique_ptr<ProgressBar> wbar;
            auto r = sample_controlled(*model, cc, [&](int64_t done, int64_t total) {
                if (a->no_progress) return;
                if (!wbar) wbar = std::make_unique<ProgressBar>("sample", total, "windows");
                wbar->tick(done - wbar->done());
            }, serve_cancel_flag());
            wbar.reset();
            result.motions = std::move(r.motions);
            window_starts = r.window_starts;
        } else {
            result = sample(*model, a->config, progress, serve_cancel_flag());
        }
        bar.reset();
        nlohmann::json settings = {{"model", a->model}, {"sampler", a->config.sampler}, {"steps", a->config.steps},
                                   {"eta", a->config.eta}, {"guidance", a->config.guidance}, {"seed", a->config.seed}, {"first_row", a->config.first_row},
                                   {"precision", a->precision}, {"smooth", a->config.smooth_sigma.value_or(model->meta.smooth_sigma)}, {"num", a->config.num},
                                   {"frames", result.motions[0].num_frames}, {"labels", a->config.labels},
                                   {"representation", representation_name(model->meta.representation)},
                                   {"objective", objective_name(model->meta.objective)}, {"ik_residual_m", result.ik_residual},
                                   {"schedule", a->schedule}, {"keyframes", a->keyframes}, {"key_frames", a->key_frames},
                                   {"path", a->path}, {"keep_joints", a->keep_joints}, {"source", a->source},
                                   {"overlap", a->overlap}, {"foot_lock", !a->no_foot_lock}, {"root_follow", !a->no_root_follow}, {"window_starts", window_starts},
                                   {"command", command_line()}};
        std::vector<std::string> written;
        if (ext == ".npz") {
            write_samples_npz(a->out, result.motions, settings, model->meta.skeleton);
            written.push_back(a->out);
        } else {
            if (model->meta.skeleton != "smpl24") throw std::invalid_argument("BVH output needs an SMPL-24 model; use .npz");
            for (size_t i = 0; i < result.motions.size(); ++i) {
                std::string path = a->out;
                if (result.motions.size() > 1) {
                    char suffix[16];
                    std::snprintf(suffix, sizeof suffix, "_%03zu", i);
                    path = (fs::path(a->out).parent_path() / (fs::path(a->out).stem().string() + suffix + ".bvh")).string();
                }
                const auto& m = result.motions[i];
                write_bvh_smpl(path, m.poses, m.trans, m.fps);
                written.push_back(path);
            }
        }
        const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        std::cout << "generated " << result.motions.size() << " motion(s) of " << result.motions[0].num_frames << " frames in "
                  << el << " s";
        if (model->meta.representation == Representation::JP) std::cout << " (IK residual " << result.ik_residual * 1000 << " mm)";
        std::cout << "\n";
        for (const auto& w : written) std::cout << "wrote " << w << "\n";
    });
}

}  // namespace vmdm::cli
