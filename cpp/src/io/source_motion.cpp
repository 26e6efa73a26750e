#include "vmdm/io/source_motion.h"

namespace vmdm {

int SourceSkeleton::find(const std::string& name) const {
    for (int i = 0; i < num_joints(); ++i)
        if (names[i] == name) return i;
    return -1;
}

std::vector<Eigen::Matrix3d> SourceMotion::world_rotations() const {
    const int J = skeleton.num_joints();
    std::vector<Eigen::Matrix3d> G(static_cast<size_t>(num_frames) * J);
    for (int f = 0; f < num_frames; ++f)
        for (int j = 0; j < J; ++j) {
            const auto& L = local_rotations[f * J + j];
            const int p = skeleton.parents[j];
            G[f * J + j] = p < 0 ? L : Eigen::Matrix3d(G[f * J + p] * L);
        }
    return G;
}

std::vector<Eigen::Vector3d> SourceMotion::world_positions() const {
    const int J = skeleton.num_joints();
    auto G = world_rotations();
    std::vector<Eigen::Vector3d> P(static_cast<size_t>(num_frames) * J);
    for (int f = 0; f < num_frames; ++f)
        for (int j = 0; j < J; ++j) {
            const int p = skeleton.parents[j];
            P[f * J + j] = p < 0 ? root_positions[f] : Eigen::Vector3d(P[f * J + p] + G[f * J + p] * offset(f, j));
        }
    return P;
}

}  // namespace vmdm
