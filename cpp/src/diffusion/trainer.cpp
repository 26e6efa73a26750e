#include "vmdm/diffusion/trainer.h"

#include "vmdm/io/atomic_file.h"

#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>
#include <type_traits>

#include "vmdm/diffusion/adam_step.h"
#include "vmdm/diffusion/distributed.h"
#include "vmdm/diffusion/dropout.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/io/npz.h"
#include "vmdm/process.h"
#include "vmdm/runtime.h"

#ifndef VMDM_SOURCE_DIR_STR
#define VMDM_SOURCE_DIR_STR "."
#endif

namespace fs = std::filesystem;

namespace vmdm {

nlohmann::json TrainConfig::to_json() const {
    return {{"data", data}, {"out_dir", out_dir}, {"representation", representation}, {"objective", objective},
            {"weighting", weighting}, {"preset", preset}, {"latent", latent}, {"layers", layers}, {"ffn", ffn},
            {"heads", heads}, {"dropout", dropout}, {"steps", steps}, {"batch", batch}, {"lr", lr}, {"lr_final", lr_final},
            {"lr_decay_from", lr_decay_from}, {"warmup", warmup}, {"heldout_every", heldout_every}, {"seed", seed},
            {"checkpoint_every", checkpoint_every}, {"geo_loss", geo_loss}, {"lambda_pos", lambda_pos},
            {"lambda_vel", lambda_vel}, {"lambda_foot", lambda_foot}, {"cond_dropout", cond_dropout},
            {"field_dropout", field_dropout}, {"label_fields", label_fields}, {"max_windows", max_windows}, {"device", device}, {"precision", precision},
            {"ema_decay", ema_decay}, {"ema_also", ema_also}, {"mirror", mirror},
            {"contact_channels", contact_channels}, {"init", init}};
}

namespace {
// Fixed windows with a fixed timestep and noise each (TrainConfig::heldout_every), on the device.
struct LossProbe {
    at::Tensor x0, positions, contacts, labels, t, eps;
};

LossProbe make_loss_probe(MotionModel& model, const at::Tensor& features, const at::Tensor& positions, const at::Tensor& contacts,
                          const at::Tensor& labels, const at::Tensor& rows, int64_t T, uint64_t seed, at::Device device) {
    LossProbe p;
    if (rows.size(0) == 0) return p;
    auto gen = at::detail::createCPUGenerator(seed);
    const int64_t n = std::min<int64_t>(512, rows.size(0));
    auto idx = rows.index_select(0, at::randperm(rows.size(0), gen, at::kLong).narrow(0, 0, n));
    p.x0 = model.normalize(features.index_select(0, idx)).to(device);
    p.positions = positions.index_select(0, idx).to(device);
    p.contacts = contacts.index_select(0, idx).to(device);
    if (labels.defined()) p.labels = labels.index_select(0, idx).to(device);
    p.t = at::randint(0, T, {n}, gen, at::kLong).to(device);
    p.eps = at::randn(p.x0.sizes(), gen, p.x0.options().device(at::kCPU)).to(device);
    return p;
}

// The probe's mean loss terms, in chunks of 64 windows, without dropout and without gradients.
std::map<std::string, double> probe_loss(MotionModel& model, const LossProbe& p, const TrainConfig& config) {
    std::map<std::string, double> sum;
    if (!p.x0.defined()) return sum;
    at::NoGradGuard no_grad;
    model.net->train(false);
    const int64_t n = p.x0.size(0);
    for (int64_t i = 0; i < n; i += 64) {
        const int64_t k = std::min<int64_t>(64, n - i);
        auto terms = diffusion_loss(model, p.x0.narrow(0, i, k), p.positions.narrow(0, i, k), p.contacts.narrow(0, i, k),
                                    p.labels.defined() ? p.labels.narrow(0, i, k) : at::Tensor(), p.t.narrow(0, i, k),
                                    p.eps.narrow(0, i, k), config);
        for (const auto& [name, v] : terms) sum[name] += v.item<double>() * static_cast<double>(k);
    }
    model.net->train(true);
    for (auto& [name, v] : sum) v /= static_cast<double>(n);
    return sum;
}
}  // namespace

double learning_rate_at(const TrainConfig& config, int64_t step) {
    double lr = config.lr;
    if (config.lr_final >= 0) {
        const int64_t from = std::max<int64_t>(1, config.lr_decay_from);
        if (step > from && config.steps > from)
            lr += std::min(1.0, static_cast<double>(step - from) / static_cast<double>(config.steps - from)) * (config.lr_final - config.lr);
    }
    if (config.warmup > 0 && step < config.warmup) lr *= static_cast<double>(std::max<int64_t>(step, 1)) / static_cast<double>(config.warmup);
    return lr;
}

EncodedData encode_training_data(const TrainingData& data, Representation rep, const std::vector<std::string>& fields_in) {
    EncodedData out;
    const int64_t N = data.num_windows, W = data.window, J = data.num_joints;
    if (N < 1) throw std::invalid_argument("training data has no windows (prepare it from longer clips, or a smaller --window)");
    out.skeleton = Skeleton::name_for_joint_count(static_cast<int>(J));
    const auto& skel = Skeleton::by_name(out.skeleton);
    auto fl = at::TensorOptions().dtype(at::kFloat);
    out.positions = at::from_blob(const_cast<float*>(data.positions.data()), {N, W, J, 3}, fl).clone();
    if (rep == Representation::JP) {
        out.features = out.positions.flatten(-2);
    } else {
        if (!data.rotations)
            throw std::invalid_argument("representation " + representation_name(rep) +
                                        " needs joint rotations, but this data has positions only (e.g. HumanML3D): use --rep jp");
        auto poses = at::from_blob(const_cast<float*>(data.poses.data()), {N, W, J, 3}, fl);
        auto trans = at::from_blob(const_cast<float*>(data.trans.data()), {N, W, 3}, fl);
        // In chunks of windows: encode() works on (n, W, J, 3, 3) temporaries, which for all the merged
        // data at once (16,574 windows) took several GB.
        constexpr int64_t kChunk = 512;
        for (int64_t i = 0; i < N; i += kChunk) {
            const int64_t n = std::min(kChunk, N - i);
            auto part = encode(rep, poses.narrow(0, i, n), trans.narrow(0, i, n), skel);
            if (!out.features.defined()) out.features = at::empty({N, part.size(1), part.size(2)}, part.options());
            out.features.narrow(0, i, n).copy_(part);
        }
    }
    out.contacts = at::from_blob(const_cast<uint8_t*>(data.contacts.data()), {N, W, 4}, at::kByte).to(at::kFloat);
    out.split = at::from_blob(const_cast<uint8_t*>(data.split.data()), {N}, at::kByte).clone();
    std::vector<std::string> fields = fields_in;
    if (fields.empty())
        for (const auto& [f, ids] : data.labels) fields.push_back(f);
    if (fields.size() == 1 && fields[0] == "none") fields.clear();
    std::vector<at::Tensor> cols;
    for (const auto& f : fields) {
        auto it = data.labels.find(f);
        if (it == data.labels.end()) {
            std::string have;
            for (const auto& [g, ids] : data.labels) have += (have.empty() ? "" : ", ") + g;
            throw std::invalid_argument("label field '" + f + "' is not in the data; it has: " + (have.empty() ? "none" : have));
        }
        // "none" (a clip or source without this field, e.g. CMU) is not a class: it trains the
        // field's "no label" embedding (-1), the one guidance and partial labels use
        const auto& vocab = data.vocab.at(f);
        std::vector<std::string> classes;
        std::vector<int64_t> remap(vocab.size(), -1);
        for (size_t k = 0; k < vocab.size(); ++k) {
            if (vocab[k] == "none") continue;
            remap[k] = static_cast<int64_t>(classes.size());
            classes.push_back(vocab[k]);
        }
        std::vector<int64_t> ids;
        ids.reserve(it->second.size());
        for (int32_t id : it->second) {
            if (id < 0 || id >= static_cast<int32_t>(vocab.size()))
                throw std::invalid_argument("label_" + f + " has id " + std::to_string(id) + " outside vocab_" + f);
            ids.push_back(remap[id]);
        }
        cols.push_back(at::tensor(ids, at::kLong));
        out.label_fields.push_back(f);
        out.vocabularies.push_back(classes);
    }
    if (!cols.empty()) out.labels = at::stack(cols, 1);
    return out;
}

at::Tensor drop_labels(const at::Tensor& labels, double all, double each) {
    if (!labels.defined() || labels.numel() == 0) return labels;
    const int64_t B = labels.size(0), K = labels.size(1);
    auto drop_all = (at::rand({B}) < all).unsqueeze(1);
    auto drop_field = at::rand({B, K}) < each;
    auto drop = at::logical_or(drop_all, drop_field).to(labels.device());
    return at::where(drop, at::full_like(labels, -1), labels);
}

std::pair<at::Tensor, at::Tensor> feature_statistics(const at::Tensor& features, const at::Tensor& split) {
    auto train_idx = (split == 0).nonzero().flatten();
    const int64_t N = train_idx.size(0);
    if (N == 0) throw std::invalid_argument("no training windows (every window is in the test split)");
    // Two passes in float64 over chunks of windows (mean, then the mean squared deviation): a float64
    // copy of all the merged data was 1.7 GB, and its deviations as much again.
    constexpr int64_t kChunk = 1024;
    auto chunk = [&](int64_t i) {
        return features.index_select(0, train_idx.narrow(0, i, std::min(kChunk, N - i))).flatten(0, 1).to(at::kDouble);
    };
    const double rows = static_cast<double>(N * features.size(1));
    auto mean = at::zeros({features.size(2)}, features.options().dtype(at::kDouble));
    for (int64_t i = 0; i < N; i += kChunk) mean += chunk(i).sum(0);
    mean /= rows;
    auto var = at::zeros_like(mean);
    for (int64_t i = 0; i < N; i += kChunk) var += (chunk(i) - mean).square().sum(0);
    auto std = (var / rows).sqrt();
    // A relative floor: a near-constant feature (numerical noise around a fixed value) is scaled
    // like a feature of 1% of the mean spread, not blown up to unit variance; an all-constant data
    // set falls back to 1. (The mean, not the median: many constant dims must not pull it to 0.)
    const double typical = std.mean().item<double>();
    const double floor = typical > 0 ? 1e-2 * typical : 1.0;
    std = at::where(std < floor, at::full_like(std, floor), std);
    return {mean.to(at::kFloat), std.to(at::kFloat)};
}

namespace {
at::Tensor positions_from_features(Representation rep, const at::Tensor& f, const Skeleton& skel) {
    const int64_t J = skel.num_joints();
    if (rep == Representation::JP) return f.unflatten(-1, {J, 3});
    auto [R, trans] = features_to_rotations(rep, f, J, /*project_matrices=*/false);
    return forward_kinematics(R, trans, skel).positions;
}
}  // namespace

std::map<std::string, at::Tensor> diffusion_loss(MotionModel& model, const at::Tensor& x0, const at::Tensor& positions,
                                                 const at::Tensor& contacts, const at::Tensor& labels, const at::Tensor& t,
                                                 const at::Tensor& eps, const TrainConfig& config) {
    const auto& s = model.schedule;
    const auto objective = model.meta.objective;
    auto x_t = s.q_sample(x0, t, eps);
    auto out = model.net->forward(x_t, t, labels);
    auto per_sample = (out - s.target(objective, x0, eps, t)).square().mean({1, 2});
    auto weight = s.loss_weight(objective, model.meta.weighting, t, per_sample.options());
    std::map<std::string, at::Tensor> terms;
    terms["diffusion"] = (weight * per_sample).mean();
    auto total = terms["diffusion"];
    if (config.geo_loss) {
        auto x0_hat = model.denormalize(s.predict_x0(objective, out, x_t, t));
        x0_hat = x0_hat.narrow(-1, 0, x0_hat.size(-1) - model.meta.contact_channels);  // the representation's part
        auto p_hat = positions_from_features(model.meta.representation, x0_hat, model.meta.skeleton_ref());
        const int64_t W = p_hat.size(1);
        // With eps, x0_hat = (x_t - sqrt(1 - ab) eps_hat) / sqrt(ab): near t = T its error is the eps
        // error times ~2e4 and the geometric terms explode. Weighting each sample's terms by ab
        // bounds them by (1 - ab) times the eps error. v and x0 predict x0 stably: unweighted.
        at::Tensor geo_weight;
        if (objective == Objective::Eps) geo_weight = s.alpha_bar_at(t, per_sample).to(per_sample.dtype());
        auto geo_mean = [&](const at::Tensor& e) {  // (B, ...) -> scalar
            return geo_weight.defined() ? (geo_weight * e.flatten(1).mean(1)).mean() : e.mean();
        };
        terms["pos"] = geo_mean((p_hat - positions).square().sum(-1));
        auto v_hat = p_hat.narrow(1, 1, W - 1) - p_hat.narrow(1, 0, W - 1);
        auto v = positions.narrow(1, 1, W - 1) - positions.narrow(1, 0, W - 1);
        terms["vel"] = geo_mean((v_hat - v).square().sum(-1));
        auto feet = at::tensor({7, 8, 10, 11}, at::kLong).to(p_hat.device());
        auto foot_v = v_hat.index_select(2, feet) * contacts.narrow(1, 0, W - 1).unsqueeze(-1);
        terms["foot"] = geo_mean(foot_v.square().sum(-1));
        total = total + config.lambda_pos * terms["pos"] + config.lambda_vel * terms["vel"] + config.lambda_foot * terms["foot"];
    }
    terms["total"] = total;
    return terms;
}

namespace {
void draw_progress(int64_t step, int64_t total, double rate, const std::map<std::string, double>& losses) {
    const int width = 24;
    const double frac = total ? static_cast<double>(step) / total : 1;
    std::string bar(static_cast<size_t>(frac * width), '#');
    bar.resize(width, '.');
    const double eta = rate > 0 ? (total - step) / rate : 0;
    std::fprintf(stderr, "\rtrain [%s] %lld/%lld %.2f it/s ETA %02d:%02d", bar.c_str(), static_cast<long long>(step),
                 static_cast<long long>(total), rate, static_cast<int>(eta) / 60, static_cast<int>(eta) % 60);
    for (const auto& [k, v] : losses) std::fprintf(stderr, " %s %.4g", k.c_str(), v);
    std::fprintf(stderr, "   ");
    std::fflush(stderr);
}

// Adam's state of parameter p. LibTorch keys it by the parameter's TensorImpl: its address printed
// as a string up to 1.13, the address itself from 2.x.
template <class StateMap>
torch::optim::AdamParamState* adam_state_of(StateMap& state, const at::Tensor& p) {
    typename StateMap::iterator it;
    if constexpr (std::is_same_v<typename StateMap::key_type, std::string>) {
        std::ostringstream key;
        key << static_cast<const void*>(p.unsafeGetTensorImpl());
        it = state.find(key.str());
    } else {
        it = state.find(p.unsafeGetTensorImpl());
    }
    return it == state.end() ? nullptr : dynamic_cast<torch::optim::AdamParamState*>(it->second.get());
}

// The averages' update after LibTorch's own step: averages[a][i] = d_a averages[a][i] + (1 - d_a) params[i].
void update_averages(const std::vector<at::Tensor>& params, const std::vector<std::vector<at::Tensor>*>& averages,
                     const std::vector<double>& decays) {
    at::NoGradGuard no_grad;
    for (size_t a = 0; a < averages.size(); ++a)
        for (size_t i = 0; i < params.size(); ++i) (*averages[a])[i].mul_(decays[a]).add_(params[i].detach(), 1.0 - decays[a]);
}

// Adam's step and the averages (averages[a][i] follows params[i] with decays[a]) in one pass per
// parameter (adam_step.h), on the optimizer's own state so checkpoints and --resume are unchanged.
// Returns false, having changed nothing, where that cannot be done: a parameter without its
// gradient or state (the first step creates it), not CPU float32 contiguous, amsgrad or weight decay.
bool fused_adam_step(torch::optim::Adam& optimizer, const std::vector<at::Tensor>& params,
                     const std::vector<std::vector<at::Tensor>*>& averages, const std::vector<double>& decays) {
    struct Slot {
        at::Tensor param;
        torch::optim::AdamParamState* state;
        const torch::optim::AdamOptions* options;
    };
    std::vector<Slot> slots;
    auto usable = [](const at::Tensor& t) { return t.defined() && t.device().is_cpu() && t.scalar_type() == at::kFloat && t.is_contiguous(); };
    for (auto& group : optimizer.param_groups()) {
        const auto& o = static_cast<const torch::optim::AdamOptions&>(group.options());
        if (o.amsgrad() || o.weight_decay() != 0) return false;
        for (const auto& p : group.params()) {
            auto* st = adam_state_of(optimizer.state(), p);
            if (!st || !usable(p) || !usable(p.grad()) || !usable(st->exp_avg()) || !usable(st->exp_avg_sq())) return false;
            slots.push_back({p, st, &o});
        }
    }
    if (slots.size() != params.size()) return false;
    for (size_t i = 0; i < params.size(); ++i) {
        if (!slots[i].param.is_same(params[i])) return false;
        for (const auto* avg : averages)
            if (avg->size() != params.size() || !usable((*avg)[i])) return false;
    }
    for (size_t i = 0; i < slots.size(); ++i) {
        auto& [param, st, o] = slots[i];
        st->step(st->step() + 1);
        AdamStepSettings s;
        s.lr = o->lr();
        s.beta1 = std::get<0>(o->betas());
        s.beta2 = std::get<1>(o->betas());
        s.eps = o->eps();
        s.step = st->step();
        std::vector<at::Tensor*> mine;
        for (auto* avg : averages) mine.push_back(&(*avg)[i]);
        at::Tensor w = param.detach(), m = st->exp_avg(), v = st->exp_avg_sq();
        adam_step_with_averages(w, param.grad(), m, v, s, mine, decays);
    }
    return true;
}

// What the ranks of a --distributed job must share, each compared on its own so that the error names
// it: every training option except where this machine's files are (--data, --out: the data's
// content is compared instead), the global batch, the network (a resumed run's comes from its
// checkpoint), the resume step, and a checksum of the training windows (same shapes are not enough).
dist::Fingerprints job_fingerprints(const TrainConfig& config, int64_t global_batch, int64_t resume_step,
                                    const nlohmann::json& network, const std::vector<at::Tensor>& windows) {
    auto hash = [](const std::string& text) { return static_cast<uint64_t>(std::hash<std::string>{}(text)); };
    auto settings = config.to_json();
    settings.erase("data");
    settings.erase("out_dir");
    settings["global_batch"] = global_batch;
    settings["bucket_mb"] = config.bucket_mb;
    settings["dist_backend"] = config.dist_backend;
    dist::Fingerprints items;
    for (const auto& [key, value] : settings.items()) items.push_back({"training settings (" + key + ")", hash(value.dump())});
    items.push_back({"network", hash(network.dump())});
    items.push_back({"resume step", hash(std::to_string(resume_step))});
    std::string shapes;
    std::vector<at::Tensor> present;
    for (const auto& t : windows) {
        if (!t.defined()) continue;
        for (auto n : t.sizes()) shapes += std::to_string(n) + ",";
        shapes += ";";
        present.push_back(t);
    }
    items.push_back({"training data (the training windows differ in content)", hash(content_checksum(shapes, present))});
    return items;
}

// VMDM_DEBUG_GRADIENTS=DIR, a debugging aid (README "Running on a cluster"): after the run's first
// step every rank writes DIR/rank<R>.npz with, for parameter k of Denoiser::parameters(),
// "local.p<k>" (the gradient of this rank's own micro-batch) and "averaged.p<k>" (the .grad the
// optimizer uses: the ranks' mean); parameters without a gradient are left out.
std::string gradient_dump_dir() {
    const char* d = std::getenv("VMDM_DEBUG_GRADIENTS");
    return d ? d : "";
}
std::vector<at::Tensor> gradients_of(const std::vector<at::Tensor>& params) {
    std::vector<at::Tensor> out;
    for (const auto& p : params) out.push_back(p.grad().defined() ? p.grad().detach().clone() : at::Tensor());
    return out;
}
void write_gradient_dump(const std::string& dir, int64_t rank, const std::vector<at::Tensor>& local, const std::vector<at::Tensor>& averaged) {
    NpzFile file;
    auto add = [&](const std::string& kind, size_t k, const at::Tensor& g) {
        if (!g.defined()) return;
        const auto c = g.to(at::kFloat).cpu().contiguous();
        char name[32];
        std::snprintf(name, sizeof name, "%s.p%03zu", kind.c_str(), k);
        file.set(name, NpyArray::from(std::vector<int64_t>(c.sizes().begin(), c.sizes().end()),
                                      std::vector<float>(c.data_ptr<float>(), c.data_ptr<float>() + c.numel())));
    };
    for (size_t k = 0; k < local.size(); ++k) add("local", k, local[k]);
    for (size_t k = 0; k < averaged.size(); ++k) add("averaged", k, averaged[k]);
    fs::create_directories(dir);
    write_npz((fs::path(dir) / ("rank" + std::to_string(rank) + ".npz")).string(), file);
}

// Keeps the first lines of the log whose step is <= `step` (after a resume the log matches the run).
void truncate_log(const fs::path& log, int64_t step) {
    if (!fs::exists(log)) return;
    std::ifstream in(log);
    std::vector<std::string> keep;
    for (std::string line; std::getline(in, line);) {
        try {
            if (nlohmann::json::parse(line).value("step", int64_t{0}) <= step) keep.push_back(line);
        } catch (...) {
        }
    }
    in.close();
    std::string text;
    for (const auto& l : keep) text += l + "\n";
    AtomicFile out(log.string());  // a kill here must not lose the log
    out.write(text.data(), text.size());
    out.commit();
}
}  // namespace

TrainResult train(const TrainConfig& config, const TrainCallback& callback) {
    if (config.steps < 0 || config.batch < 1) throw std::invalid_argument("train: steps must be >= 0 and batch >= 1");
    if (config.warmup < 0 || config.lr_decay_from < 0)
        throw std::invalid_argument("train: --warmup and --lr-decay-from must be >= 0 steps");
    if (config.lr_decay_from > 0 && config.lr_final < 0)
        throw std::invalid_argument("train: --lr-decay-from " + std::to_string(config.lr_decay_from) + " needs --lr-final (the lr it decays to)");
    const DeferHandledSignals defer_signals;  // a handler run inside oneDNN's GEMM corrupts the heap (runtime.h)
    // --distributed: this process is one rank of a data-parallel job (vmdm/diffusion/distributed.h).
    const auto launch = config.distributed ? dist::LaunchEnv::from_environment() : dist::LaunchEnv{};
    const int64_t world = launch.world_size, rank = launch.rank;
    const bool writer = rank == 0;  // rank 0 writes the checkpoints, the log and the plot
    at::Device device = parse_device(config.device);
    if (config.distributed && device.is_cuda() && !device.has_index()) device = at::Device(at::kCUDA, static_cast<c10::DeviceIndex>(launch.local_rank));
    if (config.global_batch > 0 && config.global_batch % world != 0)
        throw std::invalid_argument("--global-batch " + std::to_string(config.global_batch) + " does not split evenly over " + std::to_string(world) + " ranks");
    const int64_t batch = config.global_batch > 0 ? config.global_batch / world : config.batch;  // this rank's
    const int64_t global_batch = batch * world;
    const auto rep = representation_from_name(config.representation);
    auto data = load_training_data(config.data);
    if (config.mirror) append_mirrored_training_windows(data);
    auto enc = encode_training_data(data, rep, config.label_fields);
    if (config.contact_channels) enc.features = at::cat({enc.features, enc.contacts.to(enc.features.dtype())}, 2);
    const int64_t data_window = data.window;
    const double data_fps = data.fps;
    data = TrainingData{};  // encoded now; the raw arrays (~1 GB for the merged data) are not needed again
    auto [mean, std] = feature_statistics(enc.features, enc.split);
    std::unique_ptr<dist::ProcessGroup> group;  // world size 1 needs none
    if (world > 1) {
        dist::Options o;
        o.backend = config.dist_backend;
        o.timeout_s = config.dist_timeout_s;
        group = dist::ProcessGroup::create(launch, o, device);
    }

    if (writer) fs::create_directories(config.out_dir);
    const fs::path ckpt = fs::path(config.out_dir) / "checkpoint.pt";
    const fs::path log_path = fs::path(config.out_dir) / "log.jsonl";
    if (writer) {  // a run killed while writing its checkpoint or truncating its log left a temp file
        remove_stale_temp_files(ckpt.string());
        remove_stale_temp_files(log_path.string());
    }

    std::unique_ptr<MotionModel> model;
    auto make_optimizer = [&](MotionModel& m) {
        return std::make_unique<torch::optim::Adam>(m.net->parameters(), torch::optim::AdamOptions(config.lr));
    };
    std::unique_ptr<torch::optim::Adam> optimizer;
    // The optimizer's weights as saved beside the average (EMA on), read back on --resume.
    std::vector<at::Tensor> resumed_train_weights;
    std::vector<WeightAverage> resumed_extra;
    int64_t start = 0;
    // Distributed: every rank resumes from rank 0's checkpoint (sent over the group, no shared disk needed).
    auto resume_file = config.resume && group ? dist::share_file_from_rank0(*group, ckpt.string()) : nullptr;
    const std::string resume_from = resume_file ? resume_file->path : config.resume && fs::exists(ckpt) ? ckpt.string() : "";
    if (!resume_from.empty()) {
        torch::serialize::InputArchive opt_archive;
        bool have_opt = false;
        model = MotionModel::load(resume_from, device, [&](torch::serialize::InputArchive& a) {
            have_opt = a.try_read("optimizer", opt_archive);
            resumed_train_weights = read_train_weights(a);
            resumed_extra = read_extra_averages(a);
        });
        if (model->meta.representation != rep || model->meta.objective != objective_from_name(config.objective) ||
            (model->meta.contact_channels > 0) != config.contact_channels)
            throw std::invalid_argument(ckpt.string() +
                                        ": --resume with a different --rep, --objective or --contact-channels than the run in that folder");
        optimizer = make_optimizer(*model);
        if (have_opt) optimizer->load(opt_archive);
        start = model->meta.step;
        const auto params = model->net->parameters();
        if (!resumed_train_weights.empty() && resumed_train_weights.size() != params.size())
            throw CheckpointError(resume_from + ": train_weights holds " + std::to_string(resumed_train_weights.size()) +
                                  " tensors, the network has " + std::to_string(params.size()));
        if (writer) truncate_log(log_path, start);
    } else if (!config.init.empty()) {
        model = MotionModel::load(config.init, device);
        // A model without contact channels grows them (zero-initialised) for a --contact-channels run.
        const int64_t C = enc.features.size(2) - model->meta.net.feature_dim;
        if (config.contact_channels && model->meta.contact_channels == 0 && C == 4) {
            model = with_contact_channels(*model, mean.narrow(0, mean.size(0) - C, C), std.narrow(0, std.size(0) - C, C));
            model->to(device);
        }
        const auto& m = model->meta;
        const auto refuse = [&](const std::string& what) {
            throw std::invalid_argument(config.init + ": --init needs a model trained like this run: " + what);
        };
        if (m.representation != rep) refuse("it is " + representation_name(m.representation) + ", --rep is " + config.representation);
        if (m.objective != objective_from_name(config.objective)) refuse("its objective differs from --objective " + config.objective);
        if ((m.contact_channels > 0) != config.contact_channels) refuse("--contact-channels differs");
        if (m.net.feature_dim != enc.features.size(2))
            refuse("it has " + std::to_string(m.net.feature_dim) + " features, the data " + std::to_string(enc.features.size(2)));
        if (m.label_fields != enc.label_fields || m.vocabularies != enc.vocabularies)
            refuse("its label fields or vocabularies differ from the data's (prepare and merge the same sources)");
        if (m.window != data_window) refuse("its window is " + std::to_string(m.window) + " frames, the data's " + std::to_string(data_window));
        // The network was trained on its own normalisation, which it keeps (not the data's statistics).
        model->meta.step = 0;
        model->meta.cond_dropout = config.cond_dropout;
        model->meta.train_config = config.to_json();
    } else {
        ModelMeta meta;
        meta.representation = rep;
        meta.objective = objective_from_name(config.objective);
        meta.weighting = loss_weighting_from_name(config.weighting);
        meta.skeleton = enc.skeleton;
        meta.window = data_window;
        meta.fps = data_fps;
        meta.cond_dropout = config.cond_dropout;
        meta.label_fields = enc.label_fields;
        meta.vocabularies = enc.vocabularies;
        meta.net = DenoiserConfig::preset(config.preset);
        if (config.latent > 0) meta.net.latent = config.latent;
        if (config.layers > 0) meta.net.layers = config.layers;
        if (config.ffn > 0) meta.net.ffn = config.ffn;
        if (config.heads > 0) meta.net.heads = config.heads;
        if (config.dropout >= 0) meta.net.dropout = config.dropout;
        meta.net.feature_dim = enc.features.size(2);
        meta.contact_channels = config.contact_channels ? 4 : 0;
        for (const auto& v : enc.vocabularies) meta.net.label_sizes.push_back(static_cast<int64_t>(v.size()));
        meta.train_config = config.to_json();
        at::manual_seed(config.seed);  // initial weights
        model = std::make_unique<MotionModel>(meta, mean, std);
        model->to(device);
    }
    if (!optimizer) {  // a new run (fresh or --init): fresh optimizer, empty log
        optimizer = make_optimizer(*model);
        if (writer) std::ofstream(log_path, std::ios::trunc);
    }
    resume_file.reset();
    // Every log line up to a checkpoint's step is on disk before that checkpoint: after a kill,
    // --resume truncates the log to the checkpoint and it still holds every step.
    std::ofstream log;
    if (writer) log.open(log_path, std::ios::app);
    // The weight average (EMA): on resume the loaded "model" entry is the average and the optimizer's
    // weights come from "train_weights"; a checkpoint without them (EMA was off) starts the average
    // from the weights.
    const bool ema_on = config.ema_decay > 0;
    // The warm-up caps decay D until (1 + s) / (10 + s) reaches it, at step (10 D - 1) / (1 - D): in a
    // shorter run every such decay gives the same average (measured: 0.999, 0.9995 and 0.9999 in a
    // 2,000-step fine-tune were bit-equal), so a sweep there compares nothing. Said for a sweep only.
    if (writer && !config.ema_also.empty()) {
        std::vector<double> decays = config.ema_also;
        if (ema_on) decays.insert(decays.begin(), config.ema_decay);
        for (double d : decays) {
            const double from = (10.0 * d - 1.0) / (1.0 - d);
            if (d > 0 && d < 1 && static_cast<double>(config.steps) < from)
                std::cerr << "train: note: the EMA decay " << d << " takes effect only from step " << static_cast<int64_t>(std::ceil(from - 1e-6))
                          << "; before that the warm-up (1 + step) / (10 + step) sets the decay, so in this " << config.steps
                          << "-step run its average equals that of any decay above " << (1.0 + config.steps) / (10.0 + config.steps) << "\n";
        }
    }
    std::vector<at::Tensor> ema;
    {
        at::NoGradGuard no_grad;
        auto params = model->net->parameters();
        if (ema_on)
            for (const auto& p : params) ema.push_back(p.detach().clone());
        for (size_t i = 0; i < resumed_train_weights.size(); ++i) params[i].copy_(resumed_train_weights[i]);
        resumed_train_weights.clear();
    }
    std::vector<WeightAverage> extra;  // --ema-also: restored where the checkpoint has the decay
    for (double decay : config.ema_also) {
        if (!(decay > 0 && decay < 1)) throw std::invalid_argument("--ema-also: each decay must be in (0, 1), got " + std::to_string(decay));
        auto found = std::find_if(resumed_extra.begin(), resumed_extra.end(), [&](const WeightAverage& w) { return w.decay == decay; });
        const auto params = model->net->parameters();
        WeightAverage w{decay, {}};
        if (found != resumed_extra.end()) {
            if (found->weights.size() != params.size())
                throw CheckpointError(resume_from + ": its ema_also average " + std::to_string(decay) + " holds " +
                                      std::to_string(found->weights.size()) + " tensors, the network has " + std::to_string(params.size()));
            for (const auto& t : found->weights) w.weights.push_back(t.to(device));
        } else {
            for (const auto& p : params) w.weights.push_back(p.detach().clone());
        }
        extra.push_back(std::move(w));
    }
    resumed_extra.clear();
    // Runs fn with the weights sampling uses (the average, where on) in the network, then puts the
    // optimizer's weights back; fn gets them as they were.
    auto with_sampling_weights = [&](const std::function<void(const std::vector<at::Tensor>&)>& fn) {
        at::NoGradGuard no_grad;
        auto params = model->net->parameters();
        std::vector<at::Tensor> own;
        if (ema_on)
            for (size_t i = 0; i < params.size(); ++i) {
                own.push_back(params[i].detach().clone());
                params[i].copy_(ema[i]);
            }
        fn(own);
        for (size_t i = 0; i < own.size(); ++i) params[i].copy_(own[i]);
    };
    auto save = [&](int64_t step) {
        log.flush();
        model->meta.step = step;
        with_sampling_weights([&](const std::vector<at::Tensor>& own) {
            model->save(ckpt.string(), [&](torch::serialize::OutputArchive& a) {
                torch::serialize::OutputArchive opt;
                optimizer->save(opt);
                a.write("optimizer", opt);
                if (ema_on) write_tensor_list(a, "train_weights", own);
                if (!extra.empty()) write_extra_averages(a, extra);
            });
        });
    };

    // Training windows (optionally the first max_windows), on the device.
    auto train_idx = (enc.split == 0).nonzero().flatten();
    if (config.max_windows > 0 && train_idx.size(0) > config.max_windows) train_idx = train_idx.narrow(0, 0, config.max_windows);
    auto X = model->normalize(enc.features.index_select(0, train_idx)).to(device);
    auto P = enc.positions.index_select(0, train_idx).to(device);
    auto C = enc.contacts.index_select(0, train_idx).to(device);
    auto L = enc.labels.defined() ? enc.labels.index_select(0, train_idx).to(device) : at::Tensor();
    // The held-out probe: test-split windows and as many training windows (the same seed every run).
    const int64_t heldout_every = config.heldout_every < 0 ? config.checkpoint_every : config.heldout_every;
    LossProbe heldout, fit;
    if (writer && heldout_every > 0) {
        const int64_t T_probe = model->schedule.num_steps();
        heldout = make_loss_probe(*model, enc.features, enc.positions, enc.contacts, enc.labels, (enc.split == 1).nonzero().flatten(), T_probe, 7, device);
        fit = make_loss_probe(*model, enc.features, enc.positions, enc.contacts, enc.labels, train_idx, T_probe, 8, device);
        if (!heldout.x0.defined() && config.heldout_every > 0) std::cerr << "train: note: the data has no test-split windows, so no held-out loss is logged\n";
    }
    // The full encoded copies are not needed past this point; their memory and encode()'s idle blocks
    // go back before the loop rather than staying cached for the whole run.
    enc.features = enc.positions = enc.contacts = enc.labels = enc.split = at::Tensor();
    release_cached_memory();
    const int64_t N = X.size(0);
    const int64_t T = model->schedule.num_steps();
    std::unique_ptr<dist::GradientSync> sync;
    dist::EpochSampler sampler(N, config.seed);
    if (group) {
        // Same settings and data everywhere, rank 0's weights everywhere, then the gradient buckets.
        dist::check_same_everywhere(*group, job_fingerprints(config, global_batch, start, model->meta.net.to_json(), {X, P, C, L}));
        dist::broadcast_parameters(*group, model->net->parameters());
        sync = std::make_unique<dist::GradientSync>(*group, model->net->parameters(), config.bucket_mb, config.dist_overlap);
    }
    std::vector<double> step_seconds;
    const std::string dump_dir = gradient_dump_dir();

    model->net->train(true);
    model->net->set_precision(precision_from_name(config.precision));
    TrainResult result;
    auto t0 = std::chrono::steady_clock::now();
    int64_t step = start;
    for (step = start + 1; step <= config.steps; ++step) {
        // Everything random in this step comes from (seed, step): resumable and reproducible.
        at::manual_seed(config.seed * 1000003ULL + static_cast<uint64_t>(step));
        const auto step_t0 = std::chrono::steady_clock::now();
        if (group) group->set_step(step);
        at::Tensor idx, t, x0, eps, labels;
        std::map<std::string, at::Tensor> terms;
        if (config.distributed) {
            // The global batch's windows, timesteps, noise and label dropout, drawn alike on every rank;
            // this rank keeps samples [rank * batch, (rank + 1) * batch) and its dropout masks match.
            const int64_t off = rank * batch;
            auto gidx = sampler.positions((step - 1) * global_batch, global_batch);
            idx = gidx.narrow(0, off, batch).to(device);
            t = at::randint(0, T, {global_batch}, at::TensorOptions().dtype(at::kLong)).narrow(0, off, batch).to(device);
            eps = at::randn({global_batch, X.size(1), X.size(2)}, X.options()).narrow(0, off, batch);
            if (L.defined())
                labels = drop_labels(L.index_select(0, gidx.to(device)), config.cond_dropout, config.field_dropout).narrow(0, off, batch);
            x0 = X.index_select(0, idx);
            DropoutBatchSlice slice(off, batch);
            terms = diffusion_loss(*model, x0, P.index_select(0, idx), C.index_select(0, idx), labels, t, eps, config);
        } else {
            idx = at::randint(0, N, {batch}, at::TensorOptions().dtype(at::kLong)).to(device);
            t = at::randint(0, T, {batch}, at::TensorOptions().dtype(at::kLong)).to(device);
            x0 = X.index_select(0, idx);
            eps = at::randn(x0.sizes(), x0.options());
            if (L.defined()) {
                labels = L.index_select(0, idx);
                labels = drop_labels(labels, config.cond_dropout, config.field_dropout);
            }
            terms = diffusion_loss(*model, x0, P.index_select(0, idx), C.index_select(0, idx), labels, t, eps, config);
        }
        // Set every step, so a resume follows the schedule of its command line, not the checkpoint's last lr.
        for (auto& group : optimizer->param_groups())
            static_cast<torch::optim::AdamOptions&>(group.options()).lr(learning_rate_at(config, step));
        // No gradient buffers between steps: backward hands its fresh gradients over instead of
        // adding them to zeroed ones (a memset and an add per parameter saved, the values are equal).
        for (auto& p : model->net->parameters()) p.mutable_grad() = at::Tensor();
        if (sync) sync->begin_step();
        terms["total"].backward();
        const bool dump = !dump_dir.empty() && step == start + 1;
        const auto local_gradients = dump ? gradients_of(model->net->parameters()) : std::vector<at::Tensor>();
        std::map<std::string, double> values;
        if (sync) {
            // Averaged gradients in .grad; the logged loss terms are the global batch's (rank mean).
            std::vector<at::Tensor> parts;
            for (const auto& [k, v] : terms) parts.push_back(v.detach().reshape({1}));
            auto avg = sync->finish(at::cat(parts));
            size_t i = 0;
            for (const auto& [k, v] : terms) values[k] = avg[static_cast<int64_t>(i++)].item<double>();
        } else {
            for (const auto& [k, v] : terms) values[k] = v.item<double>();
        }
        if (dump) write_gradient_dump(dump_dir, rank, local_gradients, gradients_of(model->net->parameters()));
        {
            // Adam's step and the weight averages: one fused pass where the state allows it, else
            // LibTorch's step (the first one, which creates the state; other devices) and the averages after.
            at::NoGradGuard no_grad;
            const double warm_up = (1.0 + static_cast<double>(step)) / (10.0 + static_cast<double>(step));
            std::vector<std::vector<at::Tensor>*> averages;
            std::vector<double> decays;
            if (ema_on) averages.push_back(&ema), decays.push_back(std::min(config.ema_decay, warm_up));
            for (auto& w : extra) averages.push_back(&w.weights), decays.push_back(std::min(w.decay, warm_up));
            if (fused_adam_step(*optimizer, model->net->parameters(), averages, decays)) {
                ++result.fused_optimizer_steps;
            } else {
                optimizer->step();
                update_averages(model->net->parameters(), averages, decays);
            }
        }
        const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        const double rate = (step - start) / std::max(elapsed, 1e-9);
        // The lr the optimizer stepped with, read back from it (a resume restores the checkpoint's).
        const double lr_used = static_cast<const torch::optim::AdamOptions&>(optimizer->param_groups().front().options()).lr();
        nlohmann::json line = {{"step", step}, {"elapsed_s", elapsed}, {"lr", lr_used}};
        for (const auto& [k, v] : values) line[k] = v;
        if (heldout.x0.defined() && step % heldout_every == 0) {
            with_sampling_weights([&](const std::vector<at::Tensor>&) {
                for (const auto& [k, v] : probe_loss(*model, heldout, config)) line["heldout_" + k] = v;
                for (const auto& [k, v] : probe_loss(*model, fit, config)) line["fit_" + k] = v;
            });
        }
        log << line.dump() << "\n";
        if (step % std::max<int64_t>(1, config.log_every) == 0) log.flush();
        step_seconds.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - step_t0).count());
        if (writer && config.progress && (step % std::max<int64_t>(1, config.log_every) == 0 || step == config.steps))
            draw_progress(step, config.steps, rate, values);
        result.last_losses = values;
        bool stop = callback && !callback(step, values);
        if (group && callback) {  // the ranks stop together
            auto flag = at::full({1}, stop ? 1.0f : 0.0f);
            group->allreduce_max(flag, "agreeing to stop");
            stop = flag[0].item<float>() > 0;
        }
        if (writer && config.checkpoint_every > 0 && step % config.checkpoint_every == 0) save(step);
        if (stop) {
            ++step;
            break;
        }
    }
    const int64_t last = step - 1;
    if (writer && config.progress) std::fprintf(stderr, "\n");
    if (writer) save(last);
    if (group) group->barrier("waiting for rank 0's final checkpoint");
    log.close();
    const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    result.steps_done = last - start;
    result.steps_per_second = result.steps_done / std::max(elapsed, 1e-9);
    result.checkpoint = ckpt.string();
    if (config.distributed) {
        std::vector<double> sorted = step_seconds;
        std::sort(sorted.begin(), sorted.end());
        const double median = sorted.empty() ? 0 : sorted[sorted.size() / 2];
        result.distributed = {{"world_size", world}, {"rank", rank}, {"per_rank_batch", batch}, {"global_batch", global_batch},
                              {"backend", group ? group->backend() : std::string("none")}, {"median_step_s", median}};
        if (sync) {
            const double exposed = sync->exposed_seconds() / std::max<int64_t>(1, sync->steps());
            result.distributed["buckets"] = sync->num_buckets();
            result.distributed["bucket_mb"] = config.bucket_mb;
            result.distributed["overlap"] = config.dist_overlap;
            result.distributed["allreduce_bytes_per_step"] = sync->bytes_per_step();
            result.distributed["buckets_started_during_backward"] = sync->buckets_started_in_backward();
            result.distributed["exposed_allreduce_s_per_step"] = exposed;
            result.distributed["exposed_allreduce_share"] = median > 0 ? exposed / (result.steps_done > 0 ? elapsed / result.steps_done : median) : 0;
        }
    }
    X = P = C = L = at::Tensor();
    release_cached_memory();
    if (writer && config.plot) {
        // The loss curve is drawn by the Python package's plotting helper (matplotlib), started with an
        // argument vector: no shell, so an --out with quotes or spaces needs no quoting.
        RunProgramOptions quiet;
        quiet.quiet = true;
        int rc = -1;
        try {
            rc = run_program({"/usr/bin/python3", std::string(VMDM_SOURCE_DIR_STR) + "/python/vmdm/plots.py", "loss", log_path.string(),
                              (fs::path(config.out_dir) / "loss.png").string()},
                             quiet);
        } catch (const std::exception&) {  // no python3: reported below like a failed plot
        }
        if (rc != 0) std::cerr << "train: could not draw loss.png (is python3-matplotlib installed?)\n";
    }
    return result;
}

