// The MDM-style Transformer denoiser (paper §3.3; SPEC §5).
//
// timestep -> sinusoidal -> MLP = one token; each label field's embedding (a learned "no label"
// row for dropped or absent labels) is added to it; the frames go through an input linear; the
// sequence [token, frames] gets sinusoidal positions and a Transformer encoder (GELU); the frame
// outputs go through an output linear back to the feature size. The torch::nn module lives in the
// .cpp, so including this header stays cheap.
#pragma once
#include <ATen/ATen.h>

#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "vmdm/diffusion/model_meta.h"  // DenoiserConfig (torch-free)

namespace torch::serialize {
class OutputArchive;
class InputArchive;
}  // namespace torch::serialize

namespace vmdm {

// Precision of the network's matrix products. bf16: operands rounded to bfloat16, fp32 accumulation,
// fp32 weights, activations, normalisation and softmax (autocast for the products only).
enum class Precision { FP32, BF16 };
std::string precision_name(Precision p);
Precision precision_from_name(const std::string& name);  // "fp32" | "bf16"; throws otherwise

// DenoiserConfig is declared in vmdm/diffusion/model_meta.h.

class Denoiser {
public:
    explicit Denoiser(const DenoiserConfig& config);
    ~Denoiser();
    Denoiser(const Denoiser&) = delete;
    Denoiser& operator=(const Denoiser&) = delete;

    // x (B, F, D) noisy features, t (B) int64 timesteps, labels (B, K) int64 class ids with -1 for
    // "no label" (undefined tensor = no labels at all) -> prediction (B, F, D).
    // On CPU the products run on oneDNN (gemm.h), in the precision set below.
    at::Tensor forward(const at::Tensor& x, const at::Tensor& t, const at::Tensor& labels);
    // The same network through LibTorch's nn::TransformerEncoder (fp32): the reference of the tests.
    at::Tensor forward_reference(const at::Tensor& x, const at::Tensor& t, const at::Tensor& labels);

    // Applies to inference and training alike (fp32 master weights either way). Throws for bf16 on
    // a CPU without native bf16.
    void set_precision(Precision precision);
    Precision precision() const { return precision_; }

    const DenoiserConfig& config() const { return config_; }
    std::vector<at::Tensor> parameters();
    int64_t num_parameters();
    void train(bool on);
    void to(const at::Device& device);
    // Forward FLOPs of one call on (B, F) (matmuls only), for throughput reports.
    double forward_flops(int64_t batch, int64_t frames) const;

    void save(torch::serialize::OutputArchive& archive);
    void load(torch::serialize::InputArchive& archive);

private:
    struct Impl;
    DenoiserConfig config_;
    Precision precision_ = Precision::FP32;
    std::unique_ptr<Impl> impl_;
};

}  // namespace vmdm
