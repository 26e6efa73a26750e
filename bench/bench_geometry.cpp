// Throughput of FK and of encode/decode for every representation on a batch of 64 windows x 64
// frames (float32, CPU). Prints one JSON object. Usage: bench_geometry [--repeats N] [--threads T]
#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <nlohmann/json.hpp>

#include "vmdm/geometry/kinematics.h"
#include "vmdm/geometry/representations.h"
#include "vmdm/runtime.h"

using namespace vmdm;

template <class Fn>
double best_seconds(int repeats, Fn&& fn) {
    fn();  // warm-up
    double best = 1e30;
    for (int i = 0; i < repeats; ++i) {
        auto t0 = std::chrono::steady_clock::now();
        fn();
        best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    return best;
}

int main(int argc, char** argv) {
    int repeats = 10;
    configure_threads();
    for (int i = 1; i < argc; ++i) {
        if (!std::strcmp(argv[i], "--help") || !std::strcmp(argv[i], "-h")) {
            std::cout << "bench_geometry [--repeats N] [--threads T]\n"
                         "FK and encode/decode throughput (frames/s) for 64 x 64 frames, all six representations; JSON.\n";
            return 0;
        }
        if (!std::strcmp(argv[i], "--repeats") && i + 1 < argc) repeats = std::atoi(argv[++i]);
        else if (!std::strcmp(argv[i], "--threads") && i + 1 < argc) configure_threads(std::atoi(argv[++i]));
    }
    const int64_t B = 64, F = 64, frames = B * F;
    const auto& skel = Skeleton::smpl24();
    at::manual_seed(0);
    auto poses = at::randn({B, F, 24, 3}) * 0.5;
    auto trans = at::randn({B, F, 3});
    nlohmann::json out;
    out["batch"] = B;
    out["frames_per_window"] = F;
    out["dtype"] = "float32";
    out["threads"] = at::get_num_threads();
    double t_fk = best_seconds(repeats, [&] { forward_kinematics_axis_angle(poses, trans, skel); });
    out["fk_frames_per_s"] = frames / t_fk;
    auto pr = poses.clone().requires_grad_(true);
    double t_fk_grad = best_seconds(repeats, [&] {
        auto p = forward_kinematics_axis_angle(pr, trans, skel).positions;
        p.sum().backward();
    });
    out["fk_forward_backward_frames_per_s"] = frames / t_fk_grad;
    for (auto rep : all_representations()) {
        auto feats = encode(rep, poses, trans, skel);
        double te = best_seconds(repeats, [&] { encode(rep, poses, trans, skel); });
        double td = best_seconds(repeats, [&] { decode(rep, feats, skel); });
        out["encode_frames_per_s"][representation_name(rep)] = frames / te;
        out["decode_frames_per_s"][representation_name(rep)] = frames / td;
    }
    std::cout << out.dump(2) << std::endl;
}
