// Evaluation: metrics on cases with known answers, the evaluator network, and `vmdm eval`'s pipeline.
#include <gtest/gtest.h>

#include <ATen/CPUGeneratorImpl.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "vmdm/data/prepare.h"
#include "vmdm/data/retarget.h"
#include "vmdm/diffusion/model.h"
#include "vmdm/diffusion/trainer.h"
#include "vmdm/eval/evaluate.h"
#include "vmdm/eval/evaluator.h"
#include "vmdm/eval/metrics.h"
#include "vmdm/geometry/skeleton.h"
#include "vmdm/io/bvh.h"
#include "test_support.h"

namespace fs = std::filesystem;
using vmdm::test::shared_data;
using namespace vmdm;

namespace {
at::Tensor gaussian(int64_t n, const at::Tensor& mean, const at::Tensor& cov_sqrt, uint64_t seed) {
    auto g = at::detail::createCPUGenerator(seed);
    return mean + at::matmul(at::randn({n, mean.size(0)}, g, at::kDouble), cov_sqrt.transpose(0, 1));
}

at::Tensor sample_cov(const at::Tensor& x) {
    auto c = x - x.mean(0, true);
    return at::matmul(c.transpose(0, 1), c) / static_cast<double>(x.size(0) - 1);
}
}  // namespace

TEST(Metrics, FidOfIdenticalSetsIsZero) {
    auto x = gaussian(500, at::zeros({16}, at::kDouble), at::eye(16, at::kDouble), 1);
    EXPECT_NEAR(fid(x, x), 0.0, 1e-8);
    EXPECT_NEAR(fid(x.to(at::kFloat), x.to(at::kFloat)), 0.0, 1e-4);  // float32 in, float64 math
    EXPECT_THROW(fid(x, x.narrow(1, 0, 3)), std::invalid_argument);
    EXPECT_THROW(fid(x.narrow(0, 0, 1), x), std::invalid_argument);
}

TEST(Metrics, FidMatchesTheClosedFormOfTheSampleStatistics) {
    // 2-D, non-commuting covariances: tr((S1 S2)^1/2) = sqrt(l1) + sqrt(l2) for the (real, positive)
    // eigenvalues of S1 S2, which a 2x2 matrix gives in closed form. Exact up to round-off.
    auto a = gaussian(300, at::tensor({1.0, -2.0}, at::kDouble), at::tensor({2.0, 0.0, 1.5, 0.5}, at::kDouble).view({2, 2}), 2);
    auto b = gaussian(400, at::tensor({0.5, 1.0}, at::kDouble), at::tensor({0.3, 0.2, -0.4, 1.2}, at::kDouble).view({2, 2}), 3);
    auto s1 = sample_cov(a), s2 = sample_cov(b), p = at::matmul(s1, s2);
    const double tr = p.trace().item<double>(), det = at::linalg_det(p).item<double>();
    const double disc = std::sqrt(tr * tr - 4 * det);
    const double tr_sqrt = std::sqrt((tr + disc) / 2) + std::sqrt((tr - disc) / 2);
    const double expected = (a.mean(0) - b.mean(0)).square().sum().item<double>() + s1.trace().item<double>() +
                            s2.trace().item<double>() - 2 * tr_sqrt;
    EXPECT_NEAR(fid(a, b), expected, 1e-9 * expected);
}

TEST(Metrics, FidOfTwoGaussiansApproachesThePopulationValue) {
    // N(mu1, diag(v1)) vs N(mu2, diag(v2)): FID = |mu1 - mu2|^2 + sum (sqrt(v1) - sqrt(v2))^2.
    auto mu1 = at::tensor({0.0, 1.0, 2.0, -1.0}, at::kDouble), mu2 = at::tensor({1.0, 1.0, 0.0, -1.0}, at::kDouble);
    auto sd1 = at::tensor({1.0, 2.0, 0.5, 1.0}, at::kDouble), sd2 = at::tensor({1.0, 1.0, 1.5, 3.0}, at::kDouble);
    const double expected = (mu1 - mu2).square().sum().item<double>() + (sd1 - sd2).square().sum().item<double>();  // 5 + 6
    auto a = gaussian(40000, mu1, at::diag(sd1), 4), b = gaussian(40000, mu2, at::diag(sd2), 5);
    EXPECT_NEAR(fid(a, b), expected, 0.02 * expected);
}

