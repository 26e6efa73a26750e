// What a checkpoint says about its model, without LibTorch: the named options (representation,
// objective, loss weighting), the network config and the model meta data, with their JSON forms.
// Kept torch-free so that the parsing of checkpoint meta data, which comes from files users
// download, can be fuzzed on its own (cpp/fuzz). model.h, denoiser.h, representations.h and
// schedule.h include it.
#pragma once
#include <cstdint>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <vector>

namespace vmdm {

class Skeleton;

// ---- named options ----
enum class Representation { JP, RP6JR, RPQJR, RPAJR, RPEJR, RPMJR };
const std::vector<Representation>& all_representations();
std::string representation_name(Representation rep);  // "jp", "rp6jr", ...
// Accepts any case ("RP6JR" or "rp6jr"); throws std::invalid_argument listing the valid names.
Representation representation_from_name(const std::string& name);

enum class Objective { V, X0, Eps };
std::string objective_name(Objective o);            // "v", "x0", "eps"
Objective objective_from_name(const std::string&);  // throws std::invalid_argument listing the names

// Per-timestep weight of the objective's MSE (see schedule.h).
enum class LossWeighting { Paper, None, MinSnr };
std::string loss_weighting_name(LossWeighting w);
LossWeighting loss_weighting_from_name(const std::string&);

// ---- checkpoint format ----
inline constexpr int kCheckpointFormatVersion = 2;
inline constexpr int kOldestCheckpointFormatVersion = 1;  // still read (no checksum to check)

// A checkpoint that cannot be used: missing, truncated, not a vMDM checkpoint, or another format version.
class CheckpointError : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

// Limits on what meta data may ask for, checked by from_json before any network is built (a
// hostile file could otherwise make the loader allocate terabytes): every size >= 1 (label sizes
// >= 0), at most kMaxMetaDim; heads divide latent; at most kMaxMetaParameters weights in all;
// train_config nested at most kMaxMetaNesting deep.
inline constexpr int64_t kMaxMetaDim = int64_t{1} << 20;
inline constexpr int64_t kMaxMetaParameters = int64_t{1} << 30;
inline constexpr size_t kMaxMetaNesting = 64;  // levels of train_config

struct DenoiserConfig {
    int64_t feature_dim = 0;
    int64_t latent = 256;
    int64_t layers = 4;
    int64_t ffn = 512;
    int64_t heads = 4;
    double dropout = 0.1;
    int64_t max_frames = 1024;
    std::vector<int64_t> label_sizes;  // classes per label field (0 fields = unconditional)

    // "paper" 512/8/1024/4, "cpu" 256/4/512/4, "tiny" 64/2/128/2 (tests). Throws on other names.
    static DenoiserConfig preset(const std::string& name);
    nlohmann::json to_json() const;
    // Throws std::invalid_argument naming the field that is missing, of the wrong type or out of range.
    static DenoiserConfig from_json(const nlohmann::json& j);
};

struct ModelMeta {
    Representation representation = Representation::JP;
    Objective objective = Objective::V;
    LossWeighting weighting = LossWeighting::Paper;
    std::string skeleton = "smpl24";  // "smpl24" or "humanml22"
    int64_t window = 64;
    double fps = 30.0;
    double cond_dropout = 0.1;
    std::vector<std::string> label_fields;               // e.g. {"content", "style"}
    std::vector<std::vector<std::string>> vocabularies;  // per field, index = class id
    DenoiserConfig net;
    nlohmann::json train_config;  // as given to the trainer
    int64_t step = 0;
    // Sampling's default Gaussian filter sigma in frames (0 = none), chosen per model by evaluation
    // (`vmdm export --smooth`); the paper's 1 is meant for the jitter of v models.
    double smooth_sigma = 1.0;
    // Foot-contact channels after the representation's features (0 or 4: left/right ankle and toe,
    // 1 = in contact, as `vmdm prepare` stores them), trained as extra features; sampling returns the
    // predicted contacts, and foot locking follows them when asked (SampleConfig::predicted_contacts).
    // net.feature_dim counts them.
    int64_t contact_channels = 0;

    nlohmann::json to_json() const;
    // Throws std::invalid_argument naming the field that is missing, of the wrong type or out of
    // range, or inconsistent (one vocabulary and one label size per label field).
    static ModelMeta from_json(const nlohmann::json& j);
    const Skeleton& skeleton_ref() const;
    // Class id of a label value; throws std::invalid_argument listing the valid values.
    int64_t label_id(const std::string& field, const std::string& value) const;
};

// The checks a loader makes on the parsed meta JSON of `path` before from_json: an object with
// "format": "vmdm.checkpoint" and an integer "format_version" this build reads. Returns the
// version; throws CheckpointError naming `path` otherwise.
int checkpoint_format_version(const nlohmann::json& meta, const std::string& path);

}  // namespace vmdm
