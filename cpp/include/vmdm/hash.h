// The integer mixers of vMDM's counter-based random draws: splitmix64 (epoch orders, seeds) and
// mix32x2, its 32-bit-lane counterpart for the per-element dropout masks.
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

// murmur3's 32-bit finaliser: a bijection of 32 bits with full avalanche.
inline uint32_t fmix32(uint32_t x) {
    x ^= x >> 16;
    x *= 0x85ebca6bU;
    x = (x ^ (x >> 13)) * 0xc2b2ae35U;
    return x ^ (x >> 16);
}

// A 32-bit hash of the 64-bit counter (hi, lo): two rounds of fmix32, the high half folded in
// between. Everything is 32-bit lanes, so a loop over consecutive lo vectorises (AVX2: 8 lanes),
// which splitmix64's 64-bit products do not before AVX-512; the dropout mask is one per element.
inline uint32_t mix32x2(uint32_t hi, uint32_t lo) { return fmix32(fmix32(lo) ^ (hi * 0x9e3779b9U + 0x7f4a7c15U)); }

}  // namespace vmdm