TEST(Metrics, KidIsTheUnbiasedMmdWithTheCubicKernel) {
    auto x = gaussian(7, at::zeros({3}, at::kDouble), at::eye(3, at::kDouble), 6);
    auto y = gaussian(5, at::ones({3}, at::kDouble), at::eye(3, at::kDouble), 7);
    auto k = [](const at::Tensor& u, const at::Tensor& v) { return std::pow(at::dot(u, v).item<double>() / 3 + 1, 3); };
    double xx = 0, yy = 0, xy = 0;
    for (int i = 0; i < 7; ++i)
        for (int j = 0; j < 7; ++j)
            if (i != j) xx += k(x[i], x[j]);
    for (int i = 0; i < 5; ++i)
        for (int j = 0; j < 5; ++j)
            if (i != j) yy += k(y[i], y[j]);
    for (int i = 0; i < 7; ++i)
        for (int j = 0; j < 5; ++j) xy += k(x[i], y[j]);
    const double expected = xx / 42 + yy / 20 - 2 * xy / 35;
    EXPECT_NEAR(kid(x, y).mean, expected, 1e-12 * std::abs(expected));
    EXPECT_EQ(kid(x, y).std, 0.0);
}

TEST(Metrics, KidNearZeroForTheSameDistributionAndPositiveWhenShifted) {
    auto eye = at::eye(8, at::kDouble);
    auto a = gaussian(1000, at::zeros({8}, at::kDouble), eye, 8), b = gaussian(1000, at::zeros({8}, at::kDouble), eye, 9);
    auto shifted = gaussian(1000, at::full({8}, 0.5, at::kDouble), eye, 10);
    const double same = kid(a, a).mean, indep = kid(a, b).mean, shift = kid(a, shifted).mean;
    // One set against itself: the unbiased estimate is O(1/N) below zero (the within-set terms
    // leave out the large k(x, x) that the cross term keeps).
    EXPECT_LT(same, 0.0);
    EXPECT_LT(std::abs(same), 0.05 * shift);
    EXPECT_LT(std::abs(indep), 0.05 * shift);
    EXPECT_GT(shift, 0.3);
    // Subset averaging: deterministic per seed, close to the full-set value, with a spread.
    auto s1 = kid(a, shifted, 20, 200, 3), s2 = kid(a, shifted, 20, 200, 3);
    EXPECT_EQ(s1.mean, s2.mean);
    EXPECT_GT(s1.std, 0.0);
    EXPECT_NEAR(s1.mean, shift, 0.25 * shift);
}

TEST(Metrics, PrecisionRecallOnSameDisjointAndCollapsedSets) {
    auto eye = at::eye(4, at::kDouble);
    auto real = gaussian(400, at::zeros({4}, at::kDouble), eye, 11);
    auto same = precision_recall(real, real);
    EXPECT_DOUBLE_EQ(same.precision, 1.0);
    EXPECT_DOUBLE_EQ(same.recall, 1.0);
    auto far = precision_recall(real, real + 100.0);
    EXPECT_DOUBLE_EQ(far.precision, 0.0);
    EXPECT_DOUBLE_EQ(far.recall, 0.0);
    // A half shift: both drop, but stay clearly above zero.
    auto half = precision_recall(real, gaussian(400, at::full({4}, 1.0, at::kDouble), eye, 12));
    EXPECT_GT(half.precision, 0.2);
    EXPECT_LT(half.precision, 0.95);
    EXPECT_GT(half.recall, 0.2);
    EXPECT_LT(half.recall, 0.95);
    // Mode collapse: real has two far clusters, gen only one -> high precision, recall about half.
    auto two = at::cat({gaussian(200, at::zeros({4}, at::kDouble), eye, 13), gaussian(200, at::full({4}, 20.0, at::kDouble), eye, 14)});
    auto one = gaussian(200, at::zeros({4}, at::kDouble), eye, 15);
    auto collapsed = precision_recall(two, one);
    EXPECT_GT(collapsed.precision, 0.9);
    EXPECT_NEAR(collapsed.recall, 0.5, 0.06);
    EXPECT_THROW(precision_recall(real.narrow(0, 0, 3), real), std::invalid_argument);  // needs > k rows
}

