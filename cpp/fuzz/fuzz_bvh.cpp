// Fuzz target: the BVH reader (read_bvh_string). Malformed input must throw MotionFileError (any
// other exception escapes and counts as a crash); a file that reads must give a consistent motion.
#include <cmath>
#include <cstdint>
#include <string>

#include "fuzz_support.h"
#include "vmdm/io/bvh.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string text(reinterpret_cast<const char*>(data), size);
    vmdm::SourceMotion m;
    try {
        m = vmdm::read_bvh_string(text, "fuzz.bvh");
    } catch (const vmdm::MotionFileError&) {
        return 0;
    }
    const auto& s = m.skeleton;
    const int J = s.num_joints();
    FUZZ_CHECK(J >= 1 && s.parents[0] == -1);
    FUZZ_CHECK(static_cast<int>(s.names.size()) == J && static_cast<int>(s.offsets.size()) == J);
    FUZZ_CHECK(static_cast<int>(s.end_sites.size()) == J);
    for (int j = 1; j < J; ++j) FUZZ_CHECK(s.parents[j] >= 0 && s.parents[j] < j);
    FUZZ_CHECK(m.local_rotations.size() == static_cast<size_t>(m.num_frames) * J);
    FUZZ_CHECK(m.root_positions.size() == static_cast<size_t>(m.num_frames));
    FUZZ_CHECK(m.animated_offsets.empty() || m.animated_offsets.size() == static_cast<size_t>(m.num_frames) * J);
    FUZZ_CHECK(std::isfinite(m.fps) && m.fps > 0);
    for (const auto& R : m.local_rotations) FUZZ_CHECK(R.allFinite());
    for (const auto& p : m.root_positions) FUZZ_CHECK(p.allFinite());
    // the derived quantities every consumer uses
    const auto G = m.world_rotations();
    FUZZ_CHECK(G.size() == m.local_rotations.size());
    return 0;
}
