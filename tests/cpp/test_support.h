#pragma once
// Helpers shared by the C++ tests: where the shared data lives, and small geometry checks.

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <cstdlib>
#include <filesystem>

namespace vmdm::test {

// The shared folder beside the checkout (../shared), or $VMDM_SHARED. Tests on real data skip
// when it is absent, so the project builds and tests without it.
inline std::filesystem::path shared_dir() {
    if (const char* env = std::getenv("VMDM_SHARED")) return env;
    return std::filesystem::path(VMDM_SOURCE_DIR) / ".." / "shared";
}

inline std::filesystem::path shared_data() { return shared_dir() / "data"; }

// Rotation by `degrees` about the coordinate axis 0 (x), 1 (y) or 2 (z).
inline Eigen::Matrix3d rot(int axis, double degrees) {
    return Eigen::AngleAxisd(degrees * M_PI / 180.0, Eigen::Vector3d::Unit(axis)).toRotationMatrix();
}

inline void expect_near(const Eigen::Vector3d& a, const Eigen::Vector3d& b, double tol = 1e-12) {
    EXPECT_LT((a - b).norm(), tol) << "got " << a.transpose() << ", expected " << b.transpose();
}

}  // namespace vmdm::test