TEST(Metrics, DiversityOfStandardNormalIsSqrtTwoD) {
    const int64_t d = 64;
    auto x = gaussian(3000, at::zeros({d}, at::kDouble), at::eye(d, at::kDouble), 16);
    const double div = diversity(x, 200, 0);
    EXPECT_NEAR(div, std::sqrt(2.0 * d), 0.03 * std::sqrt(2.0 * d));
    EXPECT_EQ(div, diversity(x, 200, 0));   // seeded
    EXPECT_NE(div, diversity(x, 200, 1));
    EXPECT_GT(diversity(x.narrow(0, 0, 50), 200, 0), 0.0);  // a small set uses all its rows
    EXPECT_NEAR(diversity(at::ones({300, d}, at::kDouble)), 0.0, 1e-12);  // no variety, no diversity
}

namespace {
// A standing SMPL body (rest pose, feet on the floor) repeated over F frames: (1, F, 24, 3).
at::Tensor standing(int64_t F) {
    const auto& rest = Skeleton::smpl24().rest_joints;
    auto p = at::zeros({24, 3}, at::kDouble);
    for (int j = 0; j < 24; ++j)
        for (int k = 0; k < 3; ++k) p[j][k] = rest[j][k];
    p.select(1, 1) -= p.index_select(0, at::tensor({7, 8, 10, 11}, at::kLong)).select(1, 1).min();  // floor at y = 0
    return p.unsqueeze(0).unsqueeze(0).repeat({1, F, 1, 1});
}
}  // namespace

TEST(Metrics, FootSkatingIsZeroForPlantedFeetAndTheSpeedForSlidingOnes) {
    const int64_t F = 30;
    const double fps = 30;
    auto planted = standing(F);
    auto r = foot_skating(planted, fps);
    EXPECT_NEAR(r.speed, 0.0, 1e-12);
    EXPECT_NEAR(r.ratio, 0.0, 1e-12);
    EXPECT_DOUBLE_EQ(r.contact_fraction, 1.0);  // both toes on the floor and still
    // The whole body slides along x at 0.7 m/s with its feet on the floor: skating 0.7 m/s, all of it
    // faster than the 0.5 m/s skate threshold.
    auto slide = planted.clone();
    auto t = at::arange(F, at::kDouble).view({1, F, 1}) / fps;
    slide.select(3, 0) += 0.7 * t;
    EXPECT_NEAR(foot_skating(slide, fps).speed, 0.7, 1e-9);
    EXPECT_NEAR(foot_skating(slide, fps).ratio, 1.0, 1e-12);
    FootContactRule lenient;
    lenient.skate_speed = 0.8;
    EXPECT_NEAR(foot_skating(slide, fps, lenient).ratio, 0.0, 1e-12);
    // Diagonal sliding: the horizontal speed is the norm of the x and z rates.
    auto diag = planted.clone();
    diag.select(3, 0) += 0.3 * t;
    diag.select(3, 2) += 0.4 * t;
    EXPECT_NEAR(foot_skating(diag, fps).speed, 0.5, 1e-9);
    // A swinging foot off the ground is not skating: the left leg (7, 10) raised 30 cm and moving fast,
    // the right foot planted -> no skating, half of the toe events in contact.
    auto swing = planted.clone();
    for (int64_t j : {7, 10}) {
        swing.select(2, j).select(2, 1) += 0.3;
        swing.select(2, j).select(2, 0) += 3.0 * t.view({1, F});
    }
    auto s = foot_skating(swing, fps);
    EXPECT_NEAR(s.speed, 0.0, 1e-12);
    EXPECT_NEAR(s.contact_fraction, 0.5, 1e-12);
    // A stepping foot that stays LOW (toe under 3 cm) but moves up and down while it travels is not
    // in contact: only the still right toe counts. The earlier low-foot measure calls it sliding.
    auto step = planted.clone();
    auto bob = (at::arange(F, at::kLong).remainder(2) == 1).to(at::kDouble).view({1, F}) * 0.03;
    for (int64_t j : {7, 10}) {
        step.select(2, j).select(2, 1) += bob;
        step.select(2, j).select(2, 0) += 1.0 * t.view({1, F});
    }
    auto st = foot_skating(step, fps);
    EXPECT_NEAR(st.speed, 0.0, 1e-12);
    EXPECT_NEAR(st.contact_fraction, 0.5, 1e-12);
    auto low = low_foot_speed(step, fps);
    EXPECT_GT(low.speed, 0.4);  // half of its low events move at 1 m/s
    EXPECT_DOUBLE_EQ(low_foot_speed(planted, fps).low_fraction, 1.0);  // the ankles count there too
    EXPECT_NEAR(low_foot_speed(slide, fps).speed, 0.7, 1e-9);
    EXPECT_THROW(foot_skating(planted.narrow(2, 0, 10), fps), std::invalid_argument);
    EXPECT_THROW(low_foot_speed(planted.narrow(1, 0, 1), fps), std::invalid_argument);
}

