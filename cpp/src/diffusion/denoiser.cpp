#include "vmdm/diffusion/denoiser.h"

#include <torch/torch.h>

#include <cmath>
#include <map>
#include <mutex>
#include <stdexcept>

#include "vmdm/diffusion/dropout.h"
#include "vmdm/diffusion/gemm.h"

namespace vmdm {

// DenoiserConfig::preset, to_json and from_json: model_meta.cpp (torch-free).

namespace {
// Sinusoidal table (n, d): even columns sin, odd columns cos, frequencies 10000^(-2i/d).
torch::Tensor sinusoidal_table(int64_t n, int64_t d) {
    auto pos = torch::arange(n, torch::kFloat).unsqueeze(1);
    auto div = torch::exp(torch::arange(0, d, 2, torch::kFloat) * (-std::log(10000.0) / d));
    auto table = torch::zeros({n, d});
    table.index_put_({torch::indexing::Slice(), torch::indexing::Slice(0, torch::indexing::None, 2)}, torch::sin(pos * div));
    table.index_put_({torch::indexing::Slice(), torch::indexing::Slice(1, torch::indexing::None, 2)},
                     torch::cos(pos * div).narrow(1, 0, d / 2));
    return table;
}

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

// y = x w^T + b on oneDNN (gemm.h); with bf16 the operands are rounded to bfloat16 inside, so the
// weights stay fp32 (master weights) and the result is fp32: autocast for the matrix products only.
struct LinearFunction : torch::autograd::Function<LinearFunction> {
    static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& x, const torch::Tensor& w, const torch::Tensor& b,
                                 bool bf16) {
        auto xa = bf16 ? x.to(torch::kBFloat16) : x;
        auto wa = bf16 ? w.to(torch::kBFloat16) : w;
        ctx->save_for_backward({xa, wa});
        ctx->saved_data["bf16"] = bf16;
        return gemm::linear(xa, wa, b);
    }
    static variable_list backward(AutogradContext* ctx, variable_list grads) {
        auto saved = ctx->get_saved_variables();
        const auto& xa = saved[0];
        const auto& wa = saved[1];
        const int64_t N = wa.size(0), K = wa.size(1);
        auto g = grads[0].reshape({-1, N});
        auto ga = ctx->saved_data["bf16"].toBool() ? g.to(torch::kBFloat16) : g;
        torch::Tensor dx, dw, db;
        if (ctx->needs_input_grad(0)) dx = gemm::matmul(ga, wa).view(xa.sizes());
        if (ctx->needs_input_grad(1)) dw = gemm::matmul(ga.t(), xa.reshape({-1, K}));
        if (ctx->needs_input_grad(2)) db = g.sum(0);
        return {dx, dw, db, torch::Tensor()};
    }
};

// Batched a (Bt, M, K) x b (Bt, K, N) on oneDNN, fp32 (the attention products).
struct BatchedMatmulFunction : torch::autograd::Function<BatchedMatmulFunction> {
    static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& a, const torch::Tensor& b) {
        ctx->save_for_backward({a, b});
        return gemm::matmul(a, b);
    }
    static variable_list backward(AutogradContext* ctx, variable_list grads) {
        auto saved = ctx->get_saved_variables();
        torch::Tensor da, db;
        if (ctx->needs_input_grad(0)) da = gemm::matmul(grads[0], saved[1].transpose(1, 2));
        if (ctx->needs_input_grad(1)) db = gemm::matmul(saved[0].transpose(1, 2), grads[0]);
        return {da, db};
    }
};

bool recording(const torch::Tensor& a, const torch::Tensor& b) {
    return torch::GradMode::is_enabled() && (a.requires_grad() || b.requires_grad());
}

struct DenoiserNetImpl : torch::nn::Module {
    DenoiserNetImpl(const DenoiserConfig& c) : config(c) {
        if (c.feature_dim <= 0) throw std::invalid_argument("denoiser: feature_dim must be > 0");
        if (c.latent % c.heads != 0 || c.latent % 2 != 0)
            throw std::invalid_argument("denoiser: latent (" + std::to_string(c.latent) + ") must be even and divisible by heads (" +
                                        std::to_string(c.heads) + ")");
        input = register_module("input", torch::nn::Linear(c.feature_dim, c.latent));
        output = register_module("output", torch::nn::Linear(c.latent, c.feature_dim));
        time_mlp = register_module("time_mlp", torch::nn::Sequential(torch::nn::Linear(c.latent, c.latent), torch::nn::SiLU(),
                                                                     torch::nn::Linear(c.latent, c.latent)));
        for (size_t k = 0; k < c.label_sizes.size(); ++k)
            labels.push_back(register_module("label" + std::to_string(k), torch::nn::Embedding(c.label_sizes[k] + 1, c.latent)));
        // LibTorch's encoder holds the weights (so checkpoint names stay torch's) and is the
        // reference the hand-written forward below is tested against (forward_reference).
        auto layer = torch::nn::TransformerEncoderLayerOptions(c.latent, c.heads)
                         .dim_feedforward(c.ffn)
                         .dropout(c.dropout)
                         .activation(torch::kGELU);
        encoder = register_module("encoder", torch::nn::TransformerEncoder(torch::nn::TransformerEncoderOptions(layer, c.layers)));
        positions = register_buffer("positions", sinusoidal_table(c.max_frames + 1, c.latent));
        dropout = register_module("dropout", torch::nn::Dropout(c.dropout));
    }

