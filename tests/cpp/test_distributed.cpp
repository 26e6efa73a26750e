// The pieces of data-parallel training that need no second process: the epoch sampler's shards,
// the dropout masks of a batch slice, and the launcher environment.
#include <gtest/gtest.h>

#include <cstdlib>
#include <set>

#include "vmdm/diffusion/distributed.h"
#include "vmdm/diffusion/dropout.h"

using namespace vmdm;

TEST(EpochSampler, EveryWindowOncePerEpochAndRankShardsDisjoint) {
    const int64_t N = 37, G = 8, world = 4, b = G / world;
    dist::EpochSampler sampler(N, 5);
    // Steps covering 3 epochs (the last batch of an epoch runs into the next one).
    const int64_t steps = 3 * N / G;
    std::vector<std::vector<int64_t>> epoch_seen(4);
    std::vector<std::set<int64_t>> rank_epoch0(world);
    for (int64_t s = 0; s < steps; ++s) {
        auto ids = sampler.positions(s * G, G);
        ASSERT_EQ(ids.size(0), G);
        for (int64_t k = 0; k < G; ++k) {
            const int64_t pos = s * G + k, id = ids[k].item<int64_t>();
            ASSERT_GE(id, 0);
            ASSERT_LT(id, N);
            epoch_seen[pos / N].push_back(id);
            if (pos / N == 0) rank_epoch0[k / b].insert(id);
        }
    }
    for (int e = 0; e < 2; ++e) {  // complete epochs: a permutation of all windows
        std::set<int64_t> u(epoch_seen[e].begin(), epoch_seen[e].end());
        EXPECT_EQ(static_cast<int64_t>(epoch_seen[e].size()), N);
        EXPECT_EQ(static_cast<int64_t>(u.size()), N);
    }
    for (int r = 0; r < world; ++r)
        for (int q = r + 1; q < world; ++q)
            for (int64_t id : rank_epoch0[r]) EXPECT_EQ(rank_epoch0[q].count(id), 0u) << "ranks " << r << " and " << q << " share " << id;
    // Epochs are shuffled differently, and the order depends on the seed only.
    EXPECT_NE(epoch_seen[0], epoch_seen[1]);
    dist::EpochSampler again(N, 5), other(N, 6);
    EXPECT_TRUE(again.positions(0, N).equal(at::tensor(epoch_seen[0], at::kLong)));
    EXPECT_FALSE(other.positions(0, N).equal(at::tensor(epoch_seen[0], at::kLong)));
}

TEST(DropoutBatchSlice, SliceMasksAreTheGlobalBatchRows) {
    const int64_t B = 6, H = 2;
    auto x = at::ones({B * H, 5, 7});
    at::manual_seed(11);
    auto full = hash_dropout(x, 0.5, true);
    for (int64_t off : {0, 2, 4}) {
        at::manual_seed(11);  // every rank's generator is in the same state
        at::Tensor part;
        {
            DropoutBatchSlice slice(off, 2);
            part = hash_dropout(x.narrow(0, off * H, 2 * H), 0.5, true);
        }
        EXPECT_TRUE(part.equal(full.narrow(0, off * H, 2 * H))) << "offset " << off;
    }
    // Without the slice the masks of a smaller batch are not the global rows (the test's premise).
    at::manual_seed(11);
    auto plain = hash_dropout(x.narrow(0, 2 * H, 2 * H), 0.5, true);
    EXPECT_FALSE(plain.equal(full.narrow(0, 2 * H, 2 * H)));
}

TEST(LaunchEnv, ReadsTorchrunVariablesAndNamesWhatIsMissing) {
    setenv("WORLD_SIZE", "4", 1);
    setenv("RANK", "2", 1);
    setenv("LOCAL_RANK", "0", 1);
    setenv("MASTER_ADDR", "10.0.0.1", 1);
    setenv("MASTER_PORT", "29555", 1);
    auto e = dist::LaunchEnv::from_environment();
    EXPECT_EQ(e.world_size, 4);
    EXPECT_EQ(e.rank, 2);
    EXPECT_EQ(e.master_addr, "10.0.0.1");
    EXPECT_EQ(e.master_port, 29555);
    setenv("RANK", "4", 1);
    EXPECT_THROW(dist::LaunchEnv::from_environment(), std::invalid_argument);
    setenv("RANK", "1", 1);
    unsetenv("MASTER_ADDR");
    try {
        dist::LaunchEnv::from_environment();
        ADD_FAILURE() << "no error without MASTER_ADDR";
    } catch (const std::invalid_argument& err) {
        EXPECT_NE(std::string(err.what()).find("MASTER_ADDR"), std::string::npos);
    }
    for (const char* v : {"WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_PORT"}) unsetenv(v);
    EXPECT_EQ(dist::LaunchEnv::from_environment().world_size, 1);
    EXPECT_TRUE(dist::have_gloo());
}
