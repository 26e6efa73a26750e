// vmdm train-evaluator: train the evaluator network (features for FID, KID, precision/recall,
// diversity; logits for recognition accuracy) on a training-data .npz. See vmdm/eval/evaluator.h.
#include <cstdio>
#include <iostream>
#include <memory>

#include "commands.h"
#include "vmdm/eval/evaluator.h"
#include "vmdm/runtime.h"

namespace vmdm::cli {

namespace {
struct TrainEvaluatorArgs {
    std::string data, out, fields = "content";
    EvaluatorTrainConfig config;
    bool quiet = false;
};
}  // namespace

void add_train_evaluator_command(CLI::App& app) {
    auto a = std::make_shared<TrainEvaluatorArgs>();
    CLI::App* cmd = app.add_subcommand("train-evaluator", "Train the evaluator network used by `vmdm eval` on the real data's labels.");
    cmd->footer(
        "The network reads joint positions (N, W, J, 3), so one evaluator serves models of every representation.\n"
        "--field content,style makes one class per (content, style) combination found in the data.\n"
        "Writes one file (weights, normalisation, classes, training settings and accuracies); prints the\n"
        "test-split accuracy next to chance.\n"
        "Example: vmdm train-evaluator --data bandai.npz --out eval_content.pt --field content");
    cmd->add_option("--data", a->data, "training-data .npz from `vmdm prepare`")->required()->check(CLI::ExistingFile);
    cmd->add_option("--out", a->out, "evaluator file to write (.pt)")->required();
    cmd->add_option("--field", a->fields, "label field to classify, or several comma-separated (joint classes)")->capture_default_str();
    cmd->add_option("--steps", a->config.steps, "optimizer steps")->capture_default_str();
    cmd->add_option("--batch", a->config.batch, "windows per batch")->capture_default_str();
    cmd->add_option("--lr", a->config.lr, "Adam learning rate")->capture_default_str();
    cmd->add_option("--seed", a->config.seed, "seed of weights, batches and dropout")->capture_default_str();
    cmd->add_option("--hidden", a->config.net.hidden, "convolution channels")->capture_default_str();
    cmd->add_option("--feature-dim", a->config.net.feature_dim, "size of the feature vector")->capture_default_str();
    cmd->add_option("--dropout", a->config.net.dropout, "dropout before the feature layer")->capture_default_str();
    cmd->add_option("--eval-every", a->config.eval_every, "steps between progress lines with the test accuracy")->capture_default_str();
    cmd->add_option("--device", a->config.device, "cpu or cuda (where LibTorch has CUDA)")->capture_default_str();
    cmd->add_flag("--quiet", a->quiet, "no progress lines");
    cmd->callback([a] {
        configure_runtime();
        a->config.fields.clear();
        std::string rest = a->fields;
        while (!rest.empty()) {
            auto comma = rest.find(',');
            a->config.fields.push_back(rest.substr(0, comma));
            rest = comma == std::string::npos ? "" : rest.substr(comma + 1);
        }
        auto data = load_training_data(a->data);
        EvaluatorLog log;
        if (!a->quiet)
            log = [](const nlohmann::json& j) {
                std::fprintf(stderr, "step %5lld  loss %.4f  train acc %.3f  test acc %s\n", static_cast<long long>(j["step"].get<int64_t>()),
                             j["loss"].get<double>(), j["train_accuracy"].get<double>(),
                             j["test_accuracy"].is_number() ? std::to_string(j["test_accuracy"].get<double>()).substr(0, 5).c_str() : "-");
            };
        auto r = train_evaluator(data, a->config, log);
        r.evaluator->train_info["data"] = a->data;
        r.evaluator->train_info["command"] = command_line();
        r.evaluator->save(a->out);
        std::printf("evaluator: %zu classes of", r.evaluator->classes.size());
        for (const auto& f : r.evaluator->fields) std::printf(" %s", f.c_str());
        std::printf(", %lld train / %lld test windows, %.1f s\n", static_cast<long long>(r.train_windows),
                    static_cast<long long>(r.test_windows), r.seconds);
        std::printf("accuracy: train %.3f, test %.3f (chance: uniform %.3f, majority class %.3f)\n", r.train_accuracy, r.test_accuracy,
                    r.chance_uniform, r.chance_majority);
        std::printf("wrote %s\n", a->out.c_str());
    });
}

}  // namespace vmdm::cli