    // The input sequence [token, frames] + positions, (B, F+1, latent).
    torch::Tensor embed(const torch::Tensor& x, const torch::Tensor& t, const torch::Tensor& label_ids, bool reference) {
        const int64_t B = x.size(0), F = x.size(1);
        auto lin = [&](torch::nn::LinearImpl& m, const torch::Tensor& in) { return reference ? m.forward(in) : linear(in, m.weight, m.bias); };
        auto token = lin(*time_mlp[2]->as<torch::nn::Linear>(),
                         at::silu(lin(*time_mlp[0]->as<torch::nn::Linear>(), positions.index_select(0, t.to(torch::kLong)))));
        for (size_t k = 0; k < labels.size(); ++k) {
            auto ids = label_ids.defined() ? label_ids.select(1, k) : torch::full({B}, -1, torch::TensorOptions().dtype(torch::kLong).device(x.device()));
            ids = torch::where(ids < 0, torch::full_like(ids, config.label_sizes[k]), ids);  // -1 -> the "no label" row
            token = token + labels[k]->forward(ids);
        }
        auto frames = lin(*input, x);  // (B, F, latent)
        auto seq = torch::cat({token.unsqueeze(1), frames}, 1) + positions.narrow(0, 0, F + 1).unsqueeze(0);
        return reference ? dropout->forward(seq) : hash_dropout(seq, config.dropout, is_training());
    }

    torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& t, const torch::Tensor& label_ids) {
        auto h = embed(x, t, label_ids, false);
        for (size_t i = 0; i < encoder->layers->size(); ++i) h = encoder_layer(encoder->layers->at<torch::nn::TransformerEncoderLayerImpl>(i), h);
        return linear(h.narrow(1, 1, x.size(1)), output->weight, output->bias);
    }

    // The same network through LibTorch's own modules (seq-first), for the equivalence tests.
    torch::Tensor forward_reference(const torch::Tensor& x, const torch::Tensor& t, const torch::Tensor& label_ids) {
        auto seq = embed(x, t, label_ids, true);
        auto h = encoder->forward(seq.transpose(0, 1)).transpose(0, 1);
        return output->forward(h.narrow(1, 1, x.size(1)));
    }

    // One post-norm encoder layer as torch computes it (self-attention, GELU feed-forward, dropout
    // where torch has it), batch-first, with its products on oneDNN and no attention weights kept.
    torch::Tensor encoder_layer(torch::nn::TransformerEncoderLayerImpl& layer, const torch::Tensor& h) {
        const int64_t B = h.size(0), S = h.size(1), d = h.size(2), H = config.heads, dh = d / H;
        const double p = config.dropout;
        const bool train = is_training();
        auto& attn = *layer.self_attn;
        auto qkv = linear(h, attn.in_proj_weight, attn.in_proj_bias).view({B, S, 3, H, dh}).permute({2, 0, 3, 1, 4});
        auto q = (qkv[0] * (1.0 / std::sqrt(static_cast<double>(dh)))).reshape({B * H, S, dh});
        auto k = qkv[1].reshape({B * H, S, dh});
        auto v = qkv[2].reshape({B * H, S, dh});
        auto weights = hash_dropout(at::softmax(bmm(q, k.transpose(1, 2)), -1), p, train);
        auto mixed = bmm(weights, v).view({B, H, S, dh}).permute({0, 2, 1, 3}).reshape({B, S, d});
        auto sa = linear(mixed, attn.out_proj->weight, attn.out_proj->bias);
        auto x = at::layer_norm(h + hash_dropout(sa, p, train), {d}, layer.norm1->weight, layer.norm1->bias,
                                layer.norm1->options.eps());
        auto ff = linear(hash_dropout(linear(x, layer.linear1->weight, layer.linear1->bias, gemm::PostOp::Gelu), p, train),
                         layer.linear2->weight, layer.linear2->bias);
        return at::layer_norm(x + hash_dropout(ff, p, train), {d}, layer.norm2->weight, layer.norm2->bias, layer.norm2->options.eps());
    }

    // x (..., K) w^T + b (+ GELU): oneDNN on CPU, ATen elsewhere; bf16 rounds the operands.
    torch::Tensor linear(const torch::Tensor& x, const torch::Tensor& w, const torch::Tensor& b,
                         gemm::PostOp post = gemm::PostOp::None) {
        const bool gelu = post == gemm::PostOp::Gelu;
        if (!x.device().is_cpu()) {
            auto y = bf16 ? at::linear(x.to(torch::kBFloat16), w.to(torch::kBFloat16), b.to(torch::kBFloat16)).to(torch::kFloat)
                          : at::linear(x, w, b);
            return gelu ? at::gelu(y) : y;
        }
        if (recording(x, w)) {
            auto y = LinearFunction::apply(x, w, b, bf16);
            return gelu ? at::gelu(y) : y;
        }
        return gemm::linear(bf16 ? x.to(torch::kBFloat16) : x, bf16 ? low_precision(w) : w, b, post);
    }

    torch::Tensor bmm(const torch::Tensor& a, const torch::Tensor& b) {
        if (!a.device().is_cpu()) return at::bmm(a, b);
        return recording(a, b) ? BatchedMatmulFunction::apply(a, b) : gemm::matmul(a, b);
    }

    // bf16 copy of a weight for inference, remade when the weight changed (its version counter).
    torch::Tensor low_precision(const torch::Tensor& w) {
        std::lock_guard<std::mutex> lock(cache_mutex);
        auto& entry = bf16_weights[w.unsafeGetTensorImpl()];
        if (!entry.second.defined() || entry.first != w._version()) entry = {w._version(), w.to(torch::kBFloat16)};
        return entry.second;
    }

    DenoiserConfig config;
    bool bf16 = false;
    torch::nn::Linear input{nullptr}, output{nullptr};
    torch::nn::Sequential time_mlp{nullptr};
    std::vector<torch::nn::Embedding> labels;
    torch::nn::TransformerEncoder encoder{nullptr};
    torch::nn::Dropout dropout{nullptr};
    torch::Tensor positions;
    std::mutex cache_mutex;
    std::map<const void*, std::pair<uint32_t, torch::Tensor>> bf16_weights;
};
TORCH_MODULE(DenoiserNet);
}  // namespace

