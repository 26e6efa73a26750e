#include "vmdm/geometry/skeleton.h"

#include <stdexcept>

namespace vmdm {

int Skeleton::index(const std::string& name) const {
    for (int i = 0; i < num_joints(); ++i)
        if (names[i] == name) return i;
    std::string valid;
    for (const auto& n : names) valid += (valid.empty() ? "" : ", ") + n;
    throw std::invalid_argument("unknown joint '" + name + "'; the skeleton has: " + valid);
}

std::vector<double> Skeleton::offsets() const {
    std::vector<double> out(3 * num_joints());
    for (int i = 0; i < num_joints(); ++i)
        for (int k = 0; k < 3; ++k)
            out[3 * i + k] = rest_joints[i][k] - (parents[i] < 0 ? 0.0 : rest_joints[parents[i]][k]);
    return out;
}

Skeleton Skeleton::first_joints(int n) const {
    if (n < 1 || n > num_joints())
        throw std::invalid_argument("first_joints: n must be in [1, " + std::to_string(num_joints()) + "], got " +
                                    std::to_string(n));
    Skeleton s;
    s.names.assign(names.begin(), names.begin() + n);
    s.parents.assign(parents.begin(), parents.begin() + n);
    s.rest_joints.assign(rest_joints.begin(), rest_joints.begin() + n);
    return s;
}

void Skeleton::validate() const {
    if (parents.size() != names.size() || rest_joints.size() != names.size())
        throw std::invalid_argument("skeleton: names, parents and rest_joints must have the same length");
    for (int i = 0; i < num_joints(); ++i)
        if (parents[i] >= i || (i > 0 && parents[i] < 0) || (i == 0 && parents[0] != -1))
            throw std::invalid_argument("skeleton: joint " + std::to_string(i) + " ('" + names[i] +
                                        "') has parent " + std::to_string(parents[i]) +
                                        "; expected the root first and every parent before its children");
}

namespace {
struct JointRow {
    const char* name;
    int parent;
    std::array<double, 3> rest;
};
constexpr JointRow kSmpl[] = {
#include "smpl_data.inc"
};
Skeleton make_smpl() {
    Skeleton s;
    for (const auto& r : kSmpl) {
        s.names.emplace_back(r.name);
        s.parents.push_back(r.parent);
        s.rest_joints.push_back(r.rest);
    }
    s.validate();
    return s;
}
}  // namespace

const Skeleton& Skeleton::smpl24() {
    static const Skeleton s = make_smpl();
    return s;
}

const Skeleton& Skeleton::humanml22() {
    static const Skeleton s = smpl24().first_joints(22);
    return s;
}

const Skeleton& Skeleton::by_name(const std::string& name) {
    if (name == "smpl24" || name == "smpl") return smpl24();
    if (name == "humanml22" || name == "humanml3d") return humanml22();
    throw std::invalid_argument("unknown skeleton '" + name + "'; expected 'smpl24' or 'humanml22'");
}

const Skeleton& Skeleton::by_joint_count(int num_joints) {
    return by_name(name_for_joint_count(num_joints));
}

std::string Skeleton::name_for_joint_count(int num_joints) {
    if (num_joints == 24) return "smpl24";
    if (num_joints == 22) return "humanml22";
    throw std::invalid_argument("expected 24 (SMPL-24) or 22 (HumanML3D-22) joints, got " + std::to_string(num_joints));
}

}  // namespace vmdm
