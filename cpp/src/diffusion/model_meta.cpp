// Checkpoint meta data and its JSON form (see model_meta.h). Plain C++: no LibTorch.
#include "vmdm/diffusion/model_meta.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <limits>

#include "vmdm/geometry/skeleton.h"

namespace vmdm {

// ---------------------------------------------------------------------------------------------
// Named options

const std::vector<Representation>& all_representations() {
    static const std::vector<Representation> all = {Representation::JP,    Representation::RP6JR,
                                                    Representation::RPQJR, Representation::RPAJR,
                                                    Representation::RPEJR, Representation::RPMJR};
    return all;
}

std::string representation_name(Representation rep) {
    switch (rep) {
        case Representation::JP: return "jp";
        case Representation::RP6JR: return "rp6jr";
        case Representation::RPQJR: return "rpqjr";
        case Representation::RPAJR: return "rpajr";
        case Representation::RPEJR: return "rpejr";
        case Representation::RPMJR: return "rpmjr";
    }
    return "";
}

Representation representation_from_name(const std::string& name) {
    std::string lower = name;
    std::transform(lower.begin(), lower.end(), lower.begin(), [](unsigned char c) { return std::tolower(c); });
    for (auto rep : all_representations())
        if (representation_name(rep) == lower) return rep;
    throw std::invalid_argument("unknown representation '" + name + "'; expected one of jp, rp6jr, rpqjr, rpajr, rpejr, rpmjr");
}

std::string objective_name(Objective o) {
    switch (o) {
        case Objective::V: return "v";
        case Objective::X0: return "x0";
        case Objective::Eps: return "eps";
    }
    return "";
}

Objective objective_from_name(const std::string& n) {
    if (n == "v") return Objective::V;
    if (n == "x0" || n == "x_start" || n == "sample") return Objective::X0;
    if (n == "eps" || n == "epsilon" || n == "noise") return Objective::Eps;
    throw std::invalid_argument("unknown objective '" + n + "'; expected v (vMDM), x0 (MDM) or eps");
}

std::string loss_weighting_name(LossWeighting w) {
    switch (w) {
        case LossWeighting::Paper: return "paper";
        case LossWeighting::None: return "none";
        case LossWeighting::MinSnr: return "min-snr";
    }
    return "";
}

LossWeighting loss_weighting_from_name(const std::string& n) {
    if (n == "paper") return LossWeighting::Paper;
    if (n == "none") return LossWeighting::None;
    if (n == "min-snr" || n == "snr") return LossWeighting::MinSnr;
    throw std::invalid_argument("unknown loss weighting '" + n + "'; expected paper, none or min-snr");
}

// ---------------------------------------------------------------------------------------------
// Typed access to JSON fields, with messages naming the field

namespace {

using nlohmann::json;

[[noreturn]] void bad(const std::string& field, const std::string& what) { throw std::invalid_argument(field + ": " + what); }

// A value for a message, shortened (a hostile file may hold megabytes in one field).
std::string shown(const json& v) {
    std::string s = v.dump();
    return s.size() > 60 ? s.substr(0, 60) + "..." : s;
}

const json& member(const json& j, const std::string& prefix, const char* key) {
    const auto it = j.find(key);
    if (it == j.end()) bad(prefix + key, "missing");
    return *it;
}

int64_t whole_number(const json& v, const std::string& name, int64_t lo, int64_t hi) {
    int64_t x = 0;
    if (v.is_number_unsigned()) {
        if (v.get<uint64_t>() > static_cast<uint64_t>(hi)) bad(name, "expected at most " + std::to_string(hi) + ", got " + shown(v));
        x = static_cast<int64_t>(v.get<uint64_t>());
    } else if (v.is_number_integer()) {
        x = v.get<int64_t>();
    } else if (v.is_number_float()) {
        const double d = v.get<double>();
        if (!(std::isfinite(d) && d == std::floor(d) && std::abs(d) < 9.0e18)) bad(name, "expected a whole number, got " + shown(v));
        x = static_cast<int64_t>(d);
    } else {
        bad(name, "expected a whole number, got " + shown(v));
    }
    if (x < lo || x > hi)
        bad(name, "expected a whole number from " + std::to_string(lo) + " to " + std::to_string(hi) + ", got " + std::to_string(x));
    return x;
}

double real_number(const json& v, const std::string& name, double lo, double hi) {
    if (!v.is_number()) bad(name, "expected a number, got " + shown(v));
    const double d = v.get<double>();
    if (!(std::isfinite(d) && d >= lo && d <= hi))
        bad(name, "expected a number from " + json(lo).dump() + " to " + json(hi).dump() + ", got " + shown(v));
    return d;
}

std::string text(const json& v, const std::string& name) {
    if (!v.is_string()) bad(name, "expected a string, got " + shown(v));
    return v.get<std::string>();
}

std::vector<std::string> texts(const json& v, const std::string& name) {
    if (!v.is_array()) bad(name, "expected a list of strings, got " + shown(v));
    std::vector<std::string> out;
    for (size_t i = 0; i < v.size(); ++i) out.push_back(text(v[i], name + "[" + std::to_string(i) + "]"));
    return out;
}

// Nesting depth of a JSON value, without recursion (copying or printing a value recurses, so a
// deeply nested one from a file could overflow the stack later).
size_t nesting_depth(const json& v) {
    size_t deepest = 0;
    std::vector<std::pair<const json*, size_t>> todo = {{&v, 1}};
    while (!todo.empty()) {
        const auto [x, d] = todo.back();
        todo.pop_back();
        deepest = std::max(deepest, d);
        if (x->is_structured())
            for (const auto& child : *x) todo.push_back({&child, d + 1});
    }
    return deepest;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// DenoiserConfig

DenoiserConfig DenoiserConfig::preset(const std::string& name) {
    DenoiserConfig c;
    if (name == "paper") c.latent = 512, c.layers = 8, c.ffn = 1024, c.heads = 4;
    else if (name == "cpu") c.latent = 256, c.layers = 4, c.ffn = 512, c.heads = 4;
    else if (name == "tiny") c.latent = 64, c.layers = 2, c.ffn = 128, c.heads = 2;
    else throw std::invalid_argument("unknown model preset '" + name + "'; expected paper, cpu or tiny");
    return c;
}

nlohmann::json DenoiserConfig::to_json() const {
    return {{"feature_dim", feature_dim}, {"latent", latent}, {"layers", layers}, {"ffn", ffn}, {"heads", heads},
            {"dropout", dropout}, {"max_frames", max_frames}, {"label_sizes", label_sizes}};
}

DenoiserConfig DenoiserConfig::from_json(const nlohmann::json& j) {
    const std::string p = "net.";
    if (!j.is_object()) bad("net", "expected an object, got " + shown(j));
    DenoiserConfig c;
    c.feature_dim = whole_number(member(j, p, "feature_dim"), p + "feature_dim", 1, kMaxMetaDim);
    c.latent = whole_number(member(j, p, "latent"), p + "latent", 1, kMaxMetaDim);
    c.layers = whole_number(member(j, p, "layers"), p + "layers", 1, 1024);
    c.ffn = whole_number(member(j, p, "ffn"), p + "ffn", 1, kMaxMetaDim);
    c.heads = whole_number(member(j, p, "heads"), p + "heads", 1, c.latent);
    if (c.latent % c.heads != 0)
        bad(p + "heads", "expected a divisor of latent (" + std::to_string(c.latent) + "), got " + std::to_string(c.heads));
    c.dropout = real_number(member(j, p, "dropout"), p + "dropout", 0.0, 1.0);
    c.max_frames = j.contains("max_frames") ? whole_number(j["max_frames"], p + "max_frames", 1, kMaxMetaDim) : int64_t{1024};
    const json& sizes = member(j, p, "label_sizes");
    if (!sizes.is_array()) bad(p + "label_sizes", "expected a list of whole numbers, got " + shown(sizes));
    if (sizes.size() > 1024) bad(p + "label_sizes", "expected at most 1024 label fields, got " + std::to_string(sizes.size()));
    for (size_t i = 0; i < sizes.size(); ++i)
        c.label_sizes.push_back(whole_number(sizes[i], p + "label_sizes[" + std::to_string(i) + "]", 0, kMaxMetaDim));
    // weights the network would allocate (float64 arithmetic: no overflow), before anything is built
    const double L = static_cast<double>(c.latent);
    double params = c.layers * (4 * L * L + 2 * L * c.ffn) + 2 * L * c.feature_dim + L * c.max_frames + 2 * L * L;
    for (auto n : c.label_sizes) params += L * (n + 1);
    if (params > static_cast<double>(kMaxMetaParameters))
        bad("net", "expected a network of at most " + std::to_string(kMaxMetaParameters) + " weights, got about " +
                       json(params).dump());
    return c;
}

// ---------------------------------------------------------------------------------------------
// ModelMeta

nlohmann::json ModelMeta::to_json() const {
    return {{"format", "vmdm.checkpoint"},
            {"format_version", kCheckpointFormatVersion},
            {"representation", representation_name(representation)},
            {"objective", objective_name(objective)},
            {"loss_weighting", loss_weighting_name(weighting)},
            {"skeleton", skeleton},
            {"window", window},
            {"fps", fps},
            {"cond_dropout", cond_dropout},
            {"label_fields", label_fields},
            {"vocabularies", vocabularies},
            {"net", net.to_json()},
            {"train_config", train_config},
            {"step", step},
            {"smooth_sigma", smooth_sigma},
            {"contact_channels", contact_channels}};
}

ModelMeta ModelMeta::from_json(const nlohmann::json& j) {
    if (!j.is_object()) bad("meta", "expected an object, got " + shown(j));
    ModelMeta m;
    m.representation = representation_from_name(text(member(j, "", "representation"), "representation"));
    m.objective = objective_from_name(text(member(j, "", "objective"), "objective"));
    m.weighting = loss_weighting_from_name(text(member(j, "", "loss_weighting"), "loss_weighting"));
    m.skeleton = text(member(j, "", "skeleton"), "skeleton");
    if (m.skeleton != "smpl24" && m.skeleton != "humanml22")
        bad("skeleton", "expected smpl24 or humanml22, got " + shown(j["skeleton"]));
    m.window = whole_number(member(j, "", "window"), "window", 1, kMaxMetaDim);
    m.fps = real_number(member(j, "", "fps"), "fps", 1e-3, 1e4);
    m.cond_dropout = real_number(member(j, "", "cond_dropout"), "cond_dropout", 0.0, 1.0);
    m.label_fields = texts(member(j, "", "label_fields"), "label_fields");
    const json& vocab = member(j, "", "vocabularies");
    if (!vocab.is_array()) bad("vocabularies", "expected a list of lists of strings, got " + shown(vocab));
    for (size_t k = 0; k < vocab.size(); ++k) m.vocabularies.push_back(texts(vocab[k], "vocabularies[" + std::to_string(k) + "]"));
    if (m.vocabularies.size() != m.label_fields.size())
        bad("vocabularies", "expected one vocabulary per label field (" + std::to_string(m.label_fields.size()) + "), got " +
                                std::to_string(m.vocabularies.size()));
    m.net = DenoiserConfig::from_json(member(j, "", "net"));
    if (m.net.label_sizes.size() != m.label_fields.size())
        bad("net.label_sizes", "expected one size per label field (" + std::to_string(m.label_fields.size()) + "), got " +
                                   std::to_string(m.net.label_sizes.size()));
    if (j.contains("train_config")) {
        if (nesting_depth(j["train_config"]) > kMaxMetaNesting)
            bad("train_config", "expected at most " + std::to_string(kMaxMetaNesting) + " levels of nesting");
        m.train_config = j["train_config"];
    } else {
        m.train_config = nlohmann::json::object();
    }
    m.step = j.contains("step") ? whole_number(j["step"], "step", 0, std::numeric_limits<int64_t>::max()) : int64_t{0};
    // checkpoints from before it was stored were all sampled with the paper's sigma 1
    m.smooth_sigma = j.contains("smooth_sigma") ? real_number(j["smooth_sigma"], "smooth_sigma", 0.0, 1e4) : 1.0;
    m.contact_channels = j.contains("contact_channels") ? whole_number(j["contact_channels"], "contact_channels", 0, 4) : int64_t{0};
    if (m.contact_channels != 0 && m.contact_channels != 4) bad("contact_channels", "expected 0 or 4, got " + shown(j["contact_channels"]));
    if (m.contact_channels >= m.net.feature_dim) bad("contact_channels", "expected fewer than net.feature_dim");
    return m;
}

const Skeleton& ModelMeta::skeleton_ref() const {
    return Skeleton::by_name(skeleton);
}

int64_t ModelMeta::label_id(const std::string& field, const std::string& value) const {
    for (size_t k = 0; k < label_fields.size(); ++k) {
        if (label_fields[k] != field) continue;
        if (k >= vocabularies.size()) break;  // inconsistent meta made in code: no vocabulary to look in
        for (size_t i = 0; i < vocabularies[k].size(); ++i)
            if (vocabularies[k][i] == value) return static_cast<int64_t>(i);
        if (value == "none" || value.empty()) return -1;  // "no label" for this field
        std::string valid;
        for (const auto& v : vocabularies[k]) valid += (valid.empty() ? "" : ", ") + v;
        throw std::invalid_argument("unknown " + field + " '" + value + "'; this model knows: " + valid + " (or none)");
    }
    std::string fields;
    for (const auto& f : label_fields) fields += (fields.empty() ? "" : ", ") + f;
    throw std::invalid_argument("this model has no label field '" + field + "'" +
                                (fields.empty() ? std::string(" (it is unconditional)") : "; its fields are: " + fields));
}

int checkpoint_format_version(const nlohmann::json& j, const std::string& path) {
    if (!j.is_object()) throw CheckpointError(path + ": not a vMDM checkpoint (its meta data is not a JSON object)");
    const auto format = j.find("format");
    if (format == j.end() || !format->is_string() || format->get<std::string>() != "vmdm.checkpoint")
        throw CheckpointError(path + ": not a vMDM checkpoint");
    const auto v = j.find("format_version");
    int version = -1;
    if (v != j.end() && v->is_number_integer() && v->get<int64_t>() >= -1000000 && v->get<int64_t>() <= 1000000)
        version = static_cast<int>(v->get<int64_t>());
    if (version < kOldestCheckpointFormatVersion || version > kCheckpointFormatVersion)
        throw CheckpointError(path + ": checkpoint format version " +
                              (v == j.end() ? std::string("missing") : shown(*v)) +
                              ", this build reads version " + std::to_string(kOldestCheckpointFormatVersion) + " to " +
                              std::to_string(kCheckpointFormatVersion) + " (retrain or use the matching vMDM version)");
    return version;
}

}  // namespace vmdm
