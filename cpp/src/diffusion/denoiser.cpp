#include "vmdm/diffusion/denoiser.h"

#include <torch/torch.h>

#include <cmath>
#include <stdexcept>

namespace vmdm {

DenoiserConfig DenoiserConfig::preset(const std::string& name) {
    DenoiserConfig c;
    if (name == "paper") c.latent = 512, c.layers = 8, c.ffn = 1024, c.heads = 4;
    else if (name == "cpu") c.latent = 256, c.layers = 4, c.ffn = 512, c.heads = 4;
    else if (name == "tiny") c.latent = 64, c.layers = 2, c.ffn = 128, c.heads = 2;
    else throw std::invalid_argument("unknown model preset '" + name + "'; expected paper, cpu or tiny");
    return c;
}

nlohmann::json DenoiserConfig::to_json() const {
    return {{"feature_dim", feature_dim}, {"latent", latent}, {"layers", layers}, {"ffn", ffn}, {"heads", heads},
            {"dropout", dropout}, {"max_frames", max_frames}, {"label_sizes", label_sizes}};
}

DenoiserConfig DenoiserConfig::from_json(const nlohmann::json& j) {
    DenoiserConfig c;
    c.feature_dim = j.at("feature_dim");
    c.latent = j.at("latent");
    c.layers = j.at("layers");
    c.ffn = j.at("ffn");
    c.heads = j.at("heads");
    c.dropout = j.at("dropout");
    c.max_frames = j.value("max_frames", int64_t{1024});
    c.label_sizes = j.at("label_sizes").get<std::vector<int64_t>>();
    return c;
}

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
        auto layer = torch::nn::TransformerEncoderLayerOptions(c.latent, c.heads)
                         .dim_feedforward(c.ffn)
                         .dropout(c.dropout)
                         .activation(torch::kGELU);
        encoder = register_module("encoder", torch::nn::TransformerEncoder(torch::nn::TransformerEncoderOptions(layer, c.layers)));
        positions = register_buffer("positions", sinusoidal_table(c.max_frames + 1, c.latent));
        dropout = register_module("dropout", torch::nn::Dropout(c.dropout));
    }

    torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& t, const torch::Tensor& label_ids) {
        const int64_t B = x.size(0), F = x.size(1);
        auto token = time_mlp->forward(positions.index_select(0, t.to(torch::kLong)));  // (B, latent)
        for (size_t k = 0; k < labels.size(); ++k) {
            auto ids = label_ids.defined() ? label_ids.select(1, k) : torch::full({B}, -1, torch::TensorOptions().dtype(torch::kLong).device(x.device()));
            ids = torch::where(ids < 0, torch::full_like(ids, config.label_sizes[k]), ids);  // -1 -> the "no label" row
            token = token + labels[k]->forward(ids);
        }
        auto frames = input->forward(x);                                           // (B, F, latent)
        auto seq = torch::cat({token.unsqueeze(1), frames}, 1) + positions.narrow(0, 0, F + 1).unsqueeze(0);
        seq = dropout->forward(seq);
        auto h = encoder->forward(seq.transpose(0, 1)).transpose(0, 1);           // (B, F+1, latent)
        return output->forward(h.narrow(1, 1, F));
    }

    DenoiserConfig config;
    torch::nn::Linear input{nullptr}, output{nullptr};
    torch::nn::Sequential time_mlp{nullptr};
    std::vector<torch::nn::Embedding> labels;
    torch::nn::TransformerEncoder encoder{nullptr};
    torch::nn::Dropout dropout{nullptr};
    torch::Tensor positions;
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
