#include "vmdm/diffusion/model.h"

#include "vmdm/io/atomic_file.h"

#include <ATen/core/grad_mode.h>  // at::NoGradGuard (not reached through ATen.h in LibTorch 2.x)
#include <torch/serialize.h>
#include <zlib.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>

namespace vmdm {

// ModelMeta::to_json, from_json, skeleton_ref and label_id: model_meta.cpp (torch-free).

MotionModel::MotionModel(ModelMeta m, at::Tensor mu, at::Tensor sd)
    : meta(std::move(m)), net(std::make_unique<Denoiser>(meta.net)), schedule(1000), mean(std::move(mu)), std(std::move(sd)) {}

at::Tensor MotionModel::normalize(const at::Tensor& x) const { return (x - mean.to(x.options())) / std.to(x.options()); }
at::Tensor MotionModel::denormalize(const at::Tensor& x) const { return x * std.to(x.options()) + mean.to(x.options()); }

void MotionModel::to(const at::Device& device) {
    net->to(device);
    mean = mean.to(device);
    std = std.to(device);
}

std::unique_ptr<MotionModel> with_contact_channels(const MotionModel& model, const at::Tensor& extra_mean,
                                                   const at::Tensor& extra_std) {
    if (model.meta.contact_channels != 0) throw std::invalid_argument("with_contact_channels: the model has contact channels already");
    const int64_t F = model.meta.net.feature_dim, C = extra_mean.numel();
    ModelMeta meta = model.meta;
    meta.net.feature_dim = F + C;
    meta.contact_channels = C;
    const auto cpu = [](const at::Tensor& t) { return t.detach().to(at::kCPU, at::kFloat); };
    auto wide = std::make_unique<MotionModel>(meta, at::cat({cpu(model.mean), cpu(extra_mean)}),
                                              at::cat({cpu(model.std), cpu(extra_std)}));
    // The same network but for the input's columns and the output's rows (registration order):
    // each old tensor goes into the leading block of the new one, the rest is zero.
    at::NoGradGuard no_grad;
    const auto from = model.net->parameters();
    auto to = wide->net->parameters();
    for (size_t i = 0; i < to.size(); ++i) {
        auto block = to[i];
        block.zero_();
        for (int64_t d = 0; d < block.dim(); ++d) block = block.narrow(d, 0, from[i].size(d));
        block.copy_(from[i]);
    }
    return wide;
}

std::string content_checksum(const std::string& text, const std::vector<at::Tensor>& tensors) {
    uLong crc = crc32(0L, Z_NULL, 0);
    auto feed = [&](const unsigned char* p, size_t n) {
        while (n > 0) {  // zlib takes 32-bit lengths
            const uInt chunk = static_cast<uInt>(std::min<size_t>(n, 1u << 30));
            crc = crc32(crc, p, chunk);
            p += chunk;
            n -= chunk;
        }
    };
    feed(reinterpret_cast<const unsigned char*>(text.data()), text.size());
    for (const auto& t : tensors) {
        const auto c = t.detach().cpu().contiguous();
        feed(static_cast<const unsigned char*>(c.data_ptr()), c.nbytes());
    }
    char buf[16];
    std::snprintf(buf, sizeof buf, "%08lx", static_cast<unsigned long>(crc));
    return std::string("crc32:") + buf;
}

namespace {
std::string model_checksum(const std::string& meta_text, const MotionModel& m) {
    auto tensors = m.net->parameters();  // in registration order, as saved
    tensors.insert(tensors.begin(), {m.mean, m.std});
    return content_checksum(meta_text, tensors);
}
}  // namespace

void MotionModel::save(const std::string& path, const std::function<void(torch::serialize::OutputArchive&)>& extra) const {
    torch::serialize::OutputArchive archive;
    const std::string meta_text = meta.to_json().dump();
    archive.write("meta", c10::IValue(meta_text));
    archive.write("checksum", c10::IValue(model_checksum(meta_text, *this)));
    archive.write("mean", mean.cpu());
    archive.write("std", std.cpu());
    torch::serialize::OutputArchive weights;
    net->save(weights);
    archive.write("model", weights);
    if (extra) extra(archive);
    write_stream_atomically(path, [&](const ByteSink& sink) { archive.save_to(sink); });
}

namespace {
ModelMeta parse_meta(torch::serialize::InputArchive& archive, const std::string& path, std::string* meta_text = nullptr,
                     int* format_version = nullptr) {
    c10::IValue meta_value;
    if (!archive.try_read("meta", meta_value) || !meta_value.isString())
        throw CheckpointError(path + ": not a vMDM checkpoint (no meta entry)");
    nlohmann::json j;
    try {
        j = nlohmann::json::parse(meta_value.toStringRef());
    } catch (const std::exception& e) {
        throw CheckpointError(path + ": corrupt checkpoint meta: " + e.what());
    }
    const int version = checkpoint_format_version(j, path);  // format and version (model_meta.cpp)
    if (meta_text) *meta_text = meta_value.toStringRef();
    if (format_version) *format_version = version;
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

void write_tensor_list(torch::serialize::OutputArchive& archive, const std::string& key, const std::vector<at::Tensor>& tensors) {
    torch::serialize::OutputArchive list;
    for (size_t i = 0; i < tensors.size(); ++i) list.write(std::to_string(i), tensors[i].cpu());
    archive.write(key, list);
}

std::vector<at::Tensor> read_tensor_list(torch::serialize::InputArchive& list) {
    std::vector<at::Tensor> out;
    for (size_t i = 0;; ++i) {
        at::Tensor t;
        if (!list.try_read(std::to_string(i), t)) break;
        out.push_back(t);
    }
    return out;
}

std::vector<at::Tensor> read_train_weights(torch::serialize::InputArchive& archive) {
    torch::serialize::InputArchive weights;
    if (!archive.try_read("train_weights", weights)) return {};
    return read_tensor_list(weights);
}

void write_extra_averages(torch::serialize::OutputArchive& archive, const std::vector<WeightAverage>& averages) {
    torch::serialize::OutputArchive entry;
    std::vector<double> decays;
    for (size_t k = 0; k < averages.size(); ++k) {
        decays.push_back(averages[k].decay);
        write_tensor_list(entry, std::to_string(k), averages[k].weights);
    }
    entry.write("decays", at::tensor(decays, at::kDouble));
    archive.write("ema_also", entry);
}

std::vector<WeightAverage> read_extra_averages(torch::serialize::InputArchive& archive) {
    std::vector<WeightAverage> out;
    torch::serialize::InputArchive entry;
    if (!archive.try_read("ema_also", entry)) return out;
    at::Tensor decays;
    if (!entry.try_read("decays", decays)) throw CheckpointError("the ema_also entry has no decays");
    decays = decays.to(at::kDouble).contiguous();
    for (int64_t k = 0; k < decays.numel(); ++k) {
        torch::serialize::InputArchive weights;
        if (!entry.try_read(std::to_string(k), weights))
            throw CheckpointError("the ema_also entry lists " + std::to_string(decays.numel()) + " decays but lacks average " + std::to_string(k));
        out.push_back({decays[k].item<double>(), read_tensor_list(weights)});
    }
    return out;
}

ModelMeta MotionModel::read_meta(const std::string& path) {
    torch::serialize::InputArchive archive;
    open_archive(archive, path);
    return parse_meta(archive, path);
}

std::unique_ptr<MotionModel> MotionModel::load(const std::string& path, const at::Device& device,
                                               const std::function<void(torch::serialize::InputArchive&)>& extra) {
    torch::serialize::InputArchive archive;
    open_archive(archive, path);
    std::string meta_text;
    int version = 0;
    auto meta = parse_meta(archive, path, &meta_text, &version);
    try {
        at::Tensor mean, std;
        archive.read("mean", mean);
        archive.read("std", std);
        auto model = std::make_unique<MotionModel>(meta, mean, std);
        torch::serialize::InputArchive weights;
        archive.read("model", weights);
        model->net->load(weights);
        model->file_format_version = version;
        if (version >= 2) {
            c10::IValue stored;
            if (!archive.try_read("checksum", stored) || !stored.isString())
                throw CheckpointError(path + ": checkpoint has no checksum entry (format version " + std::to_string(version) +
                                      " requires one): the file was altered or is incomplete");
            const std::string actual = model_checksum(meta_text, *model);
            if (stored.toStringRef() != actual)
                throw CheckpointError(path + ": checkpoint checksum mismatch (stored " + stored.toStringRef() + ", content " +
                                      actual + "): the file is corrupt or was edited");
        }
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
