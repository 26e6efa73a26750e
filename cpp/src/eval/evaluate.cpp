#include "vmdm/eval/evaluate.h"

#include <ATen/CPUGeneratorImpl.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>

#include "vmdm/eval/metrics.h"
#include "vmdm/geometry/representations.h"
#include "vmdm/geometry/smoothing.h"

namespace vmdm {

namespace {
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

nlohmann::json nan_null(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }

double seconds_since(std::chrono::steady_clock::time_point t0) {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// The set-level metrics (no reference needed): diversity, smoothness, foot skating.
void score_alone(SetMetrics& m, const EvalSet& set, double fps, const EvalConfig& config) {
    m.count = set.features.size(0);
    m.fid = m.kid = m.kid_std = m.precision = m.recall = kNaN;  // need a reference: score_set fills them
    m.diversity = diversity(set.features, config.diversity_size, config.seed);
    m.smoothness = smoothness(set.positions.flatten(2), config.smoothness_alpha);
    m.smoothness_features = set.rep_features.defined() ? smoothness(set.rep_features, config.smoothness_alpha) : kNaN;
    auto fs = foot_skating(set.positions, fps, config.contact);
    m.foot_skating = fs.speed;
    m.skate_ratio = fs.ratio;
    m.contact_fraction = fs.contact_fraction;
    m.low_foot_speed = low_foot_speed(set.positions, fps, config.low_height).speed;
    m.acceleration = set.positions.size(1) >= 3 ? mean_acceleration(set.positions, fps) : kNaN;
    m.accuracy = kNaN;
    for (size_t k = 0; k < set.logits.size(); ++k) {
        double acc = kNaN;
        int64_t count = 0;
        if (set.logits[k].defined()) {
            auto keep = (set.class_ids[k] >= 0).nonzero().flatten();
            count = keep.size(0);
            if (count > 0) acc = recognition_accuracy(set.logits[k].index_select(0, keep), set.class_ids[k].index_select(0, keep));
        }
        m.head_accuracy.push_back({"", acc});
        m.head_accuracy_count.push_back(count);
    }
    if (!m.head_accuracy.empty()) {
        m.accuracy = m.head_accuracy[0].second;
        m.accuracy_count = m.head_accuracy_count[0];
    }
}

// Names the per-head accuracies of a scored set.
void name_heads(SetMetrics& m, const Evaluator& evaluator) {
    for (size_t k = 0; k < m.head_accuracy.size() && k < evaluator.heads.size(); ++k) m.head_accuracy[k].first = evaluator.heads[k].name();
}

std::vector<int64_t> split_indices(const TrainingData& data, int split) {
    std::vector<int64_t> idx;
    for (int64_t n = 0; n < data.num_windows; ++n)
        if (data.split[n] == split) idx.push_back(n);
    return idx;
}

// Features of the model's representation for some windows of the data (undefined when the data
// cannot give them, e.g. rotation features of position-only data).
at::Tensor representation_features(const TrainingData& data, const at::Tensor& windows, const at::Tensor& positions,
                                   Representation rep) {
    if (rep == Representation::JP) return positions.flatten(2);
    if (!data.rotations) return {};
    const int64_t N = data.num_windows, W = data.window, J = data.num_joints;
    auto poses = at::from_blob(const_cast<float*>(data.poses.data()), {N, W, J, 3}, at::kFloat).index_select(0, windows);
    auto trans = at::from_blob(const_cast<float*>(data.trans.data()), {N, W, 3}, at::kFloat).index_select(0, windows);
    return encode(rep, poses, trans, Skeleton::by_joint_count(static_cast<int>(J)));
}

// The per-label breakdown's numbers for some rows of a set: count, the head's accuracy (head < 0 or
// no logits: null), foot skating, stance drift and pelvis speed percentiles.
nlohmann::json label_row(const EvalSet& set, const at::Tensor& rows, int head, double fps, const EvalConfig& config) {
    nlohmann::json j = {{"count", rows.size(0)}};
    if (rows.size(0) == 0) return j;
    auto positions = set.positions.index_select(0, rows);
    double acc = kNaN;
    if (head >= 0 && static_cast<size_t>(head) < set.logits.size() && set.logits[head].defined()) {
        auto ids = set.class_ids[head].index_select(0, rows);
        auto keep = (ids >= 0).nonzero().flatten();
        if (keep.size(0) > 0)
            acc = recognition_accuracy(set.logits[head].index_select(0, rows).index_select(0, keep), ids.index_select(0, keep));
    }
    j["accuracy"] = nan_null(acc);
    if (positions.size(1) >= 2) {
        j["foot_skating"] = foot_skating(positions, fps, config.contact).speed;
        auto drift = stance_drift(positions, fps, config.contact);
        j["stance_drift"] = drift.events > 0 ? nlohmann::json(drift.forward) : nlohmann::json();
        auto speed = pelvis_speed(positions, fps);
        j["pelvis_speed_p50"] = at::quantile(speed, 0.5).item<double>();
        j["pelvis_speed_p90"] = at::quantile(speed, 0.9).item<double>();
    }
    return j;
}
}  // namespace

nlohmann::json SetMetrics::to_json() const {
    nlohmann::json by_head = nlohmann::json::object(), count_by_head = nlohmann::json::object();
    for (size_t k = 0; k < head_accuracy.size(); ++k) {
        by_head[head_accuracy[k].first] = nan_null(head_accuracy[k].second);
        count_by_head[head_accuracy[k].first] = head_accuracy_count[k];
    }
    return {{"count", count},
            {"fid", nan_null(fid)},
            {"kid", nan_null(kid)},
            {"kid_std", nan_null(kid_std)},
            {"precision", nan_null(precision)},
            {"recall", nan_null(recall)},
            {"diversity", nan_null(diversity)},
            {"smoothness", nan_null(smoothness)},
            {"smoothness_features", nan_null(smoothness_features)},
            {"foot_skating", nan_null(foot_skating)},
            {"skate_ratio", nan_null(skate_ratio)},
            {"contact_fraction", nan_null(contact_fraction)},
            {"low_foot_speed", nan_null(low_foot_speed)},
            {"acceleration", nan_null(acceleration)},
            {"accuracy", nan_null(accuracy)},
            {"accuracy_count", accuracy_count},
            {"accuracy_by_head", by_head},
            {"accuracy_count_by_head", count_by_head}};
}

SetMetrics score_set(const at::Tensor& reference, const EvalSet& set, double fps, const EvalConfig& config) {
    SetMetrics m;
    score_alone(m, set, fps, config);
    m.fid = fid(reference, set.features);
    auto k = kid(reference, set.features, config.kid_subsets, config.kid_subset_size, config.seed);
    m.kid = k.mean;
    m.kid_std = k.std;
    auto pr = precision_recall(reference, set.features, config.k);
    m.precision = pr.precision;
    m.recall = pr.recall;
    return m;
}

nlohmann::json evaluate_model(MotionModel& model, Evaluator& evaluator, const TrainingData& data, const EvalConfig& config,
                              const EvalProgress& progress) {
    const auto t_start = std::chrono::steady_clock::now();
    const auto& meta = model.meta;
    // The three must describe the same kind of window, or the comparison means nothing.
    if (data.num_joints != evaluator.num_joints || meta.skeleton_ref().num_joints() != evaluator.num_joints)
        throw std::invalid_argument("eval: joint counts differ (data " + std::to_string(data.num_joints) + ", model " +
                                    std::to_string(meta.skeleton_ref().num_joints()) + ", evaluator " +
                                    std::to_string(evaluator.num_joints) + ")");
    if (data.window != evaluator.window)
        throw std::invalid_argument("eval: the data's windows have " + std::to_string(data.window) + " frames, the evaluator was trained on " +
                                    std::to_string(evaluator.window));
    if (std::abs(data.fps - evaluator.fps) > 1e-6 || std::abs(meta.fps - data.fps) > 1e-6)
        throw std::invalid_argument("eval: fps differ (data " + std::to_string(data.fps) + ", model " + std::to_string(meta.fps) +
                                    ", evaluator " + std::to_string(evaluator.fps) + ")");
    if (config.num < config.k + 1) throw std::invalid_argument("eval: --num must be > k (" + std::to_string(config.k) + ")");
    const auto test_idx = split_indices(data, 1), train_idx = split_indices(data, 0);
    if (static_cast<int64_t>(test_idx.size()) < config.k + 1 || static_cast<int64_t>(train_idx.size()) < config.k + 1)
        throw std::invalid_argument("eval: the data needs more than " + std::to_string(config.k) +
                                    " windows in each split (train " + std::to_string(train_idx.size()) + ", test " +
                                    std::to_string(test_idx.size()) + ")");
    for (const auto& field : meta.label_fields)
        if (!data.labels.count(field))
            throw std::invalid_argument("eval: the model is conditioned on '" + field + "', which the data does not have");

    // --- conditioning labels, drawn from the test split ---
    auto gen = at::detail::createCPUGenerator(config.seed);
    auto draws = at::randint(static_cast<int64_t>(test_idx.size()), {config.num}, gen, at::kLong);
    std::map<std::map<std::string, std::string>, int64_t> groups;
    for (int64_t i = 0; i < config.num; ++i) {
        const int64_t n = test_idx[draws[i].item<int64_t>()];
        std::map<std::string, std::string> labels;
        for (const auto& field : meta.label_fields) {
            const auto& value = data.vocab.at(field).at(data.labels.at(field)[n]);
            meta.label_id(field, value);  // a value the model never saw: a clear error listing the valid ones
            labels[field] = value;
        }
        ++groups[labels];
    }

    // --- sampling, one chunk of equal labels at a time ---
    const auto t_sample = std::chrono::steady_clock::now();
    std::vector<at::Tensor> gen_positions, gen_features;
    std::vector<std::map<std::string, std::string>> gen_labels;  // per generated motion
    std::vector<std::vector<int64_t>> gen_classes(evaluator.heads.size());
    int64_t done = 0;
    nlohmann::json label_counts = nlohmann::json::array();
    for (const auto& [labels, count] : groups) {
        label_counts.push_back({{"labels", labels}, {"count", count}});
        std::vector<int64_t> cls;
        for (const auto& head : evaluator.heads) cls.push_back(head.class_id(labels));
        for (int64_t left = count; left > 0;) {
            SampleConfig sc = config.sample;
            sc.num = std::min(left, std::max<int64_t>(1, config.batch));
            sc.labels = labels;
            sc.first_row = static_cast<uint64_t>(done);  // every generated motion its own noise stream
            sc.frames = data.window;
            auto r = sample(model, sc);
            for (const auto& m : r.motions) {
                gen_positions.push_back(at::tensor(m.positions, at::kDouble).view({m.num_frames, m.num_joints, 3}).to(at::kFloat));
                gen_labels.push_back(labels);
            }
            gen_features.push_back(r.features.to(at::kCPU).to(at::kFloat));
            for (size_t k = 0; k < cls.size(); ++k) gen_classes[k].insert(gen_classes[k].end(), sc.num, cls[k]);
            left -= sc.num;
            done += sc.num;
            if (progress) progress(done, config.num);
        }
    }
    const double sample_seconds = seconds_since(t_sample);

    // --- evaluator features of the three sets ---
    const auto t_metrics = std::chrono::steady_clock::now();
    auto test_t = at::tensor(test_idx, at::kLong);
    auto train_all = at::tensor(train_idx, at::kLong);
    const int64_t n_real = std::min<int64_t>(config.num, train_all.size(0));
    auto train_t = train_all.index_select(0, at::randperm(train_all.size(0), gen, at::kLong).narrow(0, 0, n_real));
    auto all_positions = split_positions(data, -1);
    std::vector<at::Tensor> class_ids;
    for (const auto& head : evaluator.heads) class_ids.push_back(window_class_ids(data, head));

    EvalSet g, real, test;
    g.positions = at::stack(gen_positions);
    g.rep_features = at::cat(gen_features);
    auto go = evaluator.forward(g.positions);
    g.features = go.features;
    // A head's accuracy on samples is meaningful only where the model was conditioned on its fields.
    std::vector<std::string> unconditioned_heads;
    for (size_t k = 0; k < evaluator.heads.size(); ++k) {
        const auto& fields = evaluator.heads[k].fields;
        const bool conditioned = std::all_of(fields.begin(), fields.end(), [&](const std::string& f) {
            return std::find(meta.label_fields.begin(), meta.label_fields.end(), f) != meta.label_fields.end();
        });
        g.logits.push_back(conditioned ? go.logits[k] : at::Tensor());
        g.class_ids.push_back(at::tensor(gen_classes[k], at::kLong));
        if (!conditioned) unconditioned_heads.push_back(evaluator.heads[k].name());
    }
    for (auto* set : {&real, &test}) {
        auto idx = set == &real ? train_t : test_t;
        set->positions = all_positions.index_select(0, idx);
        set->rep_features = representation_features(data, idx, set->positions, meta.representation);
        auto o = evaluator.forward(set->positions);
        set->features = o.features;
        set->logits = o.logits;
        for (const auto& ids : class_ids) set->class_ids.push_back(ids.index_select(0, idx));
    }

    SetMetrics model_m = score_set(test.features, g, data.fps, config);
    SetMetrics real_m = score_set(test.features, real, data.fps, config);
    SetMetrics test_m;
    score_alone(test_m, test, data.fps, config);
    // The real column's accuracy is the evaluator's on the held-out test windows (on the training
    // windows it would only say how well the evaluator memorised them).
    real_m.accuracy = test_m.accuracy;
    real_m.accuracy_count = test_m.accuracy_count;
    real_m.head_accuracy = test_m.head_accuracy;
    real_m.head_accuracy_count = test_m.head_accuracy_count;
    for (auto* m : {&model_m, &real_m, &test_m}) name_heads(*m, evaluator);

    // --- per label of one field ("content" where the model has it): generated against the test split ---
    nlohmann::json by_label;
    const auto has_field = [&](const std::string& f) {
        return std::find(meta.label_fields.begin(), meta.label_fields.end(), f) != meta.label_fields.end() && data.labels.count(f);
    };
    std::string field = has_field("content") ? "content" : "";
    for (const auto& f : meta.label_fields)
        if (field.empty() && has_field(f)) field = f;
    if (!field.empty()) {
        int head = -1;
        for (size_t k = 0; k < evaluator.heads.size(); ++k)
            if (evaluator.heads[k].fields == std::vector<std::string>{field}) head = static_cast<int>(k);
        std::map<std::string, std::pair<std::vector<int64_t>, std::vector<int64_t>>> rows;  // value -> (generated, test)
        for (size_t i = 0; i < gen_labels.size(); ++i) rows[gen_labels[i].at(field)].first.push_back(static_cast<int64_t>(i));
        const auto& ids = data.labels.at(field);
        const auto& vocab = data.vocab.at(field);
        for (size_t i = 0; i < test_idx.size(); ++i) rows[vocab.at(ids[test_idx[i]])].second.push_back(static_cast<int64_t>(i));
        nlohmann::json list = nlohmann::json::array();
        for (const auto& [value, r] : rows) {
            if (value == "none") continue;
            list.push_back({{"label", value},
                            {"model", label_row(g, at::tensor(r.first, at::kLong), head, data.fps, config)},
                            {"real", label_row(test, at::tensor(r.second, at::kLong), head, data.fps, config)}});
        }
        by_label = {{"field", field},
                    {"real", "the test split's windows with that label"},
                    {"stance_drift", "toe velocity along the pelvis's travel over toe contacts, m/s (metrics.h)"},
                    {"labels", list}};
    }
    const double metric_seconds = seconds_since(t_metrics);

    nlohmann::json settings = {
        {"num", config.num},
        {"sampler", config.sample.sampler},
        {"steps", config.sample.sampler == "ddpm" ? model.schedule.num_steps() : config.sample.steps},
        {"eta", config.sample.eta},
        {"guidance", config.sample.guidance},
        {"smooth_sigma", config.sample.smooth_sigma.value_or(model.meta.smooth_sigma)},
        {"foot_lock", config.sample.foot_lock},
        {"root_follow", config.sample.foot_lock && config.sample.root_follow},
        {"lock_contacts", !config.sample.foot_lock                                       ? "none"
                          : model.meta.contact_channels > 0 && config.sample.predicted_contacts ? "predicted"
                                                                                                : "detected"},
        {"sample_seed", config.sample.seed},
        {"sample_rows", "motion i (in the order of label_groups, chunks of at most " + std::to_string(config.batch) + ") draws the noise stream (sample_seed, i)"},
        {"seed", config.seed},
        {"batch", config.batch},
        {"frames", data.window},
        {"kid_subsets", config.kid_subsets},
        {"kid_subset_size", config.kid_subset_size},
        {"k", config.k},
        {"diversity_size", config.diversity_size},
        {"smoothness_alpha", config.smoothness_alpha},
        {"contact", {{"toe_max_height_m", config.contact.max_height},
                     {"toe_max_vertical_speed_m_per_s", config.contact.max_vertical_speed},
                     {"skate_speed_m_per_s", config.contact.skate_speed}}},
        {"low_foot_height", config.low_height},
        {"precision", precision_name(config.sample.precision)},
        {"label_groups", label_counts},
        {"model_representation", representation_name(meta.representation)},
        {"model_objective", objective_name(meta.objective)},
        {"model_step", meta.step},
        {"model_label_fields", meta.label_fields},
        {"real_train_windows", n_real},
        {"test_windows", static_cast<int64_t>(test_idx.size())},
    };
    nlohmann::json heads = nlohmann::json::array();
    for (const auto& h : evaluator.heads) heads.push_back({{"name", h.name()}, {"classes", h.classes.size()}});
    nlohmann::json ev = {{"heads", heads}, {"feature_dim", evaluator.net.feature_dim}, {"train", evaluator.train_info}};
    if (!unconditioned_heads.empty())
        ev["accuracy_note"] = "the model is not conditioned on the fields of these heads, so they have no accuracy on samples: " +
                              nlohmann::json(unconditioned_heads).dump();
    return {{"format", "vmdm.eval"},
            {"settings", settings},
            {"model", model_m.to_json()},
            {"real", real_m.to_json()},
            {"reference", test_m.to_json()},
            {"by_label", by_label},
            {"evaluator", ev},
            {"timings", {{"sample_seconds", sample_seconds},
                         {"seconds_per_motion", sample_seconds / static_cast<double>(config.num)},
                         {"metric_seconds", metric_seconds},
                         {"total_seconds", seconds_since(t_start)}}}};
}

std::string format_eval_table(const nlohmann::json& r) {
    auto cell = [](const nlohmann::json& v, const char* fmt) {
        if (v.is_null()) return std::string("-");
        char buf[64];
        std::snprintf(buf, sizeof buf, fmt, v.get<double>());
        return std::string(buf);
    };
    struct Row {
        const char* key;
        const char* name;
        const char* fmt;
    };
    const Row rows[] = {{"fid", "FID (lower is better)", "%.4f"},
                        {"kid", "KID (lower is better)", "%.5f"},
                        {"precision", "precision", "%.3f"},
                        {"recall", "recall", "%.3f"},
                        {"diversity", "diversity", "%.4f"},
                        {"smoothness", "smoothness, positions", "%.4f"},
                        {"smoothness_features", "smoothness, features", "%.4f"},
                        {"foot_skating", "foot skating (m/s)", "%.4f"},
                        {"skate_ratio", "skate ratio", "%.3f"},
                        {"contact_fraction", "toe contact fraction", "%.3f"},
                        {"low_foot_speed", "low-foot speed (m/s)", "%.4f"},
                        {"acceleration", "joint accel. (m/s^2)", "%.3f"}};
    std::ostringstream out;
    const auto& s = r.at("settings");
    char line[256];
    std::snprintf(line, sizeof line, "%-24s %12s %14s %12s\n", "metric", "model", "real floor", "test split");
    out << line;
    out << std::string(65, '-') << "\n";
    for (const auto& row : rows) {
        // FID, KID, precision and recall compare a set with the test split; the test split itself has none.
        const bool set_level = std::string(row.key) != "fid" && std::string(row.key) != "kid" &&
                               std::string(row.key) != "precision" && std::string(row.key) != "recall";
        std::snprintf(line, sizeof line, "%-24s %12s %14s %12s\n", row.name, cell(r["model"][row.key], row.fmt).c_str(),
                      cell(r["real"][row.key], row.fmt).c_str(), set_level ? cell(r["reference"][row.key], row.fmt).c_str() : "");
        out << line;
    }
    // recognition accuracy, one row per evaluator head
    const nlohmann::json real_heads = r["real"].value("accuracy_by_head", nlohmann::json::object());  // kept alive for items()
    for (const auto& [head, value] : real_heads.items()) {
        auto pick = [&](const char* column) {
            const auto& by = r[column].value("accuracy_by_head", nlohmann::json::object());
            return by.contains(head) ? cell(by[head], "%.3f") : std::string("-");
        };
        const std::string name = "recognition acc. " + head;
        std::snprintf(line, sizeof line, "%-24s %12s %14s %12s\n", name.c_str(), pick("model").c_str(), pick("real").c_str(),
                      pick("reference").c_str());
        out << line;
    }
    out << std::string(65, '-') << "\n";
    if (r.contains("by_label") && r["by_label"].is_object()) {
        const auto& b = r["by_label"];
        std::snprintf(line, sizeof line, "%-14s %11s %13s %15s %15s %15s %15s\n", ("by " + b["field"].get<std::string>()).c_str(),
                      "n", "accuracy", "skating m/s", "stance drift", "pelvis p50", "pelvis p90");
        out << line << std::string(103, '-') << "\n";
        auto pair = [&](const nlohmann::json& row, const char* key, const char* fmt) {
            auto one = [&](const char* col) { return row[col].contains(key) ? cell(row[col][key], fmt) : std::string("-"); };
            return one("model") + "/" + one("real");
        };
        for (const auto& row : b["labels"]) {
            const std::string n = std::to_string(row["model"]["count"].get<int64_t>()) + "/" + std::to_string(row["real"]["count"].get<int64_t>());
            std::snprintf(line, sizeof line, "%-14s %11s %13s %15s %15s %15s %15s\n", row["label"].get<std::string>().substr(0, 14).c_str(),
                          n.c_str(), pair(row, "accuracy", "%.2f").c_str(), pair(row, "foot_skating", "%.3f").c_str(),
                          pair(row, "stance_drift", "%.3f").c_str(), pair(row, "pelvis_speed_p50", "%.2f").c_str(),
                          pair(row, "pelvis_speed_p90", "%.2f").c_str());
            out << line;
        }
        out << "(model/real: generated motions with that label / the test split's windows with it)\n";
        out << std::string(103, '-') << "\n";
    }
    out << "model: " << s["num"] << " samples (" << s["model_representation"].get<std::string>() << ", "
        << s["model_objective"].get<std::string>() << ", step " << s["model_step"] << "), sampler "
        << s["sampler"].get<std::string>() << " " << s["steps"] << " steps, guidance " << s["guidance"] << ", smoothing sigma "
        << s["smooth_sigma"] << ", seed " << s["sample_seed"] << " (row i: motion i); vs " << s["test_windows"] << " test windows\n";
    out << "real floor: " << s["real_train_windows"] << " train windows vs the same test windows (accuracy: the test windows)\n";
    out << "KID over " << s["kid_subsets"] << " subsets of up to " << s["kid_subset_size"] << "; k = " << s["k"]
        << "; diversity S_d = " << s["diversity_size"] << "; smoothness alpha = " << s["smoothness_alpha"]
        << "; seed " << s["seed"] << "\n";
    const auto& c = s["contact"];
    out << "foot skating: toe speed in contact frames (toe < " << c["toe_max_height_m"] << " m and vertical speed < "
        << c["toe_max_vertical_speed_m_per_s"] << " m/s); skate ratio: share of them faster than " << c["skate_speed_m_per_s"]
        << " m/s; low-foot speed: the earlier measure (feet below " << s["low_foot_height"] << " m)\n";
    const auto& e = r.at("evaluator");
    out << "evaluator heads:";
    for (const auto& h : e["heads"]) out << " " << h["name"].get<std::string>() << " (" << h["classes"] << " classes)";
    const nlohmann::json trained_heads = e["train"].value("heads", nlohmann::json::array());
    for (const auto& h : trained_heads)
        if (!h["test_accuracy"].is_null())
            out << "; " << h["name"].get<std::string>() << " test accuracy " << cell(h["test_accuracy"], "%.3f") << " (chance "
                << cell(h["chance_uniform"], "%.3f") << ", majority " << cell(h["chance_majority"], "%.3f") << ")";
    out << "\n";
    if (e.contains("accuracy_note")) out << "note: " << e["accuracy_note"].get<std::string>() << "\n";
    const auto& t = r.at("timings");
    std::snprintf(line, sizeof line, "time: sampling %.1f s (%.3f s/motion), metrics %.1f s\n", t["sample_seconds"].get<double>(),
                  t["seconds_per_motion"].get<double>(), t["metric_seconds"].get<double>());
    out << line;
    return out.str();
}

}  // namespace vmdm
