// splitmix64: the one integer mixer of vMDM's counter-based random draws (dropout masks, epoch orders).
#pragma once
#include <cstdint>

namespace vmdm {

// Steele, Lea & Flood's SplitMix64 step as a stateless hash: consecutive inputs (seed + i) give
// statistically independent outputs, so element i of a draw depends on (seed, i) only, whatever
// thread or rank computes it.
inline uint64_t splitmix64(uint64_t z) {
    z += 0x9e3779b97f4a7c15ULL;
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    return z ^ (z >> 31);
}

}  // namespace vmdm
