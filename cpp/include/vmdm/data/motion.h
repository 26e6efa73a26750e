// An SMPL-skeleton motion: what every reader and retargeter produces and every later stage consumes.
#pragma once
#include <map>
#include <string>
#include <vector>

namespace vmdm {

struct Motion {
    int num_frames = 0;
    double fps = 30.0;
    int num_joints = 24;                        // 24 (SMPL) or 22 (HumanML3D)
    std::vector<double> poses;                  // (F, J, 3) local axis-angle, row-major
    std::vector<double> trans;                  // (F, 3) pelvis world position, metres, Y up
    std::vector<double> positions;              // (F, J, 3) joint positions; empty until computed (FK) or
                                                // the only data for position-only sources (HumanML3D)
    std::map<std::string, std::string> labels;  // e.g. {"content": "walk", "style": "tired"}
    std::string source;                         // file it came from, for messages and summaries
};

}  // namespace vmdm