TEST(Metrics, RecognitionAccuracy) {
    auto logits = at::tensor({2.0, 0.1, 0.0, 0.0, 0.1, 3.0, 0.0, 5.0, 1.0, 1.0, 0.0, 0.0}, at::kFloat).view({4, 3});
    EXPECT_DOUBLE_EQ(recognition_accuracy(logits, at::tensor({0, 2, 0, 0}, at::kLong)), 0.75);
    EXPECT_THROW(recognition_accuracy(logits, at::tensor({0, 1}, at::kLong)), std::invalid_argument);
}

// --- the evaluator and the eval pipeline on real windows ---

namespace {
// Twelve real Bandai-Namco clips (walk, run, bow x 4 styles), a quarter of them in the test split;
// "" when the data is absent.
std::string labelled_windows(const fs::path& dir) {
    auto src = shared_data() / "bandai-namco" / "dataset-1" / "data";
    if (!fs::exists(src)) return "";
    std::vector<Motion> clips;
    for (const char* content : {"walk", "run", "bow"})
        for (const char* style : {"active", "happy", "sad", "tired"}) {
            auto name = std::string("dataset-1_") + content + "_" + style + "_001.bvh";
            auto m = retarget_to_smpl(read_bvh((src / name).string()), "bandai-namco");
            m.labels = {{"content", content}, {"style", style}};
            clips.push_back(m);
        }
    PrepareOptions opt;
    opt.stride = 16;
    opt.test_fraction = 0.25;
    fs::create_directories(dir);
    auto path = (dir / "data.npz").string();
    save_training_data(path, prepare_training_data(clips, opt));
    return path;
}
}  // namespace