struct Denoiser::Impl {
    DenoiserNet net;
};

Denoiser::Denoiser(const DenoiserConfig& config) : config_(config), impl_(new Impl{DenoiserNet(config)}) {}
Denoiser::~Denoiser() = default;

at::Tensor Denoiser::forward(const at::Tensor& x, const at::Tensor& t, const at::Tensor& labels) {
    if (x.dim() != 3 || x.size(2) != config_.feature_dim)
        throw std::invalid_argument("denoiser: expected x of shape (B, F, " + std::to_string(config_.feature_dim) + ")");
    if (x.size(1) > config_.max_frames)
        throw std::invalid_argument("denoiser: at most " + std::to_string(config_.max_frames) + " frames, got " + std::to_string(x.size(1)));
    if (labels.defined() && (labels.dim() != 2 || labels.size(1) != static_cast<int64_t>(config_.label_sizes.size())))
        throw std::invalid_argument("denoiser: expected labels of shape (B, " + std::to_string(config_.label_sizes.size()) + ")");
    return impl_->net->forward(x, t, labels);
}

at::Tensor Denoiser::forward_reference(const at::Tensor& x, const at::Tensor& t, const at::Tensor& labels) {
    return impl_->net->forward_reference(x, t, labels);
}

void Denoiser::set_precision(Precision precision) {
    if (precision == Precision::BF16 && parameters().front().device().is_cpu() && !gemm::has_fast_bf16())
        throw std::invalid_argument("--precision bf16: this CPU has no native bf16 (AVX-512-BF16 or AMX); use fp32");
    impl_->net->bf16 = precision == Precision::BF16;
    precision_ = precision;
}

std::string precision_name(Precision p) { return p == Precision::BF16 ? "bf16" : "fp32"; }

Precision precision_from_name(const std::string& name) {
    if (name == "fp32") return Precision::FP32;
    if (name == "bf16") return Precision::BF16;
    throw std::invalid_argument("unknown precision '" + name + "'; expected fp32 or bf16");
}

std::vector<at::Tensor> Denoiser::parameters() { return impl_->net->parameters(); }

int64_t Denoiser::num_parameters() {
    int64_t n = 0;
    for (const auto& p : impl_->net->parameters()) n += p.numel();
    return n;
}

void Denoiser::train(bool on) { impl_->net->train(on); }
void Denoiser::to(const at::Device& device) { impl_->net->to(device); }

double Denoiser::forward_flops(int64_t B, int64_t F) const {
    const double d = config_.latent, S = F + 1;
    const double per_layer = S * (2 * 4 * d * d + 2 * 2 * d * config_.ffn) + 2 * 2 * S * S * d;  // projections, FFN, attention
    return B * (config_.layers * per_layer + 2.0 * F * config_.feature_dim * d * 2 + 2 * 2 * d * d);
}

void Denoiser::save(torch::serialize::OutputArchive& archive) { impl_->net->save(archive); }
void Denoiser::load(torch::serialize::InputArchive& archive) { impl_->net->load(archive); }

}  // namespace vmdm
