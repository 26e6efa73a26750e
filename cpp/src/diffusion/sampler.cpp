#include "vmdm/diffusion/sampler.h"

#include <ATen/core/grad_mode.h>  // at::NoGradGuard (not reached through ATen.h in LibTorch 2.x)
#include <ATen/Parallel.h>

#include <cmath>
#include <stdexcept>

#include "vmdm/diffusion/noise.h"
#include "vmdm/geometry/foot_lock.h"
#include "vmdm/geometry/ik.h"
#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/smoothing.h"
#include "vmdm/runtime.h"

namespace vmdm {

namespace {
std::vector<int64_t> ddim_timesteps(int64_t T, int64_t steps) {
    // `steps` timesteps evenly spread over [0, T-1], largest first; always starting at T-1 (pure
    // noise), so one step denoises from the top instead of evaluating t = 0 on noise.
    if (steps == 1) return {T - 1};
    std::vector<int64_t> ts;
    for (int64_t i = 0; i < steps; ++i) {
        const int64_t t = static_cast<int64_t>(std::llround(static_cast<double>(T - 1) * (steps - 1 - i) / std::max<int64_t>(1, steps - 1)));
        if (ts.empty() || t != ts.back()) ts.push_back(t);
    }
    return ts;
}
}  // namespace

at::Tensor run_reverse_process(const CosineSchedule& s, Objective objective, const DenoiseFn& denoise, at::IntArrayRef shape,
                               const SampleConfig& config, const at::TensorOptions& options, const SampleProgress& progress,
                               const std::atomic<bool>* cancel, const at::Tensor& known, const at::Tensor& mask) {
    const int64_t T = s.num_steps();
    const bool ddpm = config.sampler == "ddpm";
    if (!ddpm && config.sampler != "ddim")
        throw std::invalid_argument("unknown sampler '" + config.sampler + "'; expected ddpm or ddim");
    if (!ddpm && (config.steps < 1 || config.steps > T))
        throw std::invalid_argument("--steps must be in [1, " + std::to_string(T) + "] for ddim, got " + std::to_string(config.steps));
    const int64_t B = shape[0];
    std::vector<RowNoise> streams;
    streams.reserve(static_cast<size_t>(B));
    for (int64_t i = 0; i < B; ++i) streams.emplace_back(config.seed, config.first_row + static_cast<uint64_t>(i));
    auto noise = [&](at::IntArrayRef sz) {
        auto n = at::empty(sz, at::TensorOptions().dtype(at::kFloat));
        const int64_t per_row = n.numel() / std::max<int64_t>(1, B);
        float* data = n.data_ptr<float>();
        at::parallel_for(0, B, 1, [&](int64_t begin, int64_t end) {
            for (int64_t i = begin; i < end; ++i) streams[static_cast<size_t>(i)].fill_standard_normal(data + i * per_row, per_row);
        });
        return n.to(options);
    };
    auto x = noise(shape);
    auto ts = ddpm ? ddim_timesteps(T, T) : ddim_timesteps(T, config.steps);
    const auto& ab = s.alpha_bar();
    const bool inpaint = known.defined() && mask.defined();
    at::Tensor known_x, keep;
    if (inpaint) {
        known_x = known.to(options).expand(shape);
        keep = mask.to(options).expand(shape);
    }
    // The known part of x at noise level alpha_bar (1: the values themselves).
    auto impose = [&](const at::Tensor& xt, double alpha_bar) {
        auto noised = alpha_bar >= 1.0 ? known_x : std::sqrt(alpha_bar) * known_x + std::sqrt(1.0 - alpha_bar) * noise(shape);
        return keep * noised + (1 - keep) * xt;
    };
    if (inpaint) x = impose(x, ab[ts[0]]);
    for (size_t i = 0; i < ts.size(); ++i) {
        // Inpainting resamples each step (RePaint, Lugmayr et al. 2022): after a step, x is noised back
        // to t and the step is taken again, so what the known part says reaches the unknown part.
        const int64_t repeats = inpaint && i + 1 < ts.size() ? std::max<int64_t>(1, config.inpaint_resample) : 1;
        for (int64_t r = 0; r < repeats; ++r) {
            if (cancel && cancel->load()) throw SamplingCancelled();
            const int64_t t = ts[i];
            if (r > 0) {
                const double back = ab[t] / ab[ts[i + 1]];  // alpha_bar_t / alpha_bar_prev
                x = std::sqrt(back) * x + std::sqrt(std::max(0.0, 1 - back)) * noise(shape);
            }
            auto tt = at::full({B}, t, at::TensorOptions().dtype(at::kLong).device(options.device()));
            auto out = denoise(x, tt);
            auto x0 = s.predict_x0(objective, out, x, tt);
            const double ab_t = ab[t];
            const double ab_prev = i + 1 < ts.size() ? ab[ts[i + 1]] : 1.0;
            if (ddpm) {
                // Posterior q(x_{t-1} | x_t, x0): mean c0 x0 + c1 x_t, variance beta~_t (none at the last step).
                const double beta = s.betas()[t];
                const double c0 = beta * std::sqrt(ab_prev) / (1 - ab_t);
                const double c1 = (1 - ab_prev) * std::sqrt(1 - beta) / (1 - ab_t);
                x = c0 * x0 + c1 * x;
                if (t > 0) x = x + std::sqrt(s.posterior_variance()[t]) * noise(shape);
            } else {
                auto eps = s.predict_eps(objective, out, x, tt);
                const double sigma = config.eta * std::sqrt((1 - ab_prev) / (1 - ab_t)) * std::sqrt(std::max(0.0, 1 - ab_t / ab_prev));
                x = std::sqrt(ab_prev) * x0 + std::sqrt(std::max(0.0, 1 - ab_prev - sigma * sigma)) * eps;
                if (sigma > 0 && i + 1 < ts.size()) x = x + sigma * noise(shape);
            }
            // after the last step x is the network's own completion everywhere; sample() puts the
            // known values back after smoothing and keeps this for callers that blend the two
            if (inpaint && i + 1 < ts.size()) x = impose(x, ab_prev);
        }
        if (progress) progress(static_cast<int64_t>(i + 1), static_cast<int64_t>(ts.size()));
    }
    return x;
}

Motion motion_from_tensors(const at::Tensor& poses, const at::Tensor& trans, const at::Tensor& positions, double fps,
                           const std::map<std::string, std::string>& labels, const std::string& source) {
    auto flat = [](const at::Tensor& x) {
        auto c = x.to(at::kCPU, at::kDouble).contiguous();
        return std::vector<double>(c.data_ptr<double>(), c.data_ptr<double>() + c.numel());
    };
    Motion m;
    m.num_frames = static_cast<int>(poses.size(0));
    m.num_joints = static_cast<int>(poses.size(1));
    m.fps = fps;
    m.poses = flat(poses);
    m.trans = flat(trans);
    m.positions = flat(positions);
    m.labels = labels;
    m.source = source;
    return m;
}

std::vector<Motion> features_to_motions(const at::Tensor& features, Representation rep, const Skeleton& skel, double fps,
                                        const std::map<std::string, std::string>& labels, int ik_refine, double* ik_residual,
                                        bool foot_lock, bool root_follow, const at::Tensor& contacts) {
    const int64_t N = features.size(0), F = features.size(1), J = skel.num_joints();
    std::vector<Motion> out;
    out.reserve(static_cast<size_t>(N));
    double residual_sum = 0;
    // In chunks of 64 motions: decoding works in float64 with several (n, F, J, 3, 3) temporaries, and
    // a whole batch of 1000 at once peaked at 2.3 GB, most of it fresh pages the kernel zero-fills.
    constexpr int64_t kChunk = 64;
    for (int64_t start = 0; start < N; start += kChunk) {
        const int64_t n = std::min(kChunk, N - start);
        auto f = features.narrow(0, start, n).to(at::kCPU).to(at::kDouble);
        at::Tensor poses, trans, positions;
        if (rep == Representation::JP) {
            IKOptions opt;
            opt.refine_iterations = ik_refine;
            positions = f.unflatten(-1, {J, 3});
            auto ik = inverse_kinematics(positions, skel, {}, {}, opt);
            poses = ik.poses;
            trans = ik.trans;
            residual_sum += ik.residual * static_cast<double>(n);
        } else {
            auto d = decode(rep, f, skel);
            poses = d.poses;
            trans = d.trans;
            positions = d.positions;
        }
        if (foot_lock && F >= 2) {
            const auto c = contacts.defined() ? contacts.narrow(0, start, n).to(at::kCPU) : at::Tensor();
            if (root_follow) trans = root_follow_feet(poses, trans, skel, fps, kSampleFootLock.contact, c);
            auto locked = vmdm::foot_lock(poses, trans, skel, fps, kSampleFootLock, c);
            poses = locked.poses;
            positions = locked.positions;
        }
        for (int64_t i = 0; i < n; ++i) out.push_back(motion_from_tensors(poses[i], trans[i], positions[i], fps, labels, "vmdm sample"));
    }
    if (ik_residual && rep == Representation::JP) *ik_residual = residual_sum / static_cast<double>(std::max<int64_t>(N, 1));
    return out;
}

SampleResult sample(MotionModel& model, const SampleConfig& config, const SampleProgress& progress, const std::atomic<bool>* cancel) {
    if (config.num < 1) throw std::invalid_argument("--num must be >= 1");
    const DeferHandledSignals defer_signals;  // a handler run inside oneDNN's GEMM corrupts the heap (runtime.h)
    const auto& meta = model.meta;
    const int64_t F = config.frames > 0 ? config.frames : meta.window;
    const int64_t D = meta.net.feature_dim;
    const auto options = model.mean.options();
    // Label ids by name (unknown values list the valid ones); absent fields are "no label" (-1).
    at::Tensor cond, uncond;
    const int64_t K = static_cast<int64_t>(meta.label_fields.size());
    for (const auto& [field, value] : config.labels) meta.label_id(field, value);  // validates every given label
    if (K > 0) {
        std::vector<int64_t> ids(K, -1);
        for (int64_t k = 0; k < K; ++k) {
            auto it = config.labels.find(meta.label_fields[k]);
            if (it != config.labels.end()) ids[k] = meta.label_id(it->first, it->second);
        }
        cond = at::tensor(ids, at::kLong).to(options.device()).unsqueeze(0).expand({config.num, K}).contiguous();
        uncond = at::full({config.num, K}, -1, at::TensorOptions().dtype(at::kLong).device(options.device()));
    }
    const bool guided = cond.defined() && config.guidance != 1.0 && (cond >= 0).any().item<bool>();
    model.net->train(false);
    at::NoGradGuard no_grad;
    // The precision applies to this call only; idle cached memory is given back when it ends.
    struct Restore {
        Denoiser& net;
        Precision before;
        ~Restore() {
            net.set_precision(before);
            release_cached_memory();
        }
    } restore{*model.net, model.net->precision()};
    model.net->set_precision(config.precision);
    auto denoise_rows = [&](const at::Tensor& x, const at::Tensor& t, const at::Tensor& c_ids, const at::Tensor& u_ids) {
        if (!guided) return model.net->forward(x, t, c_ids);
        auto both = model.net->forward(at::cat({x, x}), at::cat({t, t}), at::cat({c_ids, u_ids}));
        auto c = both.narrow(0, 0, x.size(0)), u = both.narrow(0, x.size(0), x.size(0));
        return u + config.guidance * (c - u);
    };
    // The network sees at most kForwardBatch sequences at once. Its products are as fast per sequence
    // from about 64 on, while its activations grow with the batch: at batch 1000 (2000 guided) one
    // step touched ~3 GB, which the kernel had to zero-fill first (the largest share of kernel time).
    constexpr int64_t kForwardBatch = 256;
    const int64_t per_chunk = guided ? kForwardBatch / 2 : kForwardBatch;
    DenoiseFn denoise = [&](const at::Tensor& x, const at::Tensor& t) {
        if (x.size(0) <= per_chunk) return denoise_rows(x, t, cond, uncond);
        auto rows = [](const at::Tensor& v, int64_t i, int64_t n) { return v.defined() ? v.narrow(0, i, n) : v; };
        std::vector<at::Tensor> parts;
        for (int64_t i = 0; i < x.size(0); i += per_chunk) {
            const int64_t n = std::min(per_chunk, x.size(0) - i);
            parts.push_back(denoise_rows(x.narrow(0, i, n), t.narrow(0, i, n), rows(cond, i, n), rows(uncond, i, n)));
        }
        return at::cat(parts);
    };
    at::Tensor known, mask, known_values;
    const int64_t Drep = D - meta.contact_channels;  // the representation's own features
    if (config.known.defined() || config.known_mask.defined()) {
        if (!config.known.defined() || !config.known_mask.defined() || config.known.sizes() != config.known_mask.sizes() ||
            config.known.dim() != 3 || config.known.size(1) != F || (config.known.size(2) != D && config.known.size(2) != Drep) ||
            (config.known.size(0) != 1 && config.known.size(0) != config.num))
            throw std::invalid_argument("sample: known values and their mask must both be (1 or " + std::to_string(config.num) + ", " +
                                        std::to_string(F) + ", " + std::to_string(Drep) + ")");
        known_values = config.known.to(options);
        mask = config.known_mask.to(options);
        if (known_values.size(2) == Drep && Drep < D) {  // the contact channels are never known
            known_values = at::constant_pad_nd(known_values, {0, D - Drep});
            mask = at::constant_pad_nd(mask, {0, D - Drep});
        }
        // unknown entries may hold anything (NaN included)
        known = at::where(mask > 0.5, model.normalize(known_values), at::zeros({}, options));
    }
    auto x = run_reverse_process(model.schedule, meta.objective, denoise, {config.num, F, D}, config, options, progress, cancel,
                                 known, mask);
    SampleResult result;
    auto features = gaussian_smooth(model.denormalize(x), config.smooth_sigma.value_or(meta.smooth_sigma), 1);
    if (Drep < D) result.contacts = features.narrow(-1, Drep, D - Drep) > 0.5;
    result.features = features.narrow(-1, 0, Drep);
    if (mask.defined()) {
        result.unimposed = result.features;
        result.features = at::where(mask.narrow(-1, 0, Drep) > 0.5, known_values.narrow(-1, 0, Drep).expand_as(result.features),
                                    result.features);
    }
    std::map<std::string, std::string> labels = config.labels;
    // The network's idle blocks go back now rather than when sample() returns: decoding allocates
    // other sizes and cannot reuse them, and they would count against the cache's cap meanwhile.
    x = at::Tensor();
    release_cached_memory();
    result.motions = features_to_motions(result.features, meta.representation, meta.skeleton_ref(), meta.fps, labels,
                                         config.ik_refine_iterations, &result.ik_residual, config.foot_lock && !mask.defined(),
                                         config.root_follow, config.predicted_contacts ? result.contacts : at::Tensor());
    return result;
}

}  // namespace vmdm
