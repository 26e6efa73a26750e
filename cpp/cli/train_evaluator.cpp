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
    std::string data, out, fields;
    EvaluatorTrainConfig config;
    bool quiet = false;
};
}  // namespace

void add_train_evaluator_command(CLI::App& app) {
    auto a = std::make_shared<TrainEvaluatorArgs>();
    CLI::App* cmd = app.add_subcommand("train-evaluator", "Train the evaluator network used by `vmdm eval` on the real data's labels.");
    cmd->footer(
        "The network reads joint positions (N, W, J, 3), so one evaluator serves models of every representation.\n"
        "One head per label field by default (content and style for Bandai-Namco), each with its own\n"
        "recognition accuracy. --heads content,style names the heads; content/style makes one head with a\n"
        "class per (content, style) combination found in the data. Windows whose value is 'none' (a source\n"
        "without that field, e.g. CMU) are left out of that head.\n"
        "Writes one file (weights, normalisation, classes, training settings and accuracies); prints the\n"
        "test-split accuracy next to chance.\n"
        "Example: vmdm train-evaluator --data bandai.npz --out eval.pt --heads content,style");
    cmd->add_option("--data", a->data, "training-data .npz from `vmdm prepare`")->required()->check(CLI::ExistingFile);
    cmd->add_option("--out", a->out, "evaluator file to write (.pt)")->required();
    cmd->add_option("--heads,--field", a->fields,
                    "comma-separated heads, each a label field or fields joined by '/' (joint classes); default: one per field in the data");
    cmd->add_option("--steps", a->config.steps, "optimizer steps")->capture_default_str()->check(number_in(1));
    cmd->add_option("--batch", a->config.batch, "windows per batch")->capture_default_str()->check(number_in(1));
    cmd->add_option("--lr", a->config.lr, "Adam learning rate")->capture_default_str()->check(number_in(0, 1e30, true));
    cmd->add_option("--seed", a->config.seed, "seed of weights, batches and dropout")->capture_default_str();
    cmd->add_option("--hidden", a->config.net.hidden, "convolution channels")->capture_default_str()->check(number_in(1));
    cmd->add_option("--feature-dim", a->config.net.feature_dim, "size of the feature vector")->capture_default_str()->check(number_in(1));
    cmd->add_option("--dropout", a->config.net.dropout, "dropout before the feature layer")->capture_default_str()->check(number_in(0, 1));
    cmd->add_option("--eval-every", a->config.eval_every, "steps between progress lines with the test accuracy")->capture_default_str();
    cmd->add_option("--device", a->config.device, "cpu or cuda (where LibTorch has CUDA)")->capture_default_str();
    cmd->add_flag("--quiet", a->quiet, "no progress lines");
    cmd->callback([a] {
        configure_runtime();
        auto split = [](const std::string& text, char sep) {
            std::vector<std::string> parts;
            std::string rest = text;
            while (!rest.empty()) {
                auto at = rest.find(sep);
                if (at != 0) parts.push_back(rest.substr(0, at));
                rest = at == std::string::npos ? "" : rest.substr(at + 1);
            }
            return parts;
        };
        a->config.heads.clear();
        for (const auto& head : split(a->fields, ',')) a->config.heads.push_back(split(head, '/'));
        auto data = load_training_data(a->data);
        EvaluatorLog log;
        if (!a->quiet)
            log = [](const nlohmann::json& j) {
                std::string heads;
                for (const auto& [name, acc] : j["test_accuracy"].items()) {
                    char buf[96];
                    const auto& tr = j["train_accuracy"][name];
                    std::snprintf(buf, sizeof buf, "  %s train %s test %s", name.c_str(),
                                  tr.is_number() ? std::to_string(tr.get<double>()).substr(0, 5).c_str() : "-",
                                  acc.is_number() ? std::to_string(acc.get<double>()).substr(0, 5).c_str() : "-");
                    heads += buf;
                }
                std::fprintf(stderr, "step %5lld  loss %.4f %s\n", static_cast<long long>(j["step"].get<int64_t>()), j["loss"].get<double>(),
                             heads.c_str());
            };
        auto r = train_evaluator(data, a->config, log);
        r.evaluator->train_info["data"] = a->data;
        r.evaluator->train_info["command"] = command_line();
        r.evaluator->save(a->out);
        std::printf("evaluator: %zu head(s), %lld train / %lld test windows, %.1f s\n", r.heads.size(),
                    static_cast<long long>(r.train_windows), static_cast<long long>(r.test_windows), r.seconds);
        for (size_t k = 0; k < r.heads.size(); ++k) {
            const auto& h = r.heads[k];
            std::printf("  %-14s %3zu classes, accuracy: train %.3f, test %.3f (chance: uniform %.3f, majority class %.3f; %lld test windows labelled)\n",
                        h.name.c_str(), r.evaluator->heads[k].classes.size(), h.train_accuracy, h.test_accuracy, h.chance_uniform,
                        h.chance_majority, static_cast<long long>(h.test_windows));
        }
        std::printf("wrote %s\n", a->out.c_str());
    });
}

}  // namespace vmdm::cli
