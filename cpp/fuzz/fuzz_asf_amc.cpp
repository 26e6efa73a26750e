// Fuzz target: the ASF/AMC reader (read_asf_amc_strings). The input is the ASF text, a NUL byte,
// then the AMC text (no NUL: the ASF alone with an empty AMC). Malformed input must throw
// MotionFileError; a pair that reads must give a consistent motion.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>

#include "fuzz_support.h"
#include "vmdm/io/asf_amc.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const char* p = reinterpret_cast<const char*>(data);
    const void* nul = std::memchr(p, 0, size);
    const size_t split = nul ? static_cast<size_t>(static_cast<const char*>(nul) - p) : size;
    const std::string asf(p, split);
    const std::string amc = nul ? std::string(p + split + 1, size - split - 1) : std::string();
    vmdm::SourceMotion m;
    try {
        m = vmdm::read_asf_amc_strings(asf, amc, "fuzz.asf", "fuzz.amc");
    } catch (const vmdm::MotionFileError&) {
        return 0;
    }
    const auto& s = m.skeleton;
    const int J = s.num_joints();
    FUZZ_CHECK(J >= 1 && s.parents[0] == -1 && s.names[0] == "root");
    for (int j = 1; j < J; ++j) FUZZ_CHECK(s.parents[j] >= 0 && s.parents[j] < j);
    FUZZ_CHECK(m.local_rotations.size() == static_cast<size_t>(m.num_frames) * J);
    FUZZ_CHECK(m.root_positions.size() == static_cast<size_t>(m.num_frames));
    for (const auto& o : s.offsets) FUZZ_CHECK(o.allFinite());
    for (const auto& R : m.local_rotations) FUZZ_CHECK(!R.hasNaN());
    const auto G = m.world_rotations();
    FUZZ_CHECK(G.size() == m.local_rotations.size());
    return 0;
}
