#include "vmdm/geometry/mirror.h"

#include <stdexcept>
#include <string>

namespace vmdm {

std::vector<int64_t> mirror_partners(const Skeleton& s) {
    std::vector<int64_t> partner(static_cast<size_t>(s.num_joints()));
    for (int j = 0; j < s.num_joints(); ++j) {
        const std::string& n = s.names[static_cast<size_t>(j)];
        std::string other;
        if (n.rfind("left_", 0) == 0) other = "right_" + n.substr(5);
        if (n.rfind("right_", 0) == 0) other = "left_" + n.substr(6);
        if (other.empty()) {
            partner[static_cast<size_t>(j)] = j;
            continue;
        }
        int k = -1;
        for (int i = 0; i < s.num_joints(); ++i)
            if (s.names[static_cast<size_t>(i)] == other) k = i;
        if (k < 0) throw std::invalid_argument("mirror: joint '" + n + "' has no '" + other + "' partner");
        partner[static_cast<size_t>(j)] = k;
    }
    return partner;
}

namespace {
at::Tensor swap_joints(const at::Tensor& x, const Skeleton& s, const char* who) {
    if (!x.defined() || x.dim() < 2 || x.size(-1) != 3 || x.size(-2) != s.num_joints())
        throw std::invalid_argument(std::string(who) + ": expected (..., " + std::to_string(s.num_joints()) + ", 3)");
    return x.index_select(-2, at::tensor(mirror_partners(s), at::kLong).to(x.device()));
}
at::Tensor signs(const at::Tensor& like, double x, double y, double z) {
    return at::tensor({x, y, z}, like.options());
}
}  // namespace

at::Tensor mirror_positions(const at::Tensor& positions, const Skeleton& s) {
    return swap_joints(positions, s, "mirror_positions") * signs(positions, -1, 1, 1);
}

at::Tensor mirror_rotations(const at::Tensor& axis_angle, const Skeleton& s) {
    return swap_joints(axis_angle, s, "mirror_rotations") * signs(axis_angle, 1, -1, -1);
}

at::Tensor mirror_trans(const at::Tensor& trans) {
    if (!trans.defined() || trans.dim() < 1 || trans.size(-1) != 3) throw std::invalid_argument("mirror_trans: expected (..., 3)");
    return trans * signs(trans, -1, 1, 1);
}

at::Tensor mirror_contacts(const at::Tensor& contacts) {
    if (!contacts.defined() || contacts.dim() < 1 || contacts.size(-1) != 4)
        throw std::invalid_argument("mirror_contacts: expected (..., 4) in kFootJoints order");
    return contacts.index_select(-1, at::tensor({1, 0, 3, 2}, at::kLong).to(contacts.device()));
}

}  // namespace vmdm
