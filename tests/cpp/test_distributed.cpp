// The pieces of data-parallel training that need no second process: the epoch sampler's shards,
// the dropout masks of a batch slice, the launcher environment, and the gradient averaging of two
// ranks run as two threads of this process.
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstdlib>
#include <exception>
#include <set>
#include <thread>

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
    // Debian's LibTorch build has gloo; a CUDA LibTorch without gloo's headers (PyPI's) has NCCL only.
    EXPECT_TRUE(dist::have_gloo() || dist::have_nccl());
    if (!dist::have_nccl()) EXPECT_TRUE(dist::have_gloo());
}

namespace {
int free_tcp_port() {
    const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t len = sizeof(a);
    ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a));
    ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
    ::close(fd);
    return ntohs(a.sin_port);
}

// Four parameters: a and b every sample uses, c only samples 0 and 1 (rank 0's half of the global
// batch), d nobody. The loss of a set of samples is the mean of per-sample terms, as in training.
struct TinyProblem {
    at::Tensor a = at::tensor({0.3, -0.2, 0.5, 0.1}, at::kFloat).requires_grad_(true);
    at::Tensor b = at::tensor({1.0, -0.5, 0.25}, at::kFloat).requires_grad_(true);
    at::Tensor c = at::tensor({0.7, -0.4}, at::kFloat).requires_grad_(true);
    at::Tensor d = at::tensor({2.0}, at::kFloat).requires_grad_(true);
    std::vector<at::Tensor> params() const { return {a, b, c, d}; }
    at::Tensor loss(int64_t first, int64_t count) const {
        at::Tensor total = at::zeros({}, at::kFloat);
        for (int64_t i = first; i < first + count; ++i) {
            const float s = 1.0f + static_cast<float>(i);
            auto term = (a * s).sum().pow(2) + (b * b * s).sum().sin();
            if (i < 2) term = term + (c * s).pow(3).sum();
            total = total + term;
        }
        return total / static_cast<double>(count);
    }
};
}  // namespace

TEST(GradientSync, TwoRanksAverageToTheSingleProcessGradientEvenWithoutAGradientOnOneRank) {
    if (!dist::have_gloo()) GTEST_SKIP() << "SKIPPED: this build has no Gloo (a CUDA LibTorch without its headers: NCCL only)";
    TinyProblem reference;
    reference.loss(0, 4).backward();  // one process, the whole global batch of 4
    for (bool overlap : {true, false}) {
        const int port = free_tcp_port();
        std::vector<TinyProblem> ranks(2);
        std::vector<at::Tensor> logged(2);
        std::vector<std::exception_ptr> errors(2);
        auto run_rank = [&](int r) {
            try {
                dist::LaunchEnv env;
                env.rank = r, env.world_size = 2, env.master_port = port;
                dist::Options o;
                o.backend = "gloo", o.timeout_s = 30, o.rendezvous_timeout_s = 30;
                auto pg = dist::ProcessGroup::create(env, o, at::kCPU);
                // 8-byte buckets: several buckets, one of them waiting for c, which rank 1 never sends.
                dist::GradientSync sync(*pg, ranks[r].params(), 8.0 / (1024 * 1024), overlap);
                EXPECT_GE(sync.num_buckets(), 3);
                sync.begin_step();
                auto loss = ranks[r].loss(2 * r, 2);
                loss.backward();
                logged[r] = sync.finish(loss.detach().reshape({1}));
            } catch (...) {
                errors[r] = std::current_exception();
            }
        };
        std::thread t0(run_rank, 0), t1(run_rank, 1);
        t0.join();
        t1.join();
        for (auto& e : errors)
            if (e) std::rethrow_exception(e);
        for (int r = 0; r < 2; ++r) {
            SCOPED_TRACE("rank " + std::to_string(r) + (overlap ? ", overlap" : ", no overlap"));
            const auto& p = ranks[r];
            EXPECT_TRUE(at::allclose(p.a.grad(), reference.a.grad(), 1e-5, 1e-6));
            EXPECT_TRUE(at::allclose(p.b.grad(), reference.b.grad(), 1e-5, 1e-6));
            ASSERT_TRUE(p.c.grad().defined());  // rank 1 had none: it counts as zero in the mean
            EXPECT_TRUE(at::allclose(p.c.grad(), reference.c.grad(), 1e-5, 1e-6));
            EXPECT_FALSE(p.d.grad().defined());  // no rank had one: none, as in one process
            EXPECT_NEAR(logged[r].item<double>(), reference.loss(0, 4).item<double>(), 1e-4);
        }
        // The test's premise: each rank's own gradient is not the average.
        TinyProblem alone;
        alone.loss(0, 2).backward();
        EXPECT_FALSE(at::allclose(alone.a.grad(), reference.a.grad(), 1e-3, 1e-4));
    }
}
