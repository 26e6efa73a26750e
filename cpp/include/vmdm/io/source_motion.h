// Motion on an arbitrary source skeleton (a BVH or ASF/AMC file), before retargeting to SMPL.
//
// Normal form shared by every reader: the rest pose has every joint frame aligned with the world
// (identity orientation); a joint's rest offset is expressed in its parent's frame (= world axes at
// rest); per frame there is one local rotation per joint (joint frame -> parent frame) and the root
// position. Units are metres, Y up (readers convert). Plain C++/Eigen: no LibTorch here.
#pragma once
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <map>
#include <string>
#include <vector>

namespace vmdm {

struct SourceSkeleton {
    std::vector<std::string> names;
    std::vector<int> parents;               // -1 for the root; parents precede children
    std::vector<Eigen::Vector3d> offsets;   // rest offset from the parent joint (root: its rest position)
    std::vector<Eigen::Vector3d> end_sites; // per joint: offset of its End Site (zero when none)
    int num_joints() const { return static_cast<int>(names.size()); }
    int find(const std::string& name) const;  // -1 when absent
};

struct SourceMotion {
    SourceSkeleton skeleton;
    double fps = 30.0;
    int num_frames = 0;
    // local_rotations[f * J + j]: joint j's rotation at frame f, mapping its frame into its parent's.
    std::vector<Eigen::Matrix3d> local_rotations;
    std::vector<Eigen::Vector3d> root_positions;  // per frame, metres
    // Optional per-frame joint offsets (F x J, same layout), for files whose joints carry their own
    // translation channels (e.g. Bandai-Namco BVH: 6 channels on every joint). Empty when the rest
    // offsets hold in every frame. When set, world_positions() uses offset(f, j) instead of
    // skeleton.offsets[j]; the root entry equals root_positions[f].
    std::vector<Eigen::Vector3d> animated_offsets;
    const Eigen::Vector3d& offset(int f, int j) const {
        return animated_offsets.empty() ? skeleton.offsets[j] : animated_offsets[static_cast<size_t>(f) * skeleton.num_joints() + j];
    }
    std::map<std::string, std::string> labels;     // e.g. {"content": "walk", "style": "tired"}
    std::string source_path;                       // for messages

    // World joint positions, (F x J) row-major: positions[f * J + j].
    std::vector<Eigen::Vector3d> world_positions() const;
    // World joint rotations (joint frame -> world), same layout.
    std::vector<Eigen::Matrix3d> world_rotations() const;
};

}  // namespace vmdm
