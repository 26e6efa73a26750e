// The process-wide helpers of vmdm/runtime.h and vmdm/hash.h: the caching CPU allocator's block
// sizes and cap, strict integer settings from the environment, the one splitmix64.
#include <gtest/gtest.h>

#include <ATen/ATen.h>

#include <cstdlib>
#include <string>

#include "vmdm/hash.h"
#include "vmdm/runtime.h"

using namespace vmdm;

namespace {
constexpr std::size_t kMiB = std::size_t{1} << 20;
}

TEST(Runtime, AFourMiBTensorTakesAFourMiBBlock) {
    // The block of a tensor is what stays resident while it is idle: a 4 MiB tensor in a 6 MiB block
    // (header added before rounding to 2 MiB) let idle memory exceed the cap by up to 50 %.
    EXPECT_EQ(cpu_allocator_block_bytes(4 * kMiB), 4 * kMiB);
    EXPECT_EQ(cpu_allocator_block_bytes(8 * kMiB), 8 * kMiB);
    EXPECT_EQ(cpu_allocator_block_bytes(4 * kMiB + 1), 6 * kMiB);
    for (std::size_t n : {std::size_t{1} << 16, std::size_t{100000}, 3 * kMiB + 5, 5 * kMiB, 33 * kMiB + 7}) {
        EXPECT_GE(cpu_allocator_block_bytes(n), n) << n;
        EXPECT_LE(cpu_allocator_block_bytes(n), n + n / 2 + 4096) << n;
    }
    configure_runtime();
    if (!cpu_allocator_stats().installed) GTEST_SKIP() << "VMDM_CPU_ALLOCATOR=system";
    release_cached_memory();
    const auto before = cpu_allocator_stats();
    {
        auto t = at::empty({static_cast<int64_t>(kMiB)}, at::kFloat);  // 4 MiB
        t.fill_(1.0f);
        EXPECT_EQ(cpu_allocator_stats().in_use_bytes - before.in_use_bytes, 4 * kMiB);
    }
    EXPECT_EQ(cpu_allocator_stats().cached_bytes, 4 * kMiB);
    release_cached_memory();
}

TEST(Runtime, IdleBlocksNeverExceedTheCap) {
    configure_runtime();
    if (!cpu_allocator_stats().installed) GTEST_SKIP() << "VMDM_CPU_ALLOCATOR=system";
    release_cached_memory();
    const std::size_t old_limit = set_cpu_allocator_cache_limit(10 * kMiB);
    {
        std::vector<at::Tensor> live;
        for (int i = 0; i < 4; ++i) live.push_back(at::empty({static_cast<int64_t>(kMiB)}, at::kFloat));
    }  // 16 MiB come back; at most 10 MiB of blocks stay
    const auto s = cpu_allocator_stats();
    EXPECT_EQ(s.cache_limit_bytes, 10 * kMiB);
    EXPECT_LE(s.cached_bytes, 10 * kMiB);
    // What is counted is what the blocks really occupy: whole 4 MiB blocks, two of them.
    EXPECT_EQ(s.cached_bytes, 2 * cpu_allocator_block_bytes(4 * kMiB));
    set_cpu_allocator_cache_limit(old_limit);
    release_cached_memory();
}

TEST(Runtime, EnvIntRefusesWhatIsNotAWholeNumberAndNamesTheVariable) {
    const char* name = "VMDM_TEST_SETTING";
    unsetenv(name);
    EXPECT_EQ(env_int(name, 7), 7);
    setenv(name, "", 1);
    EXPECT_EQ(env_int(name, 7), 7);
    setenv(name, "3", 1);
    EXPECT_EQ(env_int(name, 7), 3);
    setenv(name, "0", 1);
    EXPECT_EQ(env_int(name, 7, 0), 0);
    for (const char* bad : {"abc", "2x", "1.5", "0", "-2", "99999999999"}) {
        setenv(name, bad, 1);
        try {
            env_int(name, 7);
            ADD_FAILURE() << "no error for " << name << "='" << bad << "'";
        } catch (const std::invalid_argument& e) {
            const std::string what = e.what();
            EXPECT_NE(what.find(name), std::string::npos) << what;
            EXPECT_NE(what.find(std::string("'") + bad + "'"), std::string::npos) << what;
            EXPECT_NE(what.find("expected"), std::string::npos) << what;
        }
    }
    unsetenv(name);
    EXPECT_GE(available_cpus(), 1);
}

TEST(Hash, Splitmix64IsTheReferenceSequence) {
    // SplitMix64 seeded 0 starts 0xe220a8397b1dcdaf, 0x6e789e6aa1b965f4 (Vigna's reference code).
    EXPECT_EQ(splitmix64(0), 0xe220a8397b1dcdafULL);
    EXPECT_EQ(splitmix64(0x9e3779b97f4a7c15ULL), 0x6e789e6aa1b965f4ULL);
}