TEST(Evaluator, TrainsSavesAndLoadsOnRealWindows) {
    auto dir = fs::temp_directory_path() / "vmdm_test_evaluator";
    fs::remove_all(dir);
    auto path = labelled_windows(dir);
    if (path.empty()) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    auto data = load_training_data(path);
    EvaluatorTrainConfig c;
    c.heads = {{"content"}};
    c.steps = 150;
    c.batch = 32;
    c.seed = 3;
    std::vector<nlohmann::json> lines;
    c.eval_every = 50;
    auto r = train_evaluator(data, c, [&](const nlohmann::json& j) { lines.push_back(j); });
    ASSERT_EQ(lines.size(), 3u);
    EXPECT_EQ(lines.back()["step"], 150);
    ASSERT_EQ(r.evaluator->heads.size(), 1u);
    EXPECT_EQ(r.evaluator->heads[0].classes, (std::vector<std::string>{"bow", "run", "walk"}));
    ASSERT_EQ(r.heads.size(), 1u);
    EXPECT_DOUBLE_EQ(r.heads[0].chance_uniform, 1.0 / 3);
    EXPECT_GT(r.heads[0].train_accuracy, 0.9);  // the training windows are easy to separate
    EXPECT_TRUE(std::isfinite(r.heads[0].test_accuracy));
    std::cout << "evaluator on 12 clips, 150 steps: train accuracy " << r.heads[0].train_accuracy << ", test "
              << r.heads[0].test_accuracy << " (" << r.test_windows << " test windows, chance " << r.heads[0].chance_majority
              << " majority)\n";

    auto positions = split_positions(data, 0);
    auto out = r.evaluator->forward(positions);
    EXPECT_EQ(out.features.sizes(), (at::IntArrayRef{positions.size(0), 64}));
    ASSERT_EQ(out.logits.size(), 1u);
    EXPECT_EQ(out.logits[0].sizes(), (at::IntArrayRef{positions.size(0), 3}));
    // Standardised features: mean 0, std 1 over the training windows.
    EXPECT_LT(out.features.mean(0).abs().max().item<double>(), 1e-4);
    EXPECT_NEAR(out.features.std(0).mean().item<double>(), 1.0, 1e-3);

    // Round trip through the file: same outputs, same classes; batching does not change them.
    auto file = (dir / "eval.pt").string();
    r.evaluator->save(file);
    EXPECT_FALSE(fs::exists(file + ".tmp"));
    auto loaded = Evaluator::load(file);
    EXPECT_EQ(loaded->heads[0].classes, r.evaluator->heads[0].classes);
    EXPECT_EQ(loaded->heads[0].fields, c.heads[0]);
    EXPECT_EQ(loaded->train_info["steps"], 150);
    auto again = loaded->forward(positions, 7);
    EXPECT_LT((again.features - out.features).abs().max().item<double>(), 1e-4);
    EXPECT_LT((again.logits[0] - out.logits[0]).abs().max().item<double>(), 1e-4);
    EXPECT_EQ(loaded->heads[0].class_id({{"content", "run"}, {"style", "sad"}}), 1);
    EXPECT_EQ(loaded->heads[0].class_id({{"style", "sad"}}), -1);
    EXPECT_EQ(loaded->heads[0].class_id({{"content", "none"}}), -1);
    auto ids = window_class_ids(data, loaded->heads[0]);
    EXPECT_EQ(ids.size(0), data.num_windows);
    EXPECT_GE(ids.min().item<int64_t>(), 0);

    // Joint classes of two fields.
    EvaluatorTrainConfig both = c;
    both.heads = {{"content", "style"}};
    both.steps = 5;
    auto rb = train_evaluator(data, both);
    EXPECT_EQ(rb.evaluator->heads[0].classes.size(), 12u);
    EXPECT_EQ(rb.evaluator->heads[0].classes.front(), "bow/active");
    EXPECT_EQ(rb.evaluator->heads[0].name(), "content/style");
    both.heads = {{"mood"}};
    EXPECT_THROW(train_evaluator(data, both), std::invalid_argument);

    // Default: one head per label field, each with its own accuracy; saved and loaded as such.
    EvaluatorTrainConfig per_field = c;
    per_field.heads.clear();
    per_field.steps = 100;
    auto rp = train_evaluator(data, per_field);
    ASSERT_EQ(rp.evaluator->heads.size(), 2u);
    EXPECT_EQ(rp.evaluator->heads[0].name(), "content");
    EXPECT_EQ(rp.evaluator->heads[1].name(), "style");
    EXPECT_EQ(rp.evaluator->heads[1].classes.size(), 4u);
    EXPECT_GT(rp.heads[0].train_accuracy, 0.8);
    EXPECT_GT(rp.heads[1].train_accuracy, rp.heads[1].chance_uniform);
    rp.evaluator->save((dir / "heads.pt").string());
    auto two = Evaluator::load((dir / "heads.pt").string());
    ASSERT_EQ(two->heads.size(), 2u);
    auto o2 = two->forward(positions);
    ASSERT_EQ(o2.logits.size(), 2u);
    EXPECT_EQ(o2.logits[1].size(1), 4);
    EXPECT_EQ(two->heads[1].class_id({{"style", two->heads[1].classes[2]}}), 2);

    // Windows whose label is "none" (a source without the field) are left out of that head.
    auto unlabelled = data;
    auto& vocab = unlabelled.vocab["style"];
    vocab.push_back("none");
    std::sort(vocab.begin(), vocab.end());
    const int32_t none_id = static_cast<int32_t>(std::find(vocab.begin(), vocab.end(), "none") - vocab.begin());
    for (int64_t n = 0; n < unlabelled.num_windows; ++n) {
        auto& id = unlabelled.labels["style"][n];
        if (n % 2 == 0) id = none_id;
        else if (id >= none_id) ++id;  // ids after "none" in the sorted vocabulary move up by one
    }
    auto ru = train_evaluator(unlabelled, per_field);
    EXPECT_EQ(ru.evaluator->heads[1].classes.size(), 4u);  // "none" is not a class
    int64_t labelled_train = 0;
    for (int64_t n = 0; n < unlabelled.num_windows; ++n) labelled_train += unlabelled.split[n] == 0 && n % 2 == 1;
    EXPECT_EQ(ru.heads[1].train_windows, labelled_train);
    EXPECT_EQ(ru.heads[0].train_windows, ru.train_windows);
    auto uid = window_class_ids(unlabelled, ru.evaluator->heads[1]);
    EXPECT_EQ(uid[0].item<int64_t>(), -1);
    EXPECT_GE(uid[1].item<int64_t>(), 0);

    // Bad files give CheckpointErrors naming the file.
    std::ofstream(dir / "text.pt") << "hello";
    EXPECT_THROW(Evaluator::load((dir / "text.pt").string()), CheckpointError);
    EXPECT_THROW(Evaluator::load((dir / "missing.pt").string()), CheckpointError);
    fs::remove_all(dir);
}

