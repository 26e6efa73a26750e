// Reading `vmdm sample`'s own .npz back (see samples_file.h). Plain C++, no LibTorch.
#include "vmdm/data/samples_file.h"

#include <climits>
#include <cmath>
#include <stdexcept>
#include <string>

#include "vmdm/geometry/skeleton.h"

namespace vmdm {

namespace {

// The entry `name`, or NpzError "expected <expected>, got none" when the file lacks it.
const NpyArray& entry(const NpzFile& f, const std::string& name, const std::string& expected) {
    if (!f.contains(name)) throw NpzError(f.source(), name, "expected " + expected + ", got none (no such entry)");
    return f.at(name);
}

std::vector<double> numbers(const NpzFile& f, const std::string& name, const NpyArray& a) {
    if (a.dtype == DType::Unicode) throw NpzError(f.source(), name, "expected numbers, got strings");
    return a.to_doubles();
}

}  // namespace

bool is_samples_file(const NpzFile& f) {
    if (!f.contains("format")) return false;
    const NpyArray& a = f.at("format");
    return a.dtype == DType::Unicode && a.strings.size() == 1 && a.strings[0] == "vmdm.samples";
}

Motion first_sample_motion(const NpzFile& f) {
    const std::string poses_shape = "shape (N, F, J, 3) with N >= 1 motions, F >= 1 frames and J = 24 or 22 joints";
    const NpyArray& p = entry(f, "poses", poses_shape);
    bool joints_known = p.ndim() == 4 && p.shape[2] <= INT_MAX;
    try {
        if (joints_known) Skeleton::by_joint_count(static_cast<int>(p.shape[2]));
    } catch (const std::invalid_argument&) {
        joints_known = false;
    }
    if (!joints_known || p.shape[0] < 1 || p.shape[1] < 1 || p.shape[1] > INT_MAX || p.shape[3] != 3)
        throw NpzError(f.source(), "poses", "expected " + poses_shape + ", got " + p.shape_string());
    const int64_t N = p.shape[0], F = p.shape[1], J = p.shape[2];
    const std::string trans_shape = "shape (" + std::to_string(N) + ", " + std::to_string(F) + ", 3) (motions and frames as in poses)";
    const NpyArray& t = entry(f, "trans", trans_shape);
    if (t.ndim() != 3 || t.shape[0] != N || t.shape[1] != F || t.shape[2] != 3)
        throw NpzError(f.source(), "trans", "expected " + trans_shape + ", got " + t.shape_string());
    const NpyArray& r = entry(f, "fps", "one number");
    if (r.size() != 1 || r.dtype == DType::Unicode)
        throw NpzError(f.source(), "fps", "expected one number, got shape " + r.shape_string() + " of " + dtype_name(r.dtype));
    const double fps = r.number(0);
    if (!(fps > 0) || !std::isfinite(fps)) throw NpzError(f.source(), "fps", "expected a positive number, got " + std::to_string(fps));

    const auto poses = numbers(f, "poses", p), trans = numbers(f, "trans", t);
    Motion m;
    m.num_frames = static_cast<int>(F);
    m.num_joints = static_cast<int>(J);
    m.fps = fps;
    m.poses.assign(poses.begin(), poses.begin() + F * J * 3);  // motion 0: the shapes above guarantee these sizes
    m.trans.assign(trans.begin(), trans.begin() + F * 3);
    m.source = f.source();
    return m;
}

}  // namespace vmdm
