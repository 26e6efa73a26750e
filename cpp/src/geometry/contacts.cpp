#include "vmdm/geometry/contacts.h"

#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "vmdm/geometry/skeleton.h"

namespace vmdm {

at::Tensor foot_contacts(const at::Tensor& positions, double fps, const FootContactRule& rule, const char* who) {
    const bool single = positions.defined() && positions.dim() == 3;
    if (!positions.defined() || (positions.dim() != 4 && !single) || positions.size(-1) != 3 || positions.size(-2) < 12)
        throw std::invalid_argument(std::string(who) + ": expected positions (N, F, J >= 12, 3) or (F, J >= 12, 3)");
    auto p = (single ? positions.unsqueeze(0) : positions).detach().to(at::kCPU, at::kDouble);
    const int64_t F = p.size(1);
    if (F < 2) throw std::invalid_argument(std::string(who) + ": needs at least 2 frames, got " + std::to_string(F));
    if (!std::isfinite(fps) || !(fps > 0)) throw std::invalid_argument(std::string(who) + ": fps must be finite and > 0");
    if (!(rule.max_height > 0) || !(rule.max_vertical_speed > 0))
        throw std::invalid_argument(std::string(who) + ": contact max_height and max_vertical_speed must be > 0");
    auto y = p.index_select(2, at::tensor(std::vector<int64_t>(kFootJoints.begin(), kFootJoints.end()), at::kLong)).select(3, 1);
    auto height = y - std::get<0>(y.flatten(1).min(1)).view({-1, 1, 1});  // (N, F, 4) above the clip's floor
    // The ankles rest this much above the toes when the foot is flat (SMPL rest skeleton, both sides).
    const auto& rest = Skeleton::smpl24().rest_joints;
    const double ankle_offset = 0.5 * ((rest[7][1] - rest[10][1]) + (rest[8][1] - rest[11][1]));
    auto limit = at::tensor({rule.max_height + ankle_offset, rule.max_height + ankle_offset, rule.max_height, rule.max_height},
                            at::kDouble);
    auto dy = (y.narrow(1, 1, F - 1) - y.narrow(1, 0, F - 1)).abs() * fps;  // forward differences (N, F-1, 4)
    auto vertical = at::cat({dy, dy.narrow(1, F - 2, 1)}, 1);
    auto contact = (height < limit).logical_and(vertical < rule.max_vertical_speed);
    return single ? contact.squeeze(0) : contact;
}

}  // namespace vmdm
