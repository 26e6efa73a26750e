// Foot contacts: ONE rule for the training data (`vmdm prepare`), the foot-skating metric
// (eval/metrics.h), foot locking (foot_lock.h) and the root correction after sampling.
//
// A foot joint (kFootJoints: left ankle 7, right ankle 8, left toe 10, right toe 11) is in contact at
// frame t when it is
//   - LOW: its height above the clip's floor (the lowest foot-joint height over all its frames) is
//     below max_height (toes) or max_height plus the ankle's rest height above the toe (ankles,
//     ~5.6 cm on SMPL, so a flat foot has both in contact), and
//   - STILL vertically: |y[t+1] - y[t]| * fps < max_vertical_speed (the last frame uses the
//     difference before it).
// A foot passing low over the floor in a stride moves vertically and is not counted; a stance foot
// that slides horizontally is (that is what foot skating measures and what locking pins).
#pragma once
#include <ATen/ATen.h>

namespace vmdm {

struct FootContactRule {
    double max_height = 0.05;          // m above the clip's floor (toes; ankles add their rest height)
    double max_vertical_speed = 0.10;  // m/s
    double skate_speed = 0.50;         // m/s: the metric's skate ratio counts contact frames sliding faster
};

// positions (N, F, J, 3) or (F, J, 3), Y up, an SMPL-ordered skeleton (J >= 12), F >= 2, fps > 0 ->
// contacts (N, F, 4) or (F, 4) bool in kFootJoints order, on the CPU. Bad input throws
// std::invalid_argument naming `who` and what was expected.
at::Tensor foot_contacts(const at::Tensor& positions, double fps, const FootContactRule& rule = {},
                         const char* who = "foot_contacts");

}  // namespace vmdm
