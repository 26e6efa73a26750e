// The fast path of the denoiser: oneDNN products against ATen's, the hand-written Transformer layer
// against LibTorch's nn::TransformerEncoder (values and gradients), bf16 against fp32, batched
// seeds, and the caching CPU allocator.
#include <ATen/core/grad_mode.h>  // at::NoGradGuard (not reached through ATen.h in LibTorch 2.x)
#include <gtest/gtest.h>

#include <cstring>

#include <ATen/ATen.h>

#include "vmdm/diffusion/denoiser.h"
#include "vmdm/diffusion/dropout.h"
#include "vmdm/hash.h"
#include "vmdm/diffusion/gemm.h"
#include "vmdm/diffusion/model.h"
#include "vmdm/diffusion/sampler.h"
#include "vmdm/runtime.h"

using namespace vmdm;

namespace {
double max_rel_error(const at::Tensor& got, const at::Tensor& want) {
    return (got.to(at::kDouble) - want.to(at::kDouble)).abs().max().item<double>() /
           std::max(1e-12, want.to(at::kDouble).abs().max().item<double>());
}

DenoiserConfig small_config(double dropout) {
    auto c = DenoiserConfig::preset("tiny");
    c.feature_dim = 21;
    c.label_sizes = {3, 2};
    c.dropout = dropout;
    return c;
}
}  // namespace

TEST(Gemm, MatchesAtenForEveryLayout) {
    at::manual_seed(0);
    auto a = at::randn({37, 19}), b = at::randn({19, 23}), bias = at::randn({23});
    const auto want = at::addmm(bias, a, b);
    EXPECT_LT(max_rel_error(gemm::matmul(a, b, bias), want), 1e-5);
    // transposed views of either operand, without copies
    EXPECT_LT(max_rel_error(gemm::matmul(a.t().contiguous().t(), b.t().contiguous().t(), bias), want), 1e-5);
    // a non-dense view (every other column) is made contiguous first
    auto wide = at::randn({37, 38});
    auto strided = wide.slice(1, 0, 38, 2);
    EXPECT_LT(max_rel_error(gemm::matmul(strided, b), at::mm(strided, b)), 1e-5);
    // batched, and the fused GELU
    auto ba = at::randn({5, 7, 11}), bb = at::randn({5, 11, 13});
    EXPECT_LT(max_rel_error(gemm::matmul(ba, bb), at::bmm(ba, bb)), 1e-5);
    EXPECT_LT(max_rel_error(gemm::matmul(ba, bb.transpose(1, 2).contiguous().transpose(1, 2)), at::bmm(ba, bb)), 1e-5);
    EXPECT_LT(max_rel_error(gemm::matmul(a, b, bias, gemm::PostOp::Gelu), at::gelu(want)), 1e-5);
    // linear = x w^T + b over any leading shape
    auto x = at::randn({2, 3, 19}), w = at::randn({23, 19});
    EXPECT_LT(max_rel_error(gemm::linear(x, w, bias), at::linear(x, w, bias)), 1e-5);
    // empty products
    EXPECT_EQ(gemm::matmul(at::randn({0, 4}), at::randn({4, 3})).sizes(), (at::IntArrayRef{0, 3}));
    EXPECT_EQ(gemm::matmul(at::randn({2, 0}), at::randn({0, 3})).abs().sum().item<float>(), 0.0f);
    // mistakes are reported, not computed
    EXPECT_THROW(gemm::matmul(a, at::randn({18, 4})), std::invalid_argument);
    EXPECT_THROW(gemm::matmul(a, b.to(at::kBFloat16)), std::invalid_argument);
    EXPECT_THROW(gemm::matmul(a.to(at::kDouble), b.to(at::kDouble)), std::invalid_argument);
}

TEST(Gemm, Bf16WithinRounding) {
    if (!gemm::has_fast_bf16()) GTEST_SKIP() << "no native bf16 on this CPU";
    at::manual_seed(1);
    auto a = at::randn({65, 256}), w = at::randn({512, 256});
    const auto want = at::linear(a, w);
    // Rounding the operands to 8 significant bits: relative error ~ 2^-8 / sqrt-ish accumulation.
    EXPECT_LT(max_rel_error(gemm::linear(a.to(at::kBFloat16), w.to(at::kBFloat16)), want), 2e-2);
    EXPECT_NE(gemm::kernel_name(65, 256, 512, at::kBFloat16).find("bf16"), std::string::npos);
}

