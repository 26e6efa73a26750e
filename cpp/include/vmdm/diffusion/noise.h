// Per-row sampling noise from a counter-based generator (Philox4x32-10; Salmon et al., "Parallel
// random numbers: as easy as 1, 2, 3", SC 2011). Row r of a batch sampled with seed s draws its
// k-th block of 128 random bits as philox(key = s, counter = (k, r)). So:
//   - a row's noise depends only on (seed, row), never on the batch it is drawn in or its size;
//   - within one seed, two rows never share a block (Philox is a bijection of the counter);
//   - different seeds are different keys, i.e. unrelated streams (seed 1 and seed 2 no longer
//     overlap the way "row i uses seed + i" did).
#pragma once
#include <cmath>
#include <cstdint>

namespace vmdm {

struct Philox4x32 {
    uint32_t x[4];
};

// One Philox4x32-10 block: 10 rounds on the 128-bit counter under the 64-bit key.
inline Philox4x32 philox4x32_10(uint64_t counter_lo, uint64_t counter_hi, uint64_t key) {
    uint32_t c0 = static_cast<uint32_t>(counter_lo), c1 = static_cast<uint32_t>(counter_lo >> 32);
    uint32_t c2 = static_cast<uint32_t>(counter_hi), c3 = static_cast<uint32_t>(counter_hi >> 32);
    uint32_t k0 = static_cast<uint32_t>(key), k1 = static_cast<uint32_t>(key >> 32);
    for (int round = 0; round < 10; ++round) {
        const uint64_t p0 = 0xD2511F53ULL * c0, p1 = 0xCD9E8D57ULL * c2;
        const uint32_t n0 = static_cast<uint32_t>(p1 >> 32) ^ c1 ^ k0, n1 = static_cast<uint32_t>(p1);
        const uint32_t n2 = static_cast<uint32_t>(p0 >> 32) ^ c3 ^ k1, n3 = static_cast<uint32_t>(p0);
        c0 = n0, c1 = n1, c2 = n2, c3 = n3;
        k0 += 0x9E3779B9U, k1 += 0xBB67AE85U;
    }
    return {{c0, c1, c2, c3}};
}

// The standard-normal stream of one row: each Philox block gives two 53-bit uniforms in (0, 1) and
// from them two normals (Box-Muller). Successive fills continue the stream.
class RowNoise {
public:
    RowNoise(uint64_t seed, uint64_t row) : seed_(seed), row_(row) {}
    void fill_standard_normal(float* out, int64_t n) {
        for (int64_t j = 0; j < n; j += 2) {
            const Philox4x32 b = philox4x32_10(block_++, row_, seed_);
            const double u1 = uniform(b.x[0], b.x[1]), u2 = uniform(b.x[2], b.x[3]);
            const double r = std::sqrt(-2.0 * std::log(u1)), a = 2.0 * M_PI * u2;
            out[j] = static_cast<float>(r * std::cos(a));
            if (j + 1 < n) out[j + 1] = static_cast<float>(r * std::sin(a));
        }
    }
    uint64_t blocks_drawn() const { return block_; }

private:
    static double uniform(uint32_t lo, uint32_t hi) {
        const uint64_t bits = ((static_cast<uint64_t>(hi) << 32) | lo) >> 11;
        return (static_cast<double>(bits) + 0.5) * 0x1.0p-53;
    }
    uint64_t seed_, row_, block_ = 0;
};

}  // namespace vmdm
