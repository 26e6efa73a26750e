// The process-wide helpers of vmdm/runtime.h and vmdm/hash.h: the caching CPU allocator's block
// sizes and cap, strict integer settings from the environment, signals kept out of oneDNN's
// kernels, the one splitmix64.
#include <gtest/gtest.h>

#include <ATen/ATen.h>
#include <signal.h>
#include <unistd.h>

#include <atomic>
#include <cstdlib>
#include <stdexcept>
#include <string>
#include <thread>

#include "vmdm/diffusion/gemm.h"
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

namespace {
std::atomic<long> g_handled{0};
void count_signal(int) { ++g_handled; }

bool blocked_here(int sig) {
    sigset_t now;
    pthread_sigmask(SIG_SETMASK, nullptr, &now);
    return sigismember(&now, sig) == 1;
}
}  // namespace

TEST(Runtime, HandledSignalsStayOutOfOneDnnsKernels) {
    // Debian's oneDNN 2.6 points rsp at a heap buffer inside its generated f32 GEMM (this shape takes
    // "gemm:jit" on AVX2), so every handled signal landing there wrote its frame into the heap:
    // without the guard this loop aborted in free() within a second ("corrupted size vs. prev_size").
    configure_runtime();
    struct sigaction sa {}, before {};
    sa.sa_handler = count_signal;
    ASSERT_EQ(sigaction(SIGUSR1, &sa, &before), 0);
    std::atomic<bool> stop{false};
    const pid_t self = getpid();
    std::thread storm([&] {  // this thread leaves SIGUSR1 open: the handler may run here
        while (!stop) {
            kill(self, SIGUSR1);
            usleep(20);
        }
    });
    auto x = at::randn({32, 512}), w = at::randn({512, 512}), b = at::randn({512});
    at::Tensor expected = at::addmm(b, x, w.t());
    {
        const DeferHandledSignals defer;
        EXPECT_TRUE(blocked_here(SIGUSR1));
        EXPECT_FALSE(blocked_here(SIGTERM)) << "a signal at its default action stays deliverable (Ctrl-C ends a plain command)";
        for (int i = 0; i < 4000; ++i) {
            auto y = gemm::linear(x, w, b);
            if (i % 1000 == 0) EXPECT_TRUE(at::allclose(y, expected, 1e-4, 1e-4));
        }
    }
    EXPECT_FALSE(blocked_here(SIGUSR1)) << "the mask comes back when the scope ends";
    stop = true;
    storm.join();
    sigaction(SIGUSR1, &before, nullptr);
    EXPECT_GT(g_handled.load(), 0) << "the signals were handled, on another thread or after the scope";
}

TEST(Runtime, ParseDeviceNamesWhatIsWrong) {
    EXPECT_TRUE(parse_device("cpu").is_cpu());
    auto message = [](const std::string& text) {
        try {
            parse_device(text);
        } catch (const std::invalid_argument& e) {
            return std::string(e.what());
        }
        return std::string("(accepted)");
    };
    EXPECT_EQ(message("tpu"), "--device tpu: expected cpu, cuda or cuda:N");
    EXPECT_EQ(message(""), "--device : expected cpu, cuda or cuda:N");
    EXPECT_NE(message("mps").find("cpu or cuda"), std::string::npos) << message("mps");
    if (message("cuda") == "(accepted)") GTEST_SKIP() << "a GPU is visible";
    // Debian's CPU-only LibTorch, or a CUDA one without a visible GPU: both say so and offer the CPU
    for (const char* text : {"cuda", "cuda:0", "cuda:3"}) {
        const std::string m = message(text);
        EXPECT_EQ(m.rfind(std::string("--device ") + text + ": ", 0), 0u) << m;
        EXPECT_NE(m.find("use --device cpu"), std::string::npos) << m;
    }
}

TEST(Hash, Splitmix64IsTheReferenceSequence) {
    // SplitMix64 seeded 0 starts 0xe220a8397b1dcdaf, 0x6e789e6aa1b965f4 (Vigna's reference code).
    EXPECT_EQ(splitmix64(0), 0xe220a8397b1dcdafULL);
    EXPECT_EQ(splitmix64(0x9e3779b97f4a7c15ULL), 0x6e789e6aa1b965f4ULL);
}
