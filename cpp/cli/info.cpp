// vmdm info FILE: what a .npz / .npy / .bvh / .pt checkpoint holds (keys, shapes, fps, vocabularies, window counts).
#include <nlohmann/json.hpp>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <memory>
#include <sstream>

#include "commands.h"
#include "vmdm/diffusion/model.h"
#include "vmdm/io/bvh.h"
#include "vmdm/io/npz.h"

namespace vmdm::cli {

namespace {

std::string shape_text(const std::vector<int64_t>& shape) { return NpyArray{DType::Float32, shape, {}, {}}.shape_string(); }

std::string size_text(uint64_t bytes) {
    char buf[32];
    if (bytes >= (1ull << 30)) std::snprintf(buf, sizeof buf, "%.2f GiB", bytes / double(1ull << 30));
    else if (bytes >= (1ull << 20)) std::snprintf(buf, sizeof buf, "%.1f MiB", bytes / double(1ull << 20));
    else if (bytes >= 1024) std::snprintf(buf, sizeof buf, "%.1f KiB", bytes / 1024.0);
    else std::snprintf(buf, sizeof buf, "%llu B", static_cast<unsigned long long>(bytes));
    return buf;
}

std::string list_text(const std::vector<std::string>& v, size_t max_items = 30) {
    std::string s;
    for (size_t i = 0; i < v.size() && i < max_items; ++i) s += (i ? ", " : "") + v[i];
    if (v.size() > max_items) s += ", ... (" + std::to_string(v.size() - max_items) + " more)";
    return s;
}

void info_npz(const std::string& path) {
    auto entries = list_npz(path);
    std::map<std::string, const NpzEntryInfo*> by_name;
    size_t width = 4;
    for (const auto& e : entries) {
        by_name[e.name] = &e;
        width = std::max(width, e.name.size());
    }
    // small entries worth decoding for the summary
    std::vector<std::string> small;
    for (const auto& e : entries)
        if (e.unreadable.empty() && e.uncompressed_size < (1u << 20) &&
            (e.shape.empty() || e.name.rfind("vocab_", 0) == 0 || e.name == "split" || e.name == "clip_split" ||
             e.name == "lengths" || e.name == "clip_names" || e.name.rfind("label_", 0) == 0))
            small.push_back(e.name);
    NpzFile f = read_npz(path, small);
    std::string format = f.contains("format") ? f.at("format").string_value() : "";
    std::cout << path << ": .npz, " << entries.size() << " entries" << (format.empty() ? "" : ", format " + format) << "\n";
    for (const auto& e : entries) {
        std::printf("  %-*s  %-6s %-20s %s%s\n", static_cast<int>(width), e.name.c_str(), e.descr.c_str(), shape_text(e.shape).c_str(),
                    size_text(e.uncompressed_size).c_str(), e.compressed ? " (deflated)" : "");
        if (!e.unreadable.empty()) std::printf("  %*s  unreadable: %s\n", static_cast<int>(width), "", e.unreadable.c_str());
    }
    auto num = [&](const std::string& k) { return f.contains(k) ? f.at(k).scalar_value() : 0.0; };
    auto str = [&](const std::string& k) { return f.contains(k) && f.at(k).size() == 1 ? f.at(k).string_value() : std::string(); };
    if (format == "vmdm.training-data") {
        const auto* pos = by_name.count("positions") ? by_name["positions"] : nullptr;
        long long N = pos && !pos->shape.empty() ? pos->shape[0] : 0;
        long long test = 0;
        if (f.contains("split"))
            for (double v : f.at("split").to_doubles()) test += v != 0;
        std::cout << "training data: " << N << " windows (" << N - test << " train, " << test << " test) of "
                  << static_cast<long long>(num("window")) << " frames at " << num("fps") << " fps, stride "
                  << static_cast<long long>(num("stride")) << ", skeleton " << str("skeleton") << "\n";
        bool jp_only = by_name.count("poses") && by_name["poses"]->shape.size() == 4 && by_name["poses"]->shape[2] == 0;
        if (jp_only) std::cout << "position-only data (no joint rotations): the jp representation only\n";
        if (f.contains("clip_split")) {
            long long ct = 0;
            auto cs = f.at("clip_split").to_doubles();
            for (double v : cs) ct += v != 0;
            std::cout << "clips: " << cs.size() << " (" << static_cast<long long>(cs.size()) - ct << " train, " << ct << " test)\n";
        }
        for (const auto& name : f.names()) {
            if (name.rfind("vocab_", 0) != 0) continue;
            const auto& v = f.at(name).strings;
            std::string field = name.substr(6);
            std::vector<long long> counts(v.size(), 0);
            if (f.contains("label_" + field))
                for (auto id : f.at("label_" + field).to_int64s())
                    if (id >= 0 && id < static_cast<long long>(v.size())) ++counts[id];
            std::vector<std::string> items;
            for (size_t i = 0; i < v.size(); ++i) items.push_back(v[i] + " " + std::to_string(counts[i]));
            std::cout << "vocab " << field << " (" << v.size() << ", windows per value): " << list_text(items) << "\n";
        }
        std::string meta = str("meta");
        if (!meta.empty()) {
            auto j = nlohmann::json::parse(meta, nullptr, false);
            if (!j.is_discarded()) {
                if (j.contains("sources")) std::cout << "sources: " << j["sources"].dump() << "\n";
                if (j.contains("contact")) std::cout << "contact thresholds: " << j["contact"].dump() << "\n";
                if (j.contains("skipped")) std::cout << "clips skipped when prepared: " << j["skipped"].size() << "\n";
                if (j.contains("command")) std::cout << "command: " << j["command"].get<std::string>() << "\n";
            }
        }
    } else if (format == "vmdm.motion") {
        const auto* p = by_name.count("trans") ? by_name["trans"] : nullptr;
        long long F = p && !p->shape.empty() ? p->shape[0] : 0;
        std::cout << "motion: " << F << " frames at " << num("fps") << " fps (" << (num("fps") > 0 ? F / num("fps") : 0)
                  << " s), skeleton " << str("skeleton") << ", labels " << str("labels") << "\n";
        if (!str("source").empty()) std::cout << "source: " << str("source") << "\n";
    } else if (format == "vmdm.motions") {
        auto lengths = f.contains("lengths") ? f.at("lengths").to_int64s() : std::vector<int64_t>{};
        long long total = 0;
        for (auto n : lengths) total += n;
        std::cout << "motion collection: " << lengths.size() << " clips, " << total << " frames, skeleton " << str("skeleton") << "\n";
    } else if (by_name.count("poses")) {
        double fps = f.contains("mocap_framerate") ? num("mocap_framerate") : f.contains("mocap_frame_rate") ? num("mocap_frame_rate") : 0;
        long long F = by_name["poses"]->shape.empty() ? 0 : by_name["poses"]->shape[0];
        std::cout << "SMPL-style motion (AMASS layout): " << F << " frames";
        if (fps > 0) std::cout << " at " << fps << " fps (" << F / fps << " s)";
        std::cout << "\n";
    }
}

void info_bvh(const std::string& path) {
    SourceMotion m = read_bvh(path);
    const auto& s = m.skeleton;
    std::cout << path << ": BVH, " << s.num_joints() << " joints, " << m.num_frames << " frames at " << m.fps << " fps ("
              << (m.fps > 0 ? m.num_frames / m.fps : 0) << " s)\n";
    if (m.num_frames > 0) {
        auto p = m.world_positions();
        // the root is left out: some files keep it on the floor far from the body (Bandai-Namco's joint_Root)
        const int first = s.num_joints() > 1 ? 1 : 0;
        Eigen::Vector3d lo = p[first], hi = p[first];
        for (int j = first; j < s.num_joints(); ++j) {
            lo = lo.cwiseMin(p[j]);
            hi = hi.cwiseMax(p[j]);
        }
        std::printf("frame 0 body extent without the root (m, after unit detection): x %.3f, y %.3f, z %.3f\n", hi.x() - lo.x(), hi.y() - lo.y(),
                    hi.z() - lo.z());
    }
    std::cout << "joints: " << list_text(s.names, 80) << "\n";
    if (!m.animated_offsets.empty()) std::cout << "every joint has position channels (animated offsets)\n";
}

// Loads the whole checkpoint (so the checksum is checked) and prints what a user picks a model by.
void info_checkpoint(const std::string& path) {
    auto model = MotionModel::load(path);
    const auto& m = model->meta;
    std::cout << path << ": vMDM checkpoint, format version " << model->file_format_version
              << (model->file_format_version >= 2 ? " (checksum verified), " : " (written before checksums: not verified), ")
              << representation_name(m.representation) << "/" << objective_name(m.objective) << ", " << m.step << " steps, "
              << model->net->num_parameters() << " parameters\n";
    std::cout << "skeleton " << m.skeleton << ", window " << m.window << " frames at " << m.fps << " fps\n";
    const double ema = m.train_config.is_object() ? m.train_config.value("ema_decay", 0.0) : 0.0;
    std::string weights = ema > 0 ? "averaged (EMA " + std::to_string(ema).substr(0, 6) + ")" : std::string("as optimised (no EMA)");
    if (m.train_config.is_object() && m.train_config.contains("exported_weights") && m.train_config["exported_weights"].is_string())
        weights = "exported as " + m.train_config["exported_weights"].get<std::string>();  // vmdm export --train-weights / --ema
    std::cout << "sampling smooths with sigma " << m.smooth_sigma << " frames by default; weights " << weights << "\n";
    if (m.label_fields.empty()) std::cout << "unconditional\n";
    for (size_t k = 0; k < m.label_fields.size(); ++k)
        std::cout << m.label_fields[k] << " (" << m.vocabularies[k].size() << "): " << list_text(m.vocabularies[k]) << "\n";
}

}  // namespace

void add_info_command(CLI::App& app) {
    auto path = std::make_shared<std::string>();
    CLI::App* cmd = app.add_subcommand("info", "Print what a .npz (training data, motion, AMASS), .npy, .bvh or .pt (checkpoint) file holds.");
    cmd->add_option("FILE", *path, "File to describe")->required()->check(CLI::ExistingFile);
    cmd->callback([path]() {
        std::string ext = std::filesystem::path(*path).extension().string();
        std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
        if (ext == ".npz") info_npz(*path);
        else if (ext == ".npy") {
            NpyArray a = read_npy(*path);
            std::cout << *path << ": .npy, " << dtype_name(a.dtype) << " " << a.shape_string() << "\n";
        } else if (ext == ".bvh") info_bvh(*path);
        else if (ext == ".pt") info_checkpoint(*path);
        else throw std::invalid_argument("unsupported file type '" + ext + "' (expected .npz, .npy, .bvh or .pt): " + *path);
    });
}

}  // namespace vmdm::cli
