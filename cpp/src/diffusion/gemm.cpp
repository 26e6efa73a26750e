#include "vmdm/diffusion/gemm.h"

#include <ATen/Parallel.h>
#include <omp.h>

#include <cstdlib>
#ifndef VMDM_GEMM_ATEN
#include <dnnl.hpp>
#endif
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <unordered_map>

namespace vmdm::gemm {

namespace {
void check_operands(const at::Tensor& a, const at::Tensor& b) {
    if (a.dim() != b.dim() || (a.dim() != 2 && a.dim() != 3))
        throw std::invalid_argument("gemm::matmul: expected (M, K) x (K, N) or (B, M, K) x (B, K, N)");
    if (a.size(-1) != b.size(-2) || (a.dim() == 3 && a.size(0) != b.size(0)))
        throw std::invalid_argument("gemm::matmul: shapes do not match");
    if (a.scalar_type() != b.scalar_type()) throw std::invalid_argument("gemm::matmul: a and b must have the same dtype");
    if (!a.device().is_cpu() || !b.device().is_cpu()) throw std::invalid_argument("gemm::matmul: CPU tensors only");
    if (a.scalar_type() != at::kFloat && a.scalar_type() != at::kBFloat16)
        throw std::invalid_argument(std::string("gemm: expected float32 or bfloat16 tensors, got ") + c10::toString(a.scalar_type()));
}
}  // namespace

#ifdef VMDM_GEMM_ATEN
// Another LibTorch (PyPI's 2.x) carries its own oneDNN and MKL inside libtorch_cpu; the system's
// oneDNN 2.x in the same process fails at execute (status "unimplemented" for every matmul), so
// that build takes ATen's products: the same contract (fp32 accumulation, fp32 bias, erf GELU, the
// output type asked for), without the fused post-op.
at::Tensor matmul(const at::Tensor& a, const at::Tensor& b, const at::Tensor& bias, PostOp post, at::ScalarType out_type) {
    check_operands(a, b);
    if (bias.defined() && (bias.dim() != 1 || bias.size(0) != b.size(-1)))
        throw std::invalid_argument("gemm::matmul: bias must be (N)");
    at::Tensor c = at::matmul(a, b);
    if (c.scalar_type() != at::kFloat && (bias.defined() || post != PostOp::None)) c = c.to(at::kFloat);
    if (bias.defined()) c.add_(bias.to(c.scalar_type()));
    if (post == PostOp::Gelu) c = at::gelu(c);
    return c.scalar_type() == out_type ? c : c.to(out_type);
}

std::string kernel_name(int64_t, int64_t, int64_t, at::ScalarType) { return "aten"; }

bool has_fast_bf16() { return __builtin_cpu_supports("avx512bf16"); }
#else

namespace {
using dnnl::memory;

memory::data_type dnnl_type(at::ScalarType t) {
    if (t == at::kFloat) return memory::data_type::f32;
    if (t == at::kBFloat16) return memory::data_type::bf16;
    throw std::invalid_argument(std::string("gemm: expected float32 or bfloat16 tensors, got ") + c10::toString(t));
}

dnnl::engine& cpu_engine() {
    static dnnl::engine engine(dnnl::engine::kind::cpu, 0);
    return engine;
}

memory::desc describe(const at::Tensor& t) {
    return memory::desc(memory::dims(t.sizes().begin(), t.sizes().end()), dnnl_type(t.scalar_type()),
                        memory::dims(t.strides().begin(), t.strides().end()));
}

// oneDNN takes any plain strides, but its fast kernels want one of the two matrix dims dense.
bool dense_matrix(const at::Tensor& t) {
    const int64_t n = t.dim();
    return t.stride(n - 1) == 1 || t.stride(n - 2) == 1 || t.size(n - 1) == 1 || t.size(n - 2) == 1;
}

struct Primitive {
    dnnl::matmul matmul;
    std::string kernel;
};

// Primitives by problem (shapes, strides, types, bias, post-op). A sampler or trainer uses a
// handful of shapes, so the cache stays small; it is cleared if some caller keeps varying them.
std::shared_ptr<Primitive> primitive_for(const memory::desc& a, const memory::desc& b, const memory::desc& c,
                                         const memory::desc* bias, PostOp post, const std::string& key) {
    static std::mutex mutex;
    static std::unordered_map<std::string, std::shared_ptr<Primitive>> cache;
    {
        std::lock_guard<std::mutex> lock(mutex);
        auto it = cache.find(key);
        if (it != cache.end()) return it->second;
    }
    dnnl::primitive_attr attr;
    if (post == PostOp::Gelu) {
        dnnl::post_ops ops;
        ops.append_eltwise(1.0f, dnnl::algorithm::eltwise_gelu_erf, 0.0f, 0.0f);
        attr.set_post_ops(ops);
    }
    auto desc = bias ? dnnl::matmul::desc(a, b, *bias, c) : dnnl::matmul::desc(a, b, c);
    dnnl::matmul::primitive_desc pd(desc, attr, cpu_engine());
    auto p = std::make_shared<Primitive>(Primitive{dnnl::matmul(pd), pd.impl_info_str()});
    std::lock_guard<std::mutex> lock(mutex);
    if (cache.size() > 512) cache.clear();
    cache.emplace(key, p);
    return p;
}

// Products below this many FLOPs run on one thread: waking the second core costs more than it
// saves (measured on these 2-vCPU VMs, bench/README.md). VMDM_GEMM_SERIAL_MFLOP overrides (tuning).
double parallel_min_flops() {
    static const double v = [] {
        const char* env = std::getenv("VMDM_GEMM_SERIAL_MFLOP");
        return (env ? std::atof(env) : 8.0) * 1e6;
    }();
    return v;
}

// Sets the calling thread's OpenMP team size for its scope (the setting is per thread).
struct TeamSize {
    int before;
    explicit TeamSize(int n) : before(omp_get_max_threads()) {
        if (n != before) omp_set_num_threads(n);
    }
    ~TeamSize() {
        if (omp_get_max_threads() != before) omp_set_num_threads(before);
    }
};

std::string problem_key(const at::Tensor& a, const at::Tensor& b, bool bias, PostOp post, at::ScalarType out) {
    std::string key;
    key.reserve(128);
    key += std::to_string(omp_get_max_threads()) + '#';  // oneDNN plans its work split for the team size
    for (const auto* t : {&a, &b}) {
        key += c10::toString(t->scalar_type());
        for (auto s : t->sizes()) key += ',' + std::to_string(s);
        key += ';';
        for (auto s : t->strides()) key += ',' + std::to_string(s);
        key += '|';
    }
    key += bias ? 'b' : '-';
    key += post == PostOp::Gelu ? 'g' : '-';
    key += c10::toString(out);
    return key;
}
}  // namespace

at::Tensor matmul(const at::Tensor& a_in, const at::Tensor& b_in, const at::Tensor& bias, PostOp post, at::ScalarType out_type) {
    check_operands(a_in, b_in);
    at::Tensor a = dense_matrix(a_in) ? a_in : a_in.contiguous();
    at::Tensor b = dense_matrix(b_in) ? b_in : b_in.contiguous();
    auto sizes = a.sizes().vec();
    sizes.back() = b.size(-1);
    auto c = at::empty(sizes, a.options().dtype(out_type));
    if (c.numel() == 0) return c;
    if (a.size(-1) == 0) return c.zero_();
    at::Tensor bias_row;
    memory::desc bias_desc;
    if (bias.defined()) {
        if (bias.dim() != 1 || bias.size(0) != c.size(-1)) throw std::invalid_argument("gemm::matmul: bias must be (N)");
        bias_row = bias.to(at::kFloat).contiguous();
        memory::dims dims(c.dim(), 1);
        dims.back() = c.size(-1);
        bias_desc = memory::desc(dims, memory::data_type::f32, memory::format_tag(c.dim() == 2 ? memory::format_tag::ab : memory::format_tag::abc));
    }
    // LibTorch's thread setting reaches this thread's OpenMP team first (at::get_num_threads syncs it).
    const double flops = 2.0 * static_cast<double>(c.numel()) * static_cast<double>(a.size(-1));
    TeamSize team(flops < parallel_min_flops() ? 1 : at::get_num_threads());
    auto prim = primitive_for(describe(a), describe(b), describe(c), bias.defined() ? &bias_desc : nullptr, post,
                              problem_key(a, b, bias.defined(), post, out_type));
    auto& engine = cpu_engine();
    thread_local dnnl::stream stream(engine);
    memory am(describe(a), engine, a.data_ptr()), bm(describe(b), engine, b.data_ptr()), cm(describe(c), engine, c.data_ptr());
    std::unordered_map<int, memory> args{{DNNL_ARG_SRC, am}, {DNNL_ARG_WEIGHTS, bm}, {DNNL_ARG_DST, cm}};
    if (bias.defined()) args.emplace(DNNL_ARG_BIAS, memory(bias_desc, engine, bias_row.data_ptr()));
    prim->matmul.execute(stream, args);
    stream.wait();
    return c;
}

std::string kernel_name(int64_t m, int64_t k, int64_t n, at::ScalarType type) {
    auto a = at::zeros({m, k}, at::TensorOptions().dtype(type)), b = at::zeros({n, k}, at::TensorOptions().dtype(type));
    auto key = problem_key(a, b.t(), false, PostOp::None, at::kFloat);
    auto c = at::empty({m, n});
    return primitive_for(describe(a), describe(b.t()), describe(c), nullptr, PostOp::None, key)->kernel;
}

bool has_fast_bf16() {
    static const bool fast = [] {
        // Without AVX-512 (an AVX2-only CPU) oneDNN has no bf16 product at all and refuses to make one.
        try {
            const auto kernel = kernel_name(64, 64, 64, at::kBFloat16);
            return kernel.find("bf16") != std::string::npos || kernel.find("amx") != std::string::npos;
        } catch (const std::exception&) {
            return false;
        }
    }();
    return fast;
}

#endif  // VMDM_GEMM_ATEN

at::Tensor linear(const at::Tensor& x, const at::Tensor& w, const at::Tensor& bias, PostOp post, at::ScalarType out_type) {
    const int64_t K = x.size(-1), N = w.size(0);
    if (w.dim() != 2 || w.size(1) != K)
        throw std::invalid_argument("gemm::linear: weight must be (N, " + std::to_string(K) + ")");
    auto out_sizes = x.sizes().vec();
    out_sizes.back() = N;
    return matmul(x.reshape({-1, K}), w.t(), bias, post, out_type).view(out_sizes);
}

}  // namespace vmdm::gemm
