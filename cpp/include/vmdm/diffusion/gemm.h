// Matrix products of the denoiser on oneDNN (libdnnl, the library Debian's LibTorch links).
//
// Why not at::linear: Debian's LibTorch sends fp32 matmuls to the system BLAS. OpenBLAS runs AVX2
// kernels here (OPENBLAS_CORETYPE=Haswell, which older OpenBLAS builds need on this CPU) on a
// thread pool of its own that fights LibTorch's OpenMP pool. oneDNN picks AVX-512 / AVX-512-BF16
// kernels by itself and runs on the same OpenMP pool as every other ATen op: measured at this
// network's shapes on 2 cores, fp32 ~2x and bf16 ~4x OpenBLAS (docs/bench, bench/README.md).
//
// Primitives are created once per shape and kept (creating one costs more than running it at
// batch 1). Everything here is CPU only; callers use ATen for other devices.
#pragma once
#include <ATen/ATen.h>

#include <string>

namespace vmdm::gemm {

enum class PostOp { None, Gelu };  // Gelu: exact (erf) GELU applied to the result (inference only)

// a (M, K) or (Bt, M, K); b (K, N) or (Bt, K, N); any strides (transposed views cost nothing).
// a and b are both float32 or both bfloat16; accumulation is float32. bias (N) float32, optional.
// Returns (M, N) / (Bt, M, N) of `out_type` (float32 or bfloat16), contiguous.
at::Tensor matmul(const at::Tensor& a, const at::Tensor& b, const at::Tensor& bias = {}, PostOp post = PostOp::None,
                  at::ScalarType out_type = at::kFloat);

// x (..., K) times w (N, K) transposed plus bias (N): the product of torch's Linear, on oneDNN.
at::Tensor linear(const at::Tensor& x, const at::Tensor& w, const at::Tensor& bias = {}, PostOp post = PostOp::None,
                  at::ScalarType out_type = at::kFloat);

// The kernel oneDNN picks for (M, K) x (K, N) in the given type, e.g. "brg:avx512_core_bf16".
std::string kernel_name(int64_t m, int64_t k, int64_t n, at::ScalarType type);

// True when this CPU has native bf16 dot products (AVX-512-BF16 or AMX): bf16 is a speed-up there,
// and an emulation elsewhere.
bool has_fast_bf16();

}  // namespace vmdm::gemm