nlohmann::json time_optimizer_step(const std::vector<at::Tensor>& params_in, int repeats) {
    std::vector<at::Tensor> params;
    int64_t count = 0;
    for (const auto& p : params_in) {
        params.push_back(p.detach().clone().set_requires_grad(true));
        params.back().mutable_grad() = at::randn_like(p);
        count += p.numel();
    }
    torch::optim::Adam adam(params, torch::optim::AdamOptions(1e-4));
    adam.step();  // creates the state, as train()'s first step does
    std::vector<at::Tensor> ema;
    for (const auto& p : params) ema.push_back(p.detach().clone());
    const std::vector<std::vector<at::Tensor>*> averages{&ema};
    const std::vector<double> decays{0.9995};
    std::vector<double> fused, separate;
    auto seconds = [](auto&& f) {
        const auto t0 = std::chrono::steady_clock::now();
        f();
        return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    };
    for (int r = 0; r < std::max(1, repeats); ++r) {
        fused.push_back(seconds([&] {
            if (!fused_adam_step(adam, params, averages, decays)) throw std::runtime_error("time_optimizer_step: the fused step refused");
        }));
        separate.push_back(seconds([&] {
            adam.step();
            update_averages(params, averages, decays);
        }));
    }
    auto median_ms = [](std::vector<double> v) {
        std::sort(v.begin(), v.end());
        return 1e3 * v[v.size() / 2];
    };
    const double f = median_ms(fused), s = median_ms(separate);
    return {{"parameters", count}, {"tensors", params.size()}, {"fused_ms", f}, {"libtorch_ms", s}, {"libtorch_over_fused", s / f}};
}

}  // namespace vmdm