namespace {
// n rows whose sample mean is exactly `mean` and whose sample covariance (1/(n-1), as fid() takes
// it) is exactly sd^2 I: a Gaussian draw, whitened by its own statistics, then scaled and shifted.
at::Tensor exact_isotropic(int64_t n, const at::Tensor& mean, double sd, uint64_t seed) {
    auto x = gaussian(n, at::zeros_like(mean), at::eye(mean.size(0), at::kDouble), seed);
    x = x - x.mean(0, true);
    auto l = at::linalg_cholesky(sample_cov(x));            // cov = L L^T
    auto white = at::linalg_solve_triangular(l, x.transpose(0, 1), /*upper=*/false).transpose(0, 1);
    return mean + sd * white;
}
}  // namespace

TEST(Evaluate, ReportFidIsTheFrechetDistanceOfKnownGaussians) {
    // score_set gives the report's "fid" (model and real columns). On features with known statistics
    // it must be the closed form |mu1 - mu2|^2 + tr(S1 + S2 - 2 (S1 S2)^1/2), which for isotropic
    // S = s^2 I is |mu1 - mu2|^2 + d (s1 - s2)^2; and ~0 for a set against itself.
    const int64_t n = 400, d = 6;
    EvalConfig c;
    c.kid_subsets = 2;
    c.kid_subset_size = 50;
    c.diversity_size = 50;
    auto mu1 = at::tensor({0.0, 1.0, -2.0, 0.5, 0.0, 3.0}, at::kDouble);
    auto mu2 = at::tensor({1.0, 1.0, 0.0, 0.5, -1.0, 3.0}, at::kDouble);
    const double sd1 = 0.5, sd2 = 2.0;
    auto reference = exact_isotropic(n, mu1, sd1, 21);
    EvalSet set;
    set.features = exact_isotropic(n, mu2, sd2, 22);
    set.positions = at::zeros({n, 4, 24, 3}, at::kDouble);  // what the set-level metrics read; unused by FID
    const double expected = (mu1 - mu2).square().sum().item<double>() + d * (sd1 - sd2) * (sd1 - sd2);  // 6 + 13.5
    auto shifted = score_set(reference, set, 30.0, c).to_json();
    EXPECT_NEAR(shifted["fid"].get<double>(), expected, 1e-8 * expected);
    set.features = reference.clone();
    EXPECT_NEAR(score_set(reference, set, 30.0, c).to_json()["fid"].get<double>(), 0.0, 1e-8);
    // only the spread differs: FID is the trace term alone, d (s1 - s2)^2
    set.features = exact_isotropic(n, mu1, sd2, 23);
    EXPECT_NEAR(score_set(reference, set, 30.0, c).fid, d * (sd1 - sd2) * (sd1 - sd2), 1e-8);
}

