// Retarget presets: finding and parsing the JSON files (see retarget_preset.h). Plain C++, no LibTorch.
#include "vmdm/data/retarget_preset.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <optional>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>

#include "vmdm/geometry/skeleton.h"

#ifndef VMDM_DEFAULT_PRESET_DIR
#define VMDM_DEFAULT_PRESET_DIR "presets/retarget"
#endif

namespace fs = std::filesystem;

namespace vmdm {

std::string preset_directory() {
    if (const char* env = std::getenv("VMDM_PRESET_DIR")) return env;
    return VMDM_DEFAULT_PRESET_DIR;
}

std::vector<std::string> preset_names() {
    std::vector<std::string> names;
    std::error_code ec;
    for (const auto& e : fs::directory_iterator(preset_directory(), ec))
        if (e.path().extension() == ".json") names.push_back(e.path().stem().string());
    std::sort(names.begin(), names.end());
    return names;
}

RetargetPreset RetargetPreset::load(const std::string& name_or_path) {
    fs::path path = name_or_path;
    if (path.extension() != ".json") path = fs::path(preset_directory()) / (name_or_path + ".json");
    std::ifstream in(path, std::ios::binary);
    if (!in) {
        std::string avail;
        for (const auto& n : preset_names()) avail += (avail.empty() ? "" : ", ") + n;
        throw std::invalid_argument("retarget preset '" + name_or_path + "' not found (looked for " + path.string() +
                                    "); available presets: " + (avail.empty() ? "none" : avail) +
                                    ", or give a path to your own .json (see presets/retarget/generic.json)");
    }
    std::ostringstream text;
    text << in.rdbuf();
    return parse(text.str(), path.string());
}

namespace {

// An optional string field of the top-level object.
std::string optional_string(const nlohmann::json& j, const char* key, const std::string& fallback, const std::string& path) {
    const auto it = j.find(key);
    if (it == j.end()) return fallback;
    if (!it->is_string()) throw std::invalid_argument(path + ": " + key + ": expected a string, got " + it->type_name());
    return it->get<std::string>();
}

}  // namespace

RetargetPreset RetargetPreset::parse(const std::string& json_text, const std::string& path) {
    nlohmann::json j;
    try {
        j = nlohmann::json::parse(json_text);
    } catch (const std::exception& e) {
        throw std::invalid_argument(path + ": not valid JSON: " + e.what());
    }
    if (!j.is_object()) throw std::invalid_argument(path + ": expected a JSON object, got " + std::string(j.type_name()));
    RetargetPreset p;
    p.path = path;
    p.name = optional_string(j, "name", fs::path(path).stem().string(), path);
    p.description = optional_string(j, "description", "", path);
    p.strip_prefix = optional_string(j, "strip_prefix", "", path);
    if (!j.contains("joints") || !j["joints"].is_object())
        throw std::invalid_argument(path + ": expected an object \"joints\" mapping SMPL joint names to source joints");
    const auto& smpl = Skeleton::smpl24();
    for (auto& [key, value] : j["joints"].items()) {
        int idx;
        try {
            idx = smpl.index(key);
        } catch (const std::invalid_argument& e) {
            throw std::invalid_argument(path + ": joints." + key + ": " + e.what());
        }
        const auto between = value.is_object() ? value.find("between") : value.end();
        Source s;
        if (value.is_null()) {
            s.kind = Source::Kind::None;
        } else if (value.is_string()) {
            auto name = value.get<std::string>();
            if (name.size() > 4 && name.substr(name.size() - 4) == ":end") {
                s.kind = Source::Kind::EndSite;
                s.a = name.substr(0, name.size() - 4);
            } else {
                s.kind = Source::Kind::Joint;
                s.a = name;
            }
        } else if (value.is_object() && between != value.end() && between->is_array() && between->size() == 2 &&
                   (*between)[0].is_string() && (*between)[1].is_string()) {
            s.kind = Source::Kind::Between;
            s.a = (*between)[0].get<std::string>();
            s.b = (*between)[1].get<std::string>();
            const auto t = value.find("t");
            if (t != value.end()) {
                if (!t->is_number() || !std::isfinite(t->get<double>()))
                    throw std::invalid_argument(path + ": joints." + key + ".t: expected a finite number, got " + t->dump());
                s.t = t->get<double>();
            }
        } else {
            throw std::invalid_argument(path + ": joints." + key +
                                        ": expected a joint name, \"Name:end\", {\"between\": [A, B], \"t\": x} or null");
        }
        p.joints[idx] = s;
    }
    if (p.joints[0].kind == Source::Kind::None)
        throw std::invalid_argument(path + ": joints.pelvis must be mapped");
    return p;
}

int RetargetPreset::find_joint(const std::vector<std::string>& joint_names, const std::string& name) const {
    auto at = [&](const std::string& n) {
        const auto it = std::find(joint_names.begin(), joint_names.end(), n);
        return it == joint_names.end() ? -1 : static_cast<int>(it - joint_names.begin());
    };
    int i = at(name);
    if (i < 0 && !strip_prefix.empty()) i = at(strip_prefix + name);
    return i;
}

std::vector<std::string> RetargetPreset::missing_joints(const std::vector<std::string>& joint_names) const {
    std::vector<std::string> missing;
    auto need = [&](const std::string& n) {
        if (find_joint(joint_names, n) < 0 && std::find(missing.begin(), missing.end(), n) == missing.end())
            missing.push_back(n);
    };
    for (const auto& s : joints) {
        if (s.kind == Source::Kind::None) continue;
        need(s.a);
        if (s.kind == Source::Kind::Between) need(s.b);
    }
    return missing;
}

int RetargetPreset::mapped_count() const {
    return static_cast<int>(std::count_if(joints.begin(), joints.end(), [](const Source& s) { return s.kind != Source::Kind::None; }));
}

RetargetPreset detect_preset(const std::vector<std::string>& joint_names, const std::string& source) {
    std::optional<RetargetPreset> best, closest;
    size_t closest_missing = 0;
    std::string closest_lacks, unreadable;
    for (const auto& name : preset_names()) {
        RetargetPreset p;
        try {
            p = RetargetPreset::load(name);
        } catch (const std::exception& e) {
            unreadable += "; preset '" + name + "' is unreadable: " + e.what();
            continue;
        }
        const auto missing = p.missing_joints(joint_names);
        if (missing.empty()) {
            if (!best || p.mapped_count() > best->mapped_count()) best = p;
        } else if (!closest || missing.size() < closest_missing) {
            closest_missing = missing.size();
            closest_lacks.clear();
            for (const auto& m : missing) closest_lacks += (closest_lacks.empty() ? "" : ", ") + m;
            closest = p;
        }
    }
    if (best) return *best;
    std::string have;
    for (const auto& n : joint_names) have += (have.empty() ? "" : ", ") + n;
    throw std::invalid_argument(source + ": no retarget preset fits its joints (" + have + ")" +
                                (closest ? "; the closest, '" + closest->name + "', lacks " + closest_lacks : std::string()) +
                                unreadable + "; retarget it with a preset of your own first (vmdm retarget --preset FILE.json, "
                                "see presets/retarget/generic.json)");
}

}  // namespace vmdm
