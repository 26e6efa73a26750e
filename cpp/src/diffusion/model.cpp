#include "vmdm/diffusion/model.h"

#include "vmdm/io/atomic_file.h"

#include <torch/serialize.h>

#include <filesystem>
#include <fstream>

namespace vmdm {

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
            {"step", step}};
}

ModelMeta ModelMeta::from_json(const nlohmann::json& j) {
    ModelMeta m;
    m.representation = representation_from_name(j.at("representation"));
    m.objective = objective_from_name(j.at("objective"));
    m.weighting = loss_weighting_from_name(j.at("loss_weighting"));
    m.skeleton = j.at("skeleton");
    m.window = j.at("window");
    m.fps = j.at("fps");
    m.cond_dropout = j.at("cond_dropout");
    m.label_fields = j.at("label_fields").get<std::vector<std::string>>();
    m.vocabularies = j.at("vocabularies").get<std::vector<std::vector<std::string>>>();
    m.net = DenoiserConfig::from_json(j.at("net"));
    m.train_config = j.value("train_config", nlohmann::json::object());
    m.step = j.value("step", int64_t{0});
    return m;
}

const Skeleton& ModelMeta::skeleton_ref() const {
    return skeleton == "humanml22" ? Skeleton::humanml22() : Skeleton::smpl24();
}

int64_t ModelMeta::label_id(const std::string& field, const std::string& value) const {
    for (size_t k = 0; k < label_fields.size(); ++k) {
        if (label_fields[k] != field) continue;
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

MotionModel::MotionModel(ModelMeta m, at::Tensor mu, at::Tensor sd)
    : meta(std::move(m)), net(std::make_unique<Denoiser>(meta.net)), schedule(1000), mean(std::move(mu)), std(std::move(sd)) {}

at::Tensor MotionModel::normalize(const at::Tensor& x) const { return (x - mean.to(x.options())) / std.to(x.options()); }
at::Tensor MotionModel::denormalize(const at::Tensor& x) const { return x * std.to(x.options()) + mean.to(x.options()); }

void MotionModel::to(const at::Device& device) {
    net->to(device);
    mean = mean.to(device);
    std = std.to(device);
}

void MotionModel::save(const std::string& path, const std::function<void(torch::serialize::OutputArchive&)>& extra) const {
    torch::serialize::OutputArchive archive;
    archive.write("meta", c10::IValue(meta.to_json().dump()));
    archive.write("mean", mean.cpu());
    archive.write("std", std.cpu());
    torch::serialize::OutputArchive weights;
    net->save(weights);
    archive.write("model", weights);
    if (extra) extra(archive);
    write_file_atomically(path, [&](const std::string& tmp) { archive.save_to(tmp); });
}

namespace {
ModelMeta parse_meta(torch::serialize::InputArchive& archive, const std::string& path) {
    c10::IValue meta_value;
    if (!archive.try_read("meta", meta_value) || !meta_value.isString())
        throw CheckpointError(path + ": not a vMDM checkpoint (no meta entry)");
    nlohmann::json j;
    try {
        j = nlohmann::json::parse(meta_value.toStringRef());
    } catch (const std::exception& e) {
        throw CheckpointError(path + ": corrupt checkpoint meta: " + e.what());
    }
    if (j.value("format", "") != "vmdm.checkpoint") throw CheckpointError(path + ": not a vMDM checkpoint");
    const int version = j.value("format_version", -1);
    if (version != kCheckpointFormatVersion)
        throw CheckpointError(path + ": checkpoint format version " + std::to_string(version) + ", this build reads version " +
                              std::to_string(kCheckpointFormatVersion) + " (retrain or use the matching vMDM version)");
    try {
        return ModelMeta::from_json(j);
    } catch (const std::exception& e) {
        throw CheckpointError(path + ": checkpoint meta is incomplete: " + e.what());
    }
}

void open_archive(torch::serialize::InputArchive& archive, const std::string& path) {
    if (!std::filesystem::is_regular_file(path)) throw CheckpointError(path + ": no such checkpoint file");
    try {
        archive.load_from(path);
    } catch (const std::exception& e) {
        throw CheckpointError(path + ": not a readable vMDM checkpoint (truncated or another kind of file)");
    }
}
}  // namespace

ModelMeta MotionModel::read_meta(const std::string& path) {
    torch::serialize::InputArchive archive;
    open_archive(archive, path);
    return parse_meta(archive, path);
}

std::unique_ptr<MotionModel> MotionModel::load(const std::string& path, const at::Device& device,
                                               const std::function<void(torch::serialize::InputArchive&)>& extra) {
    torch::serialize::InputArchive archive;
    open_archive(archive, path);
    auto meta = parse_meta(archive, path);
    try {
        at::Tensor mean, std;
        archive.read("mean", mean);
        archive.read("std", std);
        auto model = std::make_unique<MotionModel>(meta, mean, std);
        torch::serialize::InputArchive weights;
        archive.read("model", weights);
        model->net->load(weights);
        if (extra) extra(archive);
        model->to(device);
        model->net->train(false);
        return model;
    } catch (const CheckpointError&) {
        throw;
    } catch (const std::exception& e) {
        throw CheckpointError(path + ": checkpoint does not match its meta data: " + std::string(e.what()).substr(0, 300));
    }
}

}  // namespace vmdm
