#include "vmdm/eval/evaluator.h"

#include "vmdm/io/atomic_file.h"

#include <ATen/CPUGeneratorImpl.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <limits>
#include <set>
#include <stdexcept>

#include "vmdm/diffusion/model.h"  // CheckpointError
#include "vmdm/runtime.h"

namespace vmdm {

nlohmann::json EvaluatorNetConfig::to_json() const {
    return {{"input_dim", input_dim}, {"hidden", hidden}, {"feature_dim", feature_dim},
            {"kernel", kernel}, {"head_classes", head_classes}, {"dropout", dropout}};
}

EvaluatorNetConfig EvaluatorNetConfig::from_json(const nlohmann::json& j) {
    EvaluatorNetConfig c;
    c.input_dim = j.at("input_dim");
    c.hidden = j.at("hidden");
    c.feature_dim = j.at("feature_dim");
    c.kernel = j.at("kernel");
    if (j.contains("head_classes")) c.head_classes = j.at("head_classes").get<std::vector<int64_t>>();
    else c.head_classes = {j.at("num_classes").get<int64_t>()};  // format version 1: one head
    c.dropout = j.at("dropout");
    return c;
}

namespace {
struct EvaluatorNetImpl : torch::nn::Module {
    explicit EvaluatorNetImpl(const EvaluatorNetConfig& c) {
        if (c.input_dim <= 0 || c.head_classes.empty()) throw std::invalid_argument("evaluator: input_dim and the heads must be given");
        for (int64_t k : c.head_classes)
            if (k <= 0) throw std::invalid_argument("evaluator: every head needs at least one class");
        const int64_t pad = c.kernel / 2;
        auto conv = [&](int64_t in, int64_t stride) {
            return torch::nn::Conv1d(torch::nn::Conv1dOptions(in, c.hidden, c.kernel).stride(stride).padding(pad));
        };
        conv1 = register_module("conv1", conv(c.input_dim, 1));
        conv2 = register_module("conv2", conv(c.hidden, 2));
        conv3 = register_module("conv3", conv(c.hidden, 2));
        drop = register_module("drop", torch::nn::Dropout(c.dropout));
        fc_feature = register_module("fc_feature", torch::nn::Linear(2 * c.hidden, c.feature_dim));
        for (size_t k = 0; k < c.head_classes.size(); ++k)
            fc_logits.push_back(register_module(k == 0 ? std::string("fc_logits") : "fc_logits_" + std::to_string(k),
                                                torch::nn::Linear(c.feature_dim, c.head_classes[k])));
    }
    // x (B, W, C) normalised -> features (B, feature_dim).
    torch::Tensor features(const torch::Tensor& x) {
        auto h = x.transpose(1, 2);  // Conv1d wants (B, C, W)
        h = torch::relu(conv1->forward(h));
        h = torch::relu(conv2->forward(h));
        h = torch::relu(conv3->forward(h));
        // Mean and max over time: the mean says what the motion does on average, the max catches
        // short events (a kick, a wave) that the mean would wash out.
        auto pooled = torch::cat({h.mean(2), std::get<0>(h.max(2))}, 1);
        return fc_feature->forward(drop->forward(pooled));
    }
    std::vector<torch::Tensor> logits(const torch::Tensor& f) {
        auto h = torch::relu(f);
        std::vector<torch::Tensor> out;
        for (auto& fc : fc_logits) out.push_back(fc->forward(h));
        return out;
    }