TEST(Evaluate, TinyModelReportHasEveryMetricAndTheRealFloor) {
    auto dir = fs::temp_directory_path() / "vmdm_test_evaluate";
    fs::remove_all(dir);
    auto path = labelled_windows(dir);
    if (path.empty()) GTEST_SKIP() << "SKIPPED: Bandai-Namco data not found (set VMDM_SHARED)";
    TrainConfig tc;
    tc.data = path;
    tc.out_dir = (dir / "run").string();
    tc.representation = "rp6jr";
    tc.preset = "tiny";
    tc.steps = 10;
    tc.batch = 8;
    tc.checkpoint_every = 0;
    tc.progress = false;
    tc.plot = false;
    train(tc);
    auto model = MotionModel::load((dir / "run" / "checkpoint.pt").string());
    auto data = load_training_data(path);
    EvaluatorTrainConfig ec;
    ec.steps = 60;
    auto ev = train_evaluator(data, ec).evaluator;

    EvalConfig c;
    c.num = 12;
    c.batch = 5;  // several chunks per label group
    c.sample.steps = 3;
    c.kid_subsets = 10;
    c.kid_subset_size = 8;
    std::vector<int64_t> seen;
    auto report = evaluate_model(*model, *ev, data, c, [&](int64_t done, int64_t total) {
        EXPECT_EQ(total, 12);
        seen.push_back(done);
    });
    EXPECT_EQ(seen.back(), 12);
    for (const char* col : {"model", "real"})
        for (const char* key : {"fid", "kid", "precision", "recall", "diversity", "smoothness", "smoothness_features",
                                "foot_skating", "skate_ratio", "contact_fraction", "low_foot_speed", "accuracy"})
            EXPECT_TRUE(report[col][key].is_number()) << col << " " << key << ": " << report[col][key];
    for (const char* col : {"model", "real"})
        for (const char* head : {"content", "style"})  // one head per label field, each with its accuracy
            EXPECT_TRUE(report[col]["accuracy_by_head"][head].is_number()) << col << " " << head;
    EXPECT_EQ(report["model"]["count"], 12);
    EXPECT_EQ(report["real"]["count"], 12);
    EXPECT_EQ(report["settings"]["sampler"], "ddim");
    EXPECT_EQ(report["settings"]["steps"], 3);
    int64_t total = 0;
    for (const auto& g : report["settings"]["label_groups"]) total += g["count"].get<int64_t>();
    EXPECT_EQ(total, 12);
    // 12 samples of a 10-step model give no FID with a known value (nor can they rank it against the
    // real windows: scripts/evaluate_model.py does at 500 samples); the value the report's "fid"
    // takes is checked on constructed features in Evaluate.ReportFidIsTheFrechetDistanceOfKnownGaussians.
    // Reproducible: same seeds, same report.
    auto again = evaluate_model(*model, *ev, data, c);
    EXPECT_EQ(again["model"]["fid"], report["model"]["fid"]);
    EXPECT_EQ(again["real"], report["real"]);
    auto table = format_eval_table(report);
    EXPECT_NE(table.find("real floor"), std::string::npos);
    EXPECT_NE(table.find("FID"), std::string::npos);
    EXPECT_NE(table.find("recognition acc. style"), std::string::npos);
    EXPECT_NE(table.find("skate ratio"), std::string::npos);
    std::cout << table;
    fs::remove_all(dir);
}
