// Retarget presets: which source joint drives each SMPL-24 joint (see retarget.h for the method).
// Plain C++ (no LibTorch), so the JSON parsing can be fuzzed on its own (cpp/fuzz).
//
// A preset is a JSON object: {"name": "...", "description": "...", "strip_prefix": "...",
// "joints": {"<smpl joint>": "Name" | "Name:end" | {"between": ["A", "B"], "t": 0.5} | null, ...}}.
// "name", "description" and "strip_prefix" are optional strings; "joints" is required, its keys
// must be SMPL joint names and "pelvis" must be mapped. Every malformed preset throws
// std::invalid_argument "<path>: <field>: what was expected".
#pragma once
#include <array>
#include <string>
#include <vector>

namespace vmdm {

struct RetargetPreset {
    struct Source {
        enum class Kind { None, Joint, EndSite, Between } kind = Kind::None;
        std::string a, b;  // joint names (b only for Between)
        double t = 0.5;    // Between: fraction from a to b
    };
    std::string name, description, strip_prefix, path;
    std::array<Source, 24> joints;  // in SMPL joint order

    // A preset by name (a file in preset_directory()) or by path to a .json file. Throws
    // std::invalid_argument listing the available presets, or naming the field that is wrong.
    static RetargetPreset load(const std::string& name_or_path);
    // A preset from the text of its JSON file; `path` names it in messages (and its stem is the
    // default name). Throws std::invalid_argument as load() does.
    static RetargetPreset parse(const std::string& json_text, const std::string& path);

    // The index of source joint `name` in `joint_names`: the exact name, else strip_prefix + name;
    // -1 when absent.
    int find_joint(const std::vector<std::string>& joint_names, const std::string& name) const;
    // The source joints this preset names that `joint_names` lacks (empty: the preset fits).
    std::vector<std::string> missing_joints(const std::vector<std::string>& joint_names) const;
    // How many SMPL joints the preset maps (not null).
    int mapped_count() const;
};

// VMDM_PRESET_DIR if set, else the source tree's presets/retarget.
std::string preset_directory();
std::vector<std::string> preset_names();

// The built-in preset that fits a source skeleton, for files given without one: of the presets in
// preset_directory() whose every named joint is in `joint_names`, the one that maps the most SMPL
// joints (ties: the first by name). A BVH written by vMDM (SMPL joint names) gets "smpl". Throws
// std::invalid_argument naming `source` (a path, for messages), the presets, and the joints the
// closest preset lacks.
RetargetPreset detect_preset(const std::vector<std::string>& joint_names, const std::string& source);

}  // namespace vmdm
