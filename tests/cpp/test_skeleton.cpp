#include <gtest/gtest.h>

#include <cstdlib>
#include <stdexcept>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "vmdm/geometry/skeleton.h"
#include "test_support.h"

namespace fs = std::filesystem;
using vmdm::test::shared_dir;
using vmdm::Skeleton;

TEST(Skeleton, Smpl24Structure) {
    const auto& s = vmdm::Skeleton::smpl24();
    ASSERT_EQ(s.num_joints(), 24);
    EXPECT_EQ(s.names[0], "pelvis");
    EXPECT_EQ(s.index("left_ankle"), 7);
    EXPECT_EQ(s.index("right_foot"), 11);
    EXPECT_EQ(s.parents[15], 12);  // head under neck
    EXPECT_NO_THROW(s.validate());
    EXPECT_THROW(s.index("tail"), std::invalid_argument);
    // Left is +X, up is +Y, the feet are below the pelvis.
    EXPECT_GT(s.rest_joints[s.index("left_shoulder")][0], 0.1);
    EXPECT_LT(s.rest_joints[s.index("left_foot")][1], s.rest_joints[0][1] - 0.8);
    // The toes point forward (+Z) of the ankles.
    EXPECT_GT(s.rest_joints[10][2], s.rest_joints[7][2] + 0.05);
}

TEST(Skeleton, LookupByNameOrJointCountRefusesUnknowns) {
    EXPECT_EQ(&Skeleton::by_name("smpl24"), &Skeleton::smpl24());
    EXPECT_EQ(&Skeleton::by_name("humanml3d"), &Skeleton::humanml22());
    EXPECT_EQ(&Skeleton::by_joint_count(22), &Skeleton::humanml22());
    EXPECT_EQ(Skeleton::name_for_joint_count(24), "smpl24");
    for (const char* bad : {"", "SMPL", "smpl_24", "mixamo"}) {
        try {
            Skeleton::by_name(bad);
            ADD_FAILURE() << "'" << bad << "' was accepted";
        } catch (const std::invalid_argument& e) {
            EXPECT_NE(std::string(e.what()).find("expected 'smpl24' or 'humanml22'"), std::string::npos);
        }
    }
    EXPECT_THROW(Skeleton::by_joint_count(23), std::invalid_argument);
    EXPECT_THROW(Skeleton::name_for_joint_count(0), std::invalid_argument);
}

TEST(Skeleton, HumanML22IsPrefix) {
    const auto& h = vmdm::Skeleton::humanml22();
    ASSERT_EQ(h.num_joints(), 22);
    EXPECT_EQ(h.names.back(), "right_wrist");
    EXPECT_THROW(vmdm::Skeleton::smpl24().first_joints(25), std::invalid_argument);
}

TEST(Skeleton, EmbeddedNumbersMatchSharedJson) {
    auto path = shared_dir() / "data" / "smpl" / "smpl_skeleton.json";
    if (!fs::exists(path)) GTEST_SKIP() << "SKIPPED: " << path << " not found (set VMDM_SHARED)";
    std::ifstream f(path);
    auto j = nlohmann::json::parse(f);
    const auto& s = vmdm::Skeleton::smpl24();
    ASSERT_EQ(j["names"].size(), 24u);
    for (int i = 0; i < 24; ++i) {
        EXPECT_EQ(j["names"][i].get<std::string>(), s.names[i]);
        EXPECT_EQ(j["parents"][i].get<int>(), s.parents[i]);
        for (int k = 0; k < 3; ++k) EXPECT_NEAR(j["rest_joints"][i][k].get<double>(), s.rest_joints[i][k], 1e-9);
    }
    for (auto& [name, idx] : j["foot_joints"].items()) EXPECT_EQ(s.index(name), idx.get<int>());
}
