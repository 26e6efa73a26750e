// The samples file `vmdm sample --out FILE.npz` writes (cpp/cli/sample.cpp), read back as a control
// motion (--keyframes, --source). Its keys:
//   format     ()              str      "vmdm.samples"
//   poses      (N, F, J, 3)    float32  N motions of F frames, local axis-angle (J = 24 or 22)
//   trans      (N, F, 3)       float32  pelvis world position, metres, Y up
//   positions  (N, F, J, 3)    float32  joint world positions
//   fps        ()              float64
//   skeleton, labels, settings ()  str  skeleton name, labels and sampler settings (JSON)
// Plain C++ (no LibTorch), so the fuzz target fuzz_npz reads it as well.
#pragma once
#include "vmdm/data/motion.h"
#include "vmdm/io/npz.h"

namespace vmdm {

// True when the archive says it is a samples file (format "vmdm.samples").
bool is_samples_file(const NpzFile& f);

// The first motion of a samples file, poses and trans (no positions). Every shape is checked
// before anything is sliced: a missing entry, a wrong shape or dtype, or fps that is not a positive
// number throws NpzError "<file>: entry '<field>': expected ..., got ...". The values themselves
// (finite or not) are left to check_motion.
Motion first_sample_motion(const NpzFile& f);

}  // namespace vmdm
