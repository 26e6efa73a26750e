// Fuzz target: retarget-preset JSON (RetargetPreset::parse). Malformed presets must throw
// std::invalid_argument (nlohmann's own exceptions escaping count as crashes).
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>

#include "fuzz_support.h"
#include "vmdm/data/retarget_preset.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string text(reinterpret_cast<const char*>(data), size);
    vmdm::RetargetPreset p;
    try {
        p = vmdm::RetargetPreset::parse(text, "fuzz.json");
    } catch (const std::invalid_argument&) {
        return 0;
    }
    using Kind = vmdm::RetargetPreset::Source::Kind;
    FUZZ_CHECK(p.joints[0].kind != Kind::None);
    for (const auto& s : p.joints) {
        FUZZ_CHECK(std::isfinite(s.t));
        if (s.kind == Kind::None) FUZZ_CHECK(s.a.empty() && s.b.empty());
        if (s.kind != Kind::Between) FUZZ_CHECK(s.b.empty());
    }
    return 0;
}
