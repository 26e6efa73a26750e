// Checkpoint meta data (model_meta.h): round trip, and hostile or inconsistent meta refused with a
// clear std::invalid_argument / CheckpointError before anything is allocated (issue 13, fuzzed).
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "vmdm/diffusion/model_meta.h"

using namespace vmdm;
using nlohmann::json;

namespace {

json good_meta() {
    ModelMeta m;
    m.representation = Representation::RPMJR;
    m.objective = Objective::X0;
    m.label_fields = {"content", "style"};
    m.vocabularies = {{"walk", "run"}, {"happy"}};
    m.net = DenoiserConfig::preset("tiny");
    m.net.feature_dim = 225;
    m.net.label_sizes = {2, 1};
    m.train_config = {{"batch", 64}};
    m.step = 7;
    return m.to_json();
}

void expect_invalid(const json& j, const std::string& part) {
    try {
        ModelMeta::from_json(j);
        ADD_FAILURE() << "accepted " << j.dump().substr(0, 200);
    } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find(part), std::string::npos) << e.what() << " lacks " << part;
    } catch (const std::exception& e) {
        ADD_FAILURE() << "wrong exception type: " << e.what();
    }
}

}  // namespace

TEST(ModelMeta, RoundTrips) {
    const json j = good_meta();
    EXPECT_EQ(checkpoint_format_version(j, "m.pt"), kCheckpointFormatVersion);
    const ModelMeta m = ModelMeta::from_json(j);
    EXPECT_EQ(m.to_json(), j);
    EXPECT_EQ(m.label_id("style", "happy"), 0);
    EXPECT_EQ(m.label_id("content", "none"), -1);
    EXPECT_THROW(m.label_id("content", "fly"), std::invalid_argument);
}

TEST(ModelMeta, FormatChecksAreCheckpointErrors) {
    for (const json& j : {json::array(), json(3), json{{"format", 5}}, json{{"format", "other"}}}) {
        try {
            checkpoint_format_version(j, "x.pt");
            ADD_FAILURE() << j.dump();
        } catch (const CheckpointError& e) {
            EXPECT_NE(std::string(e.what()).find("x.pt: not a vMDM checkpoint"), std::string::npos) << e.what();
        }
    }
    for (const json& v : {json("2"), json(2.5), json(99), json(nullptr)}) {
        json j = good_meta();
        j["format_version"] = v;
        try {
            checkpoint_format_version(j, "x.pt");
            ADD_FAILURE() << v.dump();
        } catch (const CheckpointError& e) {
            EXPECT_NE(std::string(e.what()).find("x.pt: checkpoint format version " + v.dump()), std::string::npos) << e.what();
        }
    }
}

TEST(ModelMeta, InconsistentOrHostileMetaIsRefused) {
    json j = good_meta();
    j["vocabularies"] = json::array({json::array({"walk", "run"})});  // regression: label_id then read past the vocabularies
    expect_invalid(j, "vocabularies: expected one vocabulary per label field (2), got 1");
    j = good_meta();
    j["net"]["label_sizes"] = {2};
    expect_invalid(j, "net.label_sizes: expected one size per label field");
    j = good_meta();
    j["net"]["latent"] = int64_t{1} << 40;  // would allocate terabytes when the network is built
    expect_invalid(j, "net.latent");
    j = good_meta();
    j["net"]["latent"] = 1 << 16;
    j["net"]["ffn"] = 1 << 16;
    j["net"]["heads"] = 1;
    expect_invalid(j, "net: expected a network of at most");
    j = good_meta();
    j["net"]["heads"] = 3;
    expect_invalid(j, "net.heads: expected a divisor of latent (64)");
    j = good_meta();
    j["window"] = "64";
    expect_invalid(j, "window: expected a whole number");
    j = good_meta();
    j["window"] = -5;
    expect_invalid(j, "window: expected a whole number from 1");
    j = good_meta();
    j["fps"] = 0;
    expect_invalid(j, "fps");
    j = good_meta();
    j["skeleton"] = "smpl42";
    expect_invalid(j, "skeleton: expected smpl24 or humanml22");
    j = good_meta();
    j["label_fields"] = {"content", 3};
    expect_invalid(j, "label_fields[1]: expected a string");
    j = good_meta();
    j.erase("objective");
    expect_invalid(j, "objective: missing");
    j = good_meta();
    j["representation"] = "xyz";
    expect_invalid(j, "unknown representation 'xyz'");
    j = good_meta();
    json deep = json::array();
    for (int i = 0; i < 100; ++i) deep = json::array({deep});
    j["train_config"] = deep;
    expect_invalid(j, "train_config: expected at most 64 levels");
    expect_invalid(json::array(), "meta: expected an object");
}
