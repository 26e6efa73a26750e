// Fuzz target: checkpoint meta data, as MotionModel::load reads the "meta" entry of a checkpoint
// (model.cpp parse_meta): JSON parse, checkpoint_format_version, ModelMeta::from_json. Each step may
// only fail with its documented exception; a meta that reads must survive to_json -> from_json
// unchanged, and label lookups on it must not fail except with std::invalid_argument.
#include <cstdint>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>

#include "fuzz_support.h"
#include "vmdm/diffusion/model_meta.h"
#include "vmdm/geometry/skeleton.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string text(reinterpret_cast<const char*>(data), size);
    nlohmann::json j;
    try {
        j = nlohmann::json::parse(text);
    } catch (const nlohmann::json::exception&) {
        return 0;  // parse_meta catches these ("corrupt checkpoint meta"): parse_error, out_of_range (number overflow)
    }
    try {
        vmdm::checkpoint_format_version(j, "fuzz.pt");
    } catch (const vmdm::CheckpointError&) {
        return 0;
    }
    vmdm::ModelMeta m;
    try {
        m = vmdm::ModelMeta::from_json(j);
    } catch (const std::invalid_argument&) {
        return 0;  // parse_meta: "checkpoint meta is incomplete"
    }
    const nlohmann::json again = m.to_json();
    FUZZ_CHECK(vmdm::checkpoint_format_version(again, "again") == vmdm::kCheckpointFormatVersion);
    const vmdm::ModelMeta m2 = vmdm::ModelMeta::from_json(again);
    FUZZ_CHECK(m2.to_json() == again);
    FUZZ_CHECK(m.label_fields.size() == m.vocabularies.size());
    FUZZ_CHECK(m.net.label_sizes.size() == m.label_fields.size());
    FUZZ_CHECK(m.skeleton_ref().num_joints() > 0);
    for (size_t k = 0; k < m.label_fields.size(); ++k) {
        try {
            const int64_t id = m.label_id(m.label_fields[k], m.vocabularies[k].empty() ? "none" : m.vocabularies[k][0]);
            FUZZ_CHECK(id >= -1);
        } catch (const std::invalid_argument&) {
        }
    }
    return 0;
}
