// Kinematic skeletons: joint names, parents and rest joint positions.
#pragma once
#include <array>
#include <string>
#include <vector>

namespace vmdm {

// A skeleton whose rest pose has every local rotation equal to the identity (as SMPL's T-pose):
// joint i sits at rest_joints[i]; its offset from its parent is rest_joints[i] - rest_joints[parent[i]].
// Parents always precede children (parents[i] < i), so one forward pass evaluates FK.
struct Skeleton {
    std::vector<std::string> names;
    std::vector<int> parents;                       // -1 for the root
    std::vector<std::array<double, 3>> rest_joints; // metres, Y up, facing +Z

    int num_joints() const { return static_cast<int>(names.size()); }
    // Index of a joint by name; throws std::invalid_argument naming the valid joints.
    int index(const std::string& name) const;
    // Offsets (J, 3) row-major: the root's entry is its rest position.
    std::vector<double> offsets() const;
    // The first n joints (n <= J); valid because parents precede children.
    Skeleton first_joints(int n) const;
    // Throws std::invalid_argument when parents are not topologically ordered or sizes differ.
    void validate() const;

    // SMPL-24 neutral body (zero shape). Joints 7, 8, 10, 11 are the ankles and feet.
    static const Skeleton& smpl24();
    // The 22-joint HumanML3D skeleton: SMPL-24 without the two hand joints.
    static const Skeleton& humanml22();
    // The one lookup of the built-in skeletons: by name ("smpl24" or "smpl", "humanml22" or
    // "humanml3d") or by joint count (24, 22). Anything else throws std::invalid_argument naming
    // what is valid; nothing falls back to SMPL-24 silently.
    static const Skeleton& by_name(const std::string& name);
    static const Skeleton& by_joint_count(int num_joints);
    static std::string name_for_joint_count(int num_joints);  // "smpl24" or "humanml22"
};

// Foot joints used for contact labels and the floor: left_ankle, right_ankle, left_foot, right_foot.
inline constexpr std::array<int, 4> kFootJoints = {7, 8, 10, 11};
// Joints used to find the facing direction: hips and shoulders (left, right).
inline constexpr int kLeftHip = 1, kRightHip = 2, kLeftShoulder = 16, kRightShoulder = 17;

}  // namespace vmdm