TEST(Denoiser, FastPathEqualsLibTorchEncoder) {
    at::manual_seed(2);
    Denoiser net(small_config(0.1));
    net.train(false);
    auto x = at::randn({3, 17, 21});
    auto t = at::tensor({0, 500, 999}, at::kLong);
    auto labels = at::tensor({0, 1, -1, 1, 2, -1}, at::kLong).view({3, 2});
    at::NoGradGuard ng;
    const auto want = net.forward_reference(x, t, labels);
    EXPECT_LT(max_rel_error(net.forward(x, t, labels), want), 1e-5);
    // batch 1 (the Blender panel's case) and no labels at all
    EXPECT_LT(max_rel_error(net.forward(x.narrow(0, 1, 1), t.narrow(0, 1, 1), at::Tensor()),
                            net.forward_reference(x.narrow(0, 1, 1), t.narrow(0, 1, 1), at::Tensor())),
              1e-5);
}

TEST(Denoiser, FastPathGradientsEqualLibTorch) {
    at::manual_seed(3);
    Denoiser net(small_config(0.0));  // no dropout: both paths compute the same function
    net.train(true);
    auto x = at::randn({2, 9, 21});
    auto t = at::tensor({10, 700}, at::kLong);
    auto labels = at::tensor({2, 0, -1, 1}, at::kLong).view({2, 2});
    auto target = at::randn({2, 9, 21});
    auto grads = [&](bool reference) {
        for (auto& p : net.parameters())
            if (p.grad().defined()) p.mutable_grad().zero_();
        auto out = reference ? net.forward_reference(x, t, labels) : net.forward(x, t, labels);
        (out - target).square().mean().backward();
        std::vector<at::Tensor> g;
        for (auto& p : net.parameters()) g.push_back(p.grad().defined() ? p.grad().clone() : at::zeros_like(p));
        return g;
    };
    auto fast = grads(false), ref = grads(true);
    ASSERT_EQ(fast.size(), ref.size());
    for (size_t i = 0; i < fast.size(); ++i) {
        if (ref[i].abs().max().item<double>() == 0) continue;  // unused label rows
        EXPECT_LT(max_rel_error(fast[i], ref[i]), 1e-4) << "parameter " << i;
    }
}

TEST(Denoiser, Bf16CloseToFp32AndOptIn) {
    if (!gemm::has_fast_bf16()) {
        Denoiser net(small_config(0.1));
        EXPECT_THROW(net.set_precision(Precision::BF16), std::invalid_argument);
        GTEST_SKIP() << "no native bf16 on this CPU";
    }
    at::manual_seed(4);
    auto c = DenoiserConfig::preset("cpu");
    c.feature_dim = 72;
    c.label_sizes = {4};
    Denoiser net(c);
    net.train(false);
    auto x = at::randn({4, 64, 72});
    auto t = at::tensor({1, 200, 600, 999}, at::kLong);
    auto labels = at::tensor({0, 1, 2, -1}, at::kLong).view({4, 1});
    at::NoGradGuard ng;
    const auto fp32 = net.forward(x, t, labels);
    net.set_precision(Precision::BF16);
    const auto bf16 = net.forward(x, t, labels);
    net.set_precision(Precision::FP32);
    const double rel = ((bf16 - fp32).norm() / fp32.norm()).item<double>();
    EXPECT_LT(rel, 2e-2);
    EXPECT_GT(rel, 1e-5);  // bf16 really ran
    EXPECT_LT(max_rel_error(net.forward(x, t, labels), fp32), 1e-6);  // and fp32 is back
    EXPECT_THROW(precision_from_name("fp16"), std::invalid_argument);
}

TEST(Dropout, HashMaskHasTheRateScaleSeedAndGradient) {
    auto x = at::ones({1000, 1000}).requires_grad_(true);
    at::manual_seed(7);
    auto y = hash_dropout(x, 0.1, true);
    const double dropped = (y == 0).to(at::kDouble).mean().item<double>();
    EXPECT_NEAR(dropped, 0.1, 0.002);  // 1e6 draws: 3 sigma = 0.0009
    EXPECT_NEAR(y.max().item<double>(), 1.0 / 0.9, 1e-6);
    EXPECT_NEAR(y.mean().item<double>(), 1.0, 0.003);  // unbiased
    at::manual_seed(7);
    EXPECT_TRUE(at::equal(hash_dropout(x, 0.1, true), y));  // seeded by LibTorch's generator
    EXPECT_FALSE(at::equal(hash_dropout(x, 0.1, true), y));  // and a new mask per call
    y.sum().backward();
    EXPECT_TRUE(at::equal(x.grad(), y.detach()));  // d/dx of x * mask is the mask
    // neighbouring elements are independent (a hash of the index, not a stride pattern)
    auto keep = (y.detach().flatten() != 0).to(at::kDouble);
    auto both = (keep.narrow(0, 0, 999999) * keep.narrow(0, 1, 999999)).mean().item<double>();
    EXPECT_NEAR(both, 0.81, 0.003);
    EXPECT_TRUE(at::equal(hash_dropout(x, 0.1, false), x));
    EXPECT_TRUE(at::equal(hash_dropout(x, 0.0, true), x));
}