    torch::nn::Conv1d conv1{nullptr}, conv2{nullptr}, conv3{nullptr};
    torch::nn::Dropout drop{nullptr};
    torch::nn::Linear fc_feature{nullptr};
    std::vector<torch::nn::Linear> fc_logits;
};
TORCH_MODULE(EvaluatorNet);

const char* kFormat = "vmdm.evaluator";
}  // namespace

struct Evaluator::Impl {
    explicit Impl(const EvaluatorNetConfig& c) : net(c) {}
    EvaluatorNet net;
    torch::Device device = torch::kCPU;
};

Evaluator::Evaluator(EvaluatorNetConfig n, at::Tensor mu, at::Tensor sd)
    : net(n), mean(std::move(mu)), std(std::move(sd)), feature_mean(at::zeros({n.feature_dim})),
      feature_std(at::ones({n.feature_dim})), impl_(std::make_unique<Impl>(n)) {
    if (mean.numel() != net.input_dim || std.numel() != net.input_dim)
        throw std::invalid_argument("evaluator: normalisation statistics do not match input_dim");
}

Evaluator::~Evaluator() = default;

at::Tensor Evaluator::input_features(const at::Tensor& positions) {
    if (!positions.defined() || positions.dim() != 4 || positions.size(3) != 3)
        throw std::invalid_argument("evaluator: expected positions (N, W, J, 3)");
    auto p = positions.to(at::kFloat);
    const int64_t W = p.size(1);
    auto pelvis = p.select(2, 0);  // (N, W, 3)
    auto pose = (p - pelvis.unsqueeze(2)).flatten(2);
    // Displacement from the previous frame (frame 0 repeats frame 1's, so every frame has one).
    at::Tensor disp = at::zeros_like(pelvis);
    if (W > 1) {
        auto d = pelvis.narrow(1, 1, W - 1) - pelvis.narrow(1, 0, W - 1);
        disp = at::cat({d.narrow(1, 0, 1), d}, 1);
    }
    return at::cat({pose, disp, pelvis.narrow(2, 1, 1)}, 2);
}

Evaluator::Output Evaluator::forward(const at::Tensor& positions, int64_t batch) {
    if (positions.dim() != 4 || positions.size(2) != num_joints)
        throw std::invalid_argument("evaluator: expected positions (N, W, " + std::to_string(num_joints) + ", 3)");
    const DeferHandledSignals defer_signals;  // its convolutions run on oneDNN too (runtime.h)
    torch::NoGradGuard no_grad;
    const bool was_training = impl_->net->is_training();
    impl_->net->eval();
    auto m = mean.to(impl_->device), s = std.to(impl_->device);
    const size_t H = net.head_classes.size();
    std::vector<at::Tensor> feats;
    std::vector<std::vector<at::Tensor>> logits(H);
    for (int64_t i = 0; i < positions.size(0); i += batch) {
        auto x = (input_features(positions.narrow(0, i, std::min(batch, positions.size(0) - i)).to(impl_->device)) - m) / s;
        auto f = impl_->net->features(x);
        auto l = impl_->net->logits(f);
        for (size_t k = 0; k < H; ++k) logits[k].push_back(l[k].cpu());
        feats.push_back(((f.cpu() - feature_mean) / feature_std));
    }
    impl_->net->train(was_training);
    Output out;
    out.features = feats.empty() ? at::zeros({0, net.feature_dim}) : at::cat(feats);
    for (size_t k = 0; k < H; ++k) out.logits.push_back(feats.empty() ? at::zeros({0, net.head_classes[k]}) : at::cat(logits[k]));
    return out;
}

std::vector<at::Tensor> Evaluator::train_logits(const at::Tensor& x) { return impl_->net->logits(impl_->net->features(x)); }

std::vector<at::Tensor> Evaluator::parameters() { return impl_->net->parameters(); }
void Evaluator::train(bool on) { impl_->net->train(on); }
void Evaluator::to(const at::Device& device) {
    impl_->net->to(device);
    impl_->device = device;
}
at::Device Evaluator::device() const { return impl_->device; }

std::string EvaluatorHead::name() const {
    std::string n;
    for (size_t k = 0; k < fields.size(); ++k) n += (k ? "/" : "") + fields[k];
    return n;
}

std::string EvaluatorHead::class_name(const std::map<std::string, std::string>& labels) const {
    std::string name;
    for (size_t k = 0; k < fields.size(); ++k) {
        auto it = labels.find(fields[k]);
        if (it == labels.end() || it->second == "none" || it->second.empty()) return "";
        name += (k ? "/" : "") + it->second;
    }
    return name;
}

int64_t EvaluatorHead::class_id(const std::map<std::string, std::string>& labels) const {
    const auto name = class_name(labels);
    auto it = std::find(classes.begin(), classes.end(), name);
    return name.empty() || it == classes.end() ? -1 : static_cast<int64_t>(it - classes.begin());
}

void Evaluator::save(const std::string& path) const {
    nlohmann::json head_meta = nlohmann::json::array();
    for (const auto& h : heads) head_meta.push_back({{"fields", h.fields}, {"classes", h.classes}});
    nlohmann::json meta = {{"format", kFormat},     {"format_version", kEvaluatorFormatVersion},
                           {"heads", head_meta},
                           {"skeleton", skeleton},  {"num_joints", num_joints},
                           {"window", window},      {"fps", fps},
                           {"net", net.to_json()},  {"input", "joints minus pelvis (J*3), pelvis displacement per frame (3), pelvis height (1)"},
                           {"train", train_info}};
    torch::serialize::OutputArchive archive;
    const std::string meta_text = meta.dump();
    archive.write("meta", c10::IValue(meta_text));
    archive.write("checksum", c10::IValue(checksum(meta_text)));
    archive.write("mean", mean.cpu());
    archive.write("std", std.cpu());
    archive.write("feature_mean", feature_mean.cpu());
    archive.write("feature_std", feature_std.cpu());
    torch::serialize::OutputArchive weights;
    impl_->net->save(weights);
    archive.write("model", weights);
    write_stream_atomically(path, [&](const ByteSink& sink) { archive.save_to(sink); });
}

std::string Evaluator::checksum(const std::string& meta_text) const {
    auto tensors = impl_->net->parameters();
    tensors.insert(tensors.begin(), {mean, std, feature_mean, feature_std});
    return content_checksum(meta_text, tensors);
}

std::unique_ptr<Evaluator> Evaluator::load(const std::string& path, const at::Device& device) {
    if (!std::filesystem::is_regular_file(path)) throw CheckpointError(path + ": no such evaluator file");
    torch::serialize::InputArchive archive;
    try {
        archive.load_from(path);
    } catch (const std::exception&) {
        throw CheckpointError(path + ": not a readable evaluator file (truncated or another kind of file)");
    }
    c10::IValue meta_value;
    if (!archive.try_read("meta", meta_value) || !meta_value.isString()) throw CheckpointError(path + ": not a vMDM evaluator (no meta entry)");
    nlohmann::json meta;
    try {
        meta = nlohmann::json::parse(meta_value.toStringRef());
    } catch (const std::exception& e) {
        throw CheckpointError(path + ": corrupt evaluator meta: " + e.what());
    }
    if (meta.value("format", "") != kFormat)
        throw CheckpointError(path + ": not a vMDM evaluator" +
                              (meta.value("format", "") == "vmdm.checkpoint" ? std::string(" (it is a model checkpoint; train one with `vmdm train-evaluator`)") : ""));
    const int version = meta.value("format_version", -1);
    if (version != 1 && version != kEvaluatorFormatVersion)
        throw CheckpointError(path + ": evaluator format version " + std::to_string(meta.value("format_version", -1)) +
                              ", this build reads versions 1 to " + std::to_string(kEvaluatorFormatVersion));
    try {
        at::Tensor mean, std;
        archive.read("mean", mean);
        archive.read("std", std);
        auto ev = std::make_unique<Evaluator>(EvaluatorNetConfig::from_json(meta.at("net")), mean, std);
        archive.read("feature_mean", ev->feature_mean);
        archive.read("feature_std", ev->feature_std);
        if (version == 1) {
            ev->heads = {{meta.at("fields").get<std::vector<std::string>>(), meta.at("classes").get<std::vector<std::string>>()}};
        } else {
            for (const auto& h : meta.at("heads"))
                ev->heads.push_back({h.at("fields").get<std::vector<std::string>>(), h.at("classes").get<std::vector<std::string>>()});
        }
        if (ev->heads.size() != ev->net.head_classes.size())
            throw std::invalid_argument("the meta lists " + std::to_string(ev->heads.size()) + " heads, the network has " +
                                        std::to_string(ev->net.head_classes.size()));
        for (size_t k = 0; k < ev->heads.size(); ++k)
            if (static_cast<int64_t>(ev->heads[k].classes.size()) != ev->net.head_classes[k])
                throw std::invalid_argument("head " + ev->heads[k].name() + " lists " + std::to_string(ev->heads[k].classes.size()) +
                                            " classes, its layer has " + std::to_string(ev->net.head_classes[k]));
        ev->skeleton = meta.at("skeleton");
        ev->num_joints = meta.at("num_joints");
        ev->window = meta.at("window");
        ev->fps = meta.at("fps");
        ev->train_info = meta.value("train", nlohmann::json::object());
        torch::serialize::InputArchive weights;
        archive.read("model", weights);
        ev->impl_->net->load(weights);
        // Files written before the checksum existed have none; every newer one is checked.
        c10::IValue stored;
        if (archive.try_read("checksum", stored)) {
            const std::string actual = ev->checksum(meta_value.toStringRef());
            if (!stored.isString() || stored.toStringRef() != actual)
                throw CheckpointError(path + ": evaluator checksum mismatch (content " + actual + "): the file is corrupt or was edited");
        }
        ev->to(device);
        ev->train(false);
        return ev;
    } catch (const CheckpointError&) {
        throw;
    } catch (const std::exception& e) {
        throw CheckpointError(path + ": evaluator file does not match its meta data: " + std::string(e.what()).substr(0, 300));
    }
}

at::Tensor split_positions(const TrainingData& data, int split) {
    const int64_t N = data.num_windows, W = data.window, J = data.num_joints;
    auto all = at::from_blob(const_cast<float*>(data.positions.data()), {N, W, J, 3}, at::kFloat);
    if (split < 0) return all.clone();
    std::vector<int64_t> idx;
    for (int64_t n = 0; n < N; ++n)
        if (data.split[n] == split) idx.push_back(n);
    return all.index_select(0, at::tensor(idx, at::kLong));
}

namespace {
// The class name of every window for `fields` (values joined with '/'; "" where a value is "none"),
// checking the fields exist.
std::vector<std::string> window_class_names(const TrainingData& data, const std::vector<std::string>& fields) {
    if (fields.empty()) throw std::invalid_argument("evaluator: no label field given");
    std::vector<std::string> names(data.num_windows);
    for (size_t k = 0; k < fields.size(); ++k) {
        auto it = data.labels.find(fields[k]);
        if (it == data.labels.end()) {
            std::string have;
            for (const auto& [f, v] : data.labels) have += (have.empty() ? "" : ", ") + f;
            throw std::invalid_argument("evaluator: the data has no label field '" + fields[k] + "'" +
                                        (have.empty() ? std::string(" (it has no labels)") : "; its fields are: " + have));
        }
        const auto& vocab = data.vocab.at(fields[k]);
        for (int64_t n = 0; n < data.num_windows; ++n) {
            const std::string& v = vocab.at(it->second[n]);
            if (k > 0 && names[n].empty()) continue;  // already unlabelled
            names[n] = v == "none" ? std::string() : names[n] + (k ? "/" : "") + v;
        }
    }
    return names;
}
}  // namespace

at::Tensor window_class_ids(const TrainingData& data, const EvaluatorHead& head) {
    auto names = window_class_names(data, head.fields);
    std::vector<int64_t> ids(names.size());
    for (size_t n = 0; n < names.size(); ++n) {
        auto it = std::find(head.classes.begin(), head.classes.end(), names[n]);
        ids[n] = names[n].empty() || it == head.classes.end() ? -1 : static_cast<int64_t>(it - head.classes.begin());
    }
    return at::tensor(ids, at::kLong);
}

EvaluatorTrainResult train_evaluator(const TrainingData& data, const EvaluatorTrainConfig& config, const EvaluatorLog& log) {
    const auto t0 = std::chrono::steady_clock::now();
    if (config.steps < 1 || config.batch < 1) throw std::invalid_argument("train-evaluator: steps and batch must be >= 1");
    const DeferHandledSignals defer_signals;
    std::vector<std::vector<std::string>> head_fields = config.heads;
    if (head_fields.empty())
        for (const auto& [field, ids] : data.labels) head_fields.push_back({field});
    if (head_fields.empty()) throw std::invalid_argument("train-evaluator: the data has no label fields to classify");

    // Per head, classes: every combination of the fields' values that some labelled window has
    // (test windows included, so a test class unseen in training still has an id; it simply
    // cannot be predicted). Windows without a label for the head get -1 and are left out.
    std::vector<EvaluatorHead> heads;
    std::vector<at::Tensor> head_ids;  // (N) per head
    for (const auto& fields : head_fields) {
        auto names = window_class_names(data, fields);
        std::set<std::string> unique;
        for (const auto& n : names)
            if (!n.empty()) unique.insert(n);
        EvaluatorHead head{fields, std::vector<std::string>(unique.begin(), unique.end())};
        if (head.classes.size() < 2)
            throw std::invalid_argument("train-evaluator: label field(s) " + head.name() + " have fewer than 2 values in the data");
        std::vector<int64_t> ids(names.size(), -1);
        for (size_t n = 0; n < names.size(); ++n)
            if (!names[n].empty()) ids[n] = std::lower_bound(head.classes.begin(), head.classes.end(), names[n]) - head.classes.begin();
        head_ids.push_back(at::tensor(ids, at::kLong));
        heads.push_back(std::move(head));
    }
    const size_t H = heads.size();
    std::vector<int64_t> train_idx, test_idx;
    for (int64_t n = 0; n < data.num_windows; ++n) (data.split[n] == 0 ? train_idx : test_idx).push_back(n);
    if (train_idx.empty()) throw std::invalid_argument("train-evaluator: the data has no training windows");

    auto positions = split_positions(data, -1);
    auto inputs = Evaluator::input_features(positions);  // (N, W, C)
    const int64_t C = inputs.size(2);
    auto train_t = at::tensor(train_idx, at::kLong);
    auto test_t = test_idx.empty() ? at::Tensor() : at::tensor(test_idx, at::kLong);
    auto flat = inputs.index_select(0, train_t).reshape({-1, C});
    auto mean = flat.mean(0), std = flat.std(0);
    std = at::where(std < 1e-4, at::ones_like(std), std);  // constant channels (the pelvis relative to itself)

    EvaluatorNetConfig net = config.net;
    net.input_dim = C;
    net.head_classes.clear();
    for (const auto& h : heads) net.head_classes.push_back(static_cast<int64_t>(h.classes.size()));
    torch::manual_seed(config.seed);  // initial weights and dropout masks
    EvaluatorTrainResult result;
    result.evaluator = std::make_unique<Evaluator>(net, mean, std);
    auto& ev = *result.evaluator;
    ev.heads = heads;
    ev.skeleton = Skeleton::name_for_joint_count(static_cast<int>(data.num_joints));
    ev.num_joints = data.num_joints;
    ev.window = data.window;
    ev.fps = data.fps;
    const torch::Device device = parse_device(config.device);
    ev.to(device);
    auto x_train = ((inputs.index_select(0, train_t) - mean) / std).to(device);
    std::vector<at::Tensor> y_train, y_test;
    for (size_t k = 0; k < H; ++k) {
        y_train.push_back(head_ids[k].index_select(0, train_t).to(device));
        if (test_t.defined()) y_test.push_back(head_ids[k].index_select(0, test_t));
    }
    auto test_positions = test_t.defined() ? positions.index_select(0, test_t) : at::Tensor();
    // accuracy over the rows with a label (-1 rows left out); NaN when there are none
    auto accuracy = [](const at::Tensor& logits, const at::Tensor& y) {
        auto keep = (y >= 0).nonzero().flatten();
        if (keep.size(0) == 0) return std::numeric_limits<double>::quiet_NaN();
        return logits.index_select(0, keep).argmax(1).eq(y.index_select(0, keep)).to(at::kDouble).mean().item<double>();
    };
    auto test_accuracy = [&] {
        std::vector<double> acc(H, std::numeric_limits<double>::quiet_NaN());
        if (!test_positions.defined()) return acc;
        auto logits = ev.forward(test_positions).logits;
        for (size_t k = 0; k < H; ++k) acc[k] = accuracy(logits[k], y_test[k]);
        return acc;
    };
    auto by_head = [&](const std::vector<double>& v) {
        nlohmann::json j = nlohmann::json::object();
        for (size_t k = 0; k < H; ++k) j[heads[k].name()] = std::isnan(v[k]) ? nlohmann::json() : nlohmann::json(v[k]);
        return j;
    };

    torch::optim::Adam opt(ev.parameters(), torch::optim::AdamOptions(config.lr));
    auto gen = at::detail::createCPUGenerator(config.seed);
    const int64_t n_train = static_cast<int64_t>(train_idx.size());
    double loss_sum = 0;
    std::vector<double> correct(H, 0), seen(H, 0);
    ev.train(true);
    for (int64_t step = 1; step <= config.steps; ++step) {
        auto idx = at::randint(n_train, {config.batch}, gen, at::kLong).to(device);
        auto logits = ev.train_logits(x_train.index_select(0, idx));
        at::Tensor loss = at::zeros({}, x_train.options());
        for (size_t k = 0; k < H; ++k) {
            auto y = y_train[k].index_select(0, idx);
            auto valid = y >= 0;
            const double n_valid = valid.sum().item<double>();
            if (n_valid == 0) continue;  // a batch of windows without this label
            // mean cross-entropy over the labelled rows (-1 rows contribute nothing)
            loss = loss + at::cross_entropy_loss(logits[k], y, {}, at::Reduction::Sum, -1) / n_valid;
            correct[k] += logits[k].argmax(1).eq(y).logical_and(valid).sum().item<double>();
            seen[k] += n_valid;
        }
        opt.zero_grad();
        loss.backward();
        opt.step();
        loss_sum += loss.item<double>();
        const bool report = step == config.steps || (config.eval_every > 0 && step % config.eval_every == 0);
        if (report && log) {
            const double steps_in = config.eval_every > 0 ? std::min<double>(config.eval_every, step) : step;
            std::vector<double> train_acc(H);
            for (size_t k = 0; k < H; ++k) train_acc[k] = seen[k] > 0 ? correct[k] / seen[k] : std::numeric_limits<double>::quiet_NaN();
            log({{"step", step}, {"loss", loss_sum / steps_in}, {"train_accuracy", by_head(train_acc)}, {"test_accuracy", by_head(test_accuracy())}});
            ev.train(true);
        }
        if (report) {
            loss_sum = 0;
            std::fill(correct.begin(), correct.end(), 0);
            std::fill(seen.begin(), seen.end(), 0);
        }
    }
    ev.train(false);

    // Standardise the features with their statistics over the training windows.
    auto train_out = ev.forward(positions.index_select(0, train_t));
    ev.feature_mean = train_out.features.mean(0);
    ev.feature_std = train_out.features.std(0).clamp_min(1e-6);
    const auto test_acc = test_accuracy();
    auto nan_null = [](double v) { return std::isnan(v) ? nlohmann::json() : nlohmann::json(v); };
    nlohmann::json head_info = nlohmann::json::array();
    for (size_t k = 0; k < H; ++k) {
        EvaluatorHeadResult r;
        r.name = heads[k].name();
        r.train_accuracy = accuracy(train_out.logits[k], head_ids[k].index_select(0, train_t));
        r.test_accuracy = test_acc[k];
        r.chance_uniform = 1.0 / static_cast<double>(heads[k].classes.size());
        r.train_windows = (y_train[k] >= 0).sum().item<int64_t>();
        if (!y_test.empty()) {
            auto labelled = y_test[k].index_select(0, (y_test[k] >= 0).nonzero().flatten());
            r.test_windows = labelled.size(0);
            if (r.test_windows > 0) r.chance_majority = at::bincount(labelled).max().item<double>() / static_cast<double>(r.test_windows);
        }
        head_info.push_back({{"name", r.name},
                             {"classes", heads[k].classes.size()},
                             {"train_windows", r.train_windows},
                             {"test_windows", r.test_windows},
                             {"train_accuracy", nan_null(r.train_accuracy)},
                             {"test_accuracy", nan_null(r.test_accuracy)},
                             {"chance_uniform", r.chance_uniform},
                             {"chance_majority", r.chance_majority}});
        result.heads.push_back(r);
    }
    result.train_windows = n_train;
    result.test_windows = static_cast<int64_t>(test_idx.size());
    result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    ev.train_info = {{"steps", config.steps},
                     {"batch", config.batch},
                     {"lr", config.lr},
                     {"seed", config.seed},
                     {"train_windows", result.train_windows},
                     {"test_windows", result.test_windows},
                     {"heads", head_info},
                     {"seconds", result.seconds}};
    return result;
}

}  // namespace vmdm
