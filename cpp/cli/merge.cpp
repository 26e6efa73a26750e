// vmdm merge: several prepared training-data files -> one (labels merged by name, provenance kept).
#include <iostream>
#include <memory>

#include "commands.h"
#include "vmdm/data/prepare.h"
#include "vmdm/runtime.h"

namespace vmdm::cli {

namespace {
struct MergeArgs {
    std::vector<std::string> inputs;
    std::string out;
};
}  // namespace

void add_merge_command(CLI::App& app) {
    auto args = std::make_shared<MergeArgs>();
    CLI::App* cmd = app.add_subcommand("merge", "Combine prepared training-data files (vmdm prepare) into one, to train on several sources at once.");
    cmd->footer(
        "The inputs must share fps, window, joint count and kind (rotations or positions only).\n"
        "Label vocabularies are merged by name; an input without a field (e.g. CMU has no content or\n"
        "style) gets the value 'none', which training reads as 'no label'. Each window keeps its clip,\n"
        "its clip's train/test split and the file it came from (clip_source, source_names).\n"
        "Example: vmdm merge bn1.npz bn2.npz cmu.npz --out all.npz");
    cmd->add_option("inputs", args->inputs, "Training-data .npz files")->required()->check(CLI::ExistingFile);
    cmd->add_option("--out", args->out, "Merged .npz to write")->required();
    cmd->callback([args]() {
        configure_runtime();
        std::vector<TrainingData> parts;
        for (const auto& path : args->inputs) parts.push_back(load_training_data(path));
        TrainingData d = merge_training_data(parts, args->inputs);
        parts.clear();
        save_training_data(args->out, d);
        int64_t train = 0;
        for (uint8_t s : d.split) train += s == 0;
        std::cout << "wrote " << args->out << ": " << d.num_windows << " windows (" << train << " train, " << d.num_windows - train
                  << " test) from " << d.clip_names.size() << " clips of " << args->inputs.size() << " files\n";
        for (const auto& [field, vocab] : d.vocab) {
            std::cout << "vocab " << field << " (" << vocab.size() << "):";
            for (size_t i = 0; i < vocab.size(); ++i) std::cout << (i ? ", " : " ") << vocab[i];
            std::cout << "\n";
        }
    });
}

}  // namespace vmdm::cli