// The vectorised mask is the formula, element for element, also where the counter's low half wraps
// (a block boundary inside apply_dropout_mask) and for inputs that are neither 1 nor contiguous.
TEST(Dropout, MaskIsTheCounterHashAcrossTheLowHalfsWrap) {
    const uint64_t seed = (5ULL << 32) - 70001;  // 100,000 elements: the low half wraps at element 70,001
    const double p = 0.3;
    auto x = at::randn({1000, 200}).t().narrow(1, 0, 500);  // (200, 500), not contiguous
    auto y = apply_dropout_mask(x, seed, p).contiguous();
    auto xc = x.contiguous();
    const float* src = xc.data_ptr<float>();
    const float* got = y.data_ptr<float>();
    const auto threshold = static_cast<uint32_t>(p * 4294967296.0);
    const float scale = static_cast<float>(1.0 / (1.0 - p));
    int64_t wrong = 0, dropped = 0;
    for (int64_t i = 0; i < xc.numel(); ++i) {
        const uint64_t c = seed + static_cast<uint64_t>(i);
        const bool keep = mix32x2(static_cast<uint32_t>(c >> 32), static_cast<uint32_t>(c)) >= threshold;
        const float want = keep ? src[i] * scale : 0.0f;
        wrong += std::memcmp(&want, &got[i], sizeof want) != 0;
        dropped += !keep;
    }
    EXPECT_EQ(wrong, 0);
    EXPECT_NEAR(static_cast<double>(dropped) / static_cast<double>(xc.numel()), p, 0.005);
}

TEST(Sampler, EachRowIsTheSameAloneAsInABatch) {
    // Motion i of sample(num=N, seed=s) is motion 0 of sample(num=1, seed=s+i), for DDIM and DDPM.
    ModelMeta meta;
    meta.representation = Representation::RP6JR;
    meta.net = small_config(0.1);
    meta.net.feature_dim = feature_dim(meta.representation, 24);
    meta.net.label_sizes = {};
    at::manual_seed(5);
    MotionModel model(meta, at::zeros({meta.net.feature_dim}), at::ones({meta.net.feature_dim}));
    for (const std::string sampler : {"ddim", "ddpm"}) {
        SampleConfig c;
        c.sampler = sampler;
        c.steps = 5;
        c.eta = 0.5;
        c.seed = 11;
        c.num = 3;
        c.frames = 16;
        const auto batch = sample(model, c).features;
        c.num = 1;
        for (int i = 0; i < 3; ++i) {
            c.first_row = static_cast<uint64_t>(i);
            EXPECT_LT((sample(model, c).features[0] - batch[i]).abs().max().item<double>(), 1e-4) << sampler << " row " << i;
        }
        c.first_row = 0;
        c.seed = 12;
        EXPECT_GT((sample(model, c).features[0] - batch[0]).abs().max().item<double>(), 1e-2);  // seeds differ
    }
}

TEST(Runtime, CachingAllocatorReusesLargeBlocks) {
    configure_runtime();
    if (!cpu_allocator_stats().installed) GTEST_SKIP() << "VMDM_CPU_ALLOCATOR=system";
    release_cached_memory();
    const auto before = cpu_allocator_stats();
    void* first = nullptr;
    {
        auto big = at::empty({4 << 20}, at::kFloat);  // 16 MiB
        first = big.data_ptr();
        EXPECT_GE(cpu_allocator_stats().in_use_bytes, before.in_use_bytes + (16u << 20));
    }
    EXPECT_GE(cpu_allocator_stats().cached_bytes, 16u << 20);
    {
        auto again = at::empty({(4 << 20) - 1000}, at::kFloat);  // a little smaller: the same block
        EXPECT_EQ(again.data_ptr(), first);
        EXPECT_EQ(reinterpret_cast<uintptr_t>(again.data_ptr()) % 64, 0u);
        EXPECT_GT(cpu_allocator_stats().hits, before.hits);
        auto larger = at::empty({5 << 20}, at::kFloat);  // does not fit: fresh memory
        EXPECT_NE(larger.data_ptr(), first);
        larger.fill_(1.0f);
        EXPECT_EQ(larger.sum().item<float>(), static_cast<float>(5 << 20));
    }
    release_cached_memory();
    EXPECT_EQ(cpu_allocator_stats().cached_bytes, 0u);
    auto small = at::ones({10});  // small tensors are ordinary allocations
    EXPECT_EQ(small.sum().item<float>(), 10.0f);
}

// The tests run with the runtime the CLI and the Python module set up (threads, allocator).
static const int runtime_configured = vmdm::configure_runtime();
