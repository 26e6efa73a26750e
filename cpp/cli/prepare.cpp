// vmdm prepare: motion datasets -> training windows (.npz). See vmdm/data/datasets.h and prepare.h.
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <memory>

#include "commands.h"
#include "vmdm/data/datasets.h"
#include "vmdm/data/prepare.h"
#include "vmdm/runtime.h"

namespace vmdm::cli {

namespace {

std::string joined_sources() {
    std::string s;
    for (const auto& n : prepare_source_names()) s += (s.empty() ? "" : ", ") + n;
    return s;
}

// The vmdm Python package next to this executable (build/bin/vmdm -> build/python), for humanact12.
std::string python_package_dir() {
    if (const char* env = std::getenv("VMDM_PYTHONPATH")) return env;
    std::filesystem::path p = std::filesystem::path(executable_dir()) / ".." / "python";
    std::error_code ec;
    if (std::filesystem::exists(p / "vmdm" / "__init__.py", ec)) return std::filesystem::weakly_canonical(p, ec).string();
    return "";
}

struct PrepareArgs {
    SourceOptions source;
    PrepareOptions prepare;
    std::string out;
    std::string up = "auto";
    double input_fps = 20.0;
    bool no_progress = false;
    int jobs = 0;
};

}  // namespace

void add_prepare_command(CLI::App& app) {
    auto args = std::make_shared<PrepareArgs>();
    CLI::App* cmd = app.add_subcommand(
        "prepare",
        "Read a motion dataset, retarget it to SMPL, resample, cut canonical windows with foot contacts, "
        "split train/test by clip and write a training-data .npz.");
    cmd->footer(
        "Sources and --input:\n"
        "  100style      100STYLE folder: <Style>/<Style>_<Content>.bvh + Frame_Cuts.csv (labels style, content)\n"
        "  bandai-namco  dataset folder with data/ and cfg/ (or a folder of them) (labels content, style)\n"
        "  cmu           folder of .asf + .amc files (120 fps)\n"
        "  bvh           .bvh file or folder; needs --preset NAME|FILE.json\n"
        "  humanml3d     HumanML3D root with new_joints/*.npy (22 joint positions, 20 fps; JP only)\n"
        "  humanact12    humanact12poses.pkl (label action)\n"
        "  smpl-npz      AMASS-style .npz file or folder (poses, trans, mocap_framerate; Z up by default)\n"
        "Output keys: poses trans positions contacts split clip start label_<f> vocab_<f> clip_names clip_split\n"
        "fps window stride skeleton meta (see README, 'Training data').");
    cmd->add_option("--source", args->source.source, "Dataset kind: " + joined_sources())
        ->required()
        ->check(CLI::Validator(
            [](std::string& s) {
                for (const auto& n : prepare_source_names())
                    if (n == s) return std::string();
                return "unknown source '" + s + "'; valid sources: " + joined_sources();
            },
            "SOURCE"));
    cmd->add_option("--input", args->source.input, "Dataset file or folder")->required();
    cmd->add_option("--out", args->out, "Training-data .npz to write")->required();
    cmd->add_option("--fps", args->prepare.fps, "Target frame rate")->capture_default_str()->check(number_in(0, 1e4, true));
    cmd->add_option("--window", args->prepare.window, "Frames per window")->capture_default_str()->check(number_in(2, 100000));
    cmd->add_option("--stride", args->prepare.stride, "Frames between window starts")->capture_default_str()->check(number_in(1, 100000));
    cmd->add_option("--test-fraction", args->prepare.test_fraction, "Share of clips in the test split")
        ->capture_default_str()
        ->check(number_in(0, 1));
    cmd->add_option("--seed", args->prepare.seed, "Seed of the train/test split")->capture_default_str();
    cmd->add_option("--preset", args->source.preset,
                    "Retargeting preset (name in presets/retarget or a .json joint map); default: the source's own");
    cmd->add_option("--labels", args->source.labels_file,
                    "JSON {\"<clip stem>\": {\"field\": \"value\"}} (or a string, for field 'action') for bvh, humanml3d, smpl-npz");
    cmd->add_option("--up", args->up, "smpl-npz: up axis of AMASS-style files (auto = z; vMDM motion files are y)")
        ->capture_default_str()
        ->check(CLI::IsMember({"auto", "y", "z"}));
    cmd->add_option("--input-fps", args->input_fps, "Frame rate of inputs that do not record one (humanml3d, humanact12)")
        ->capture_default_str()
        ->check(number_in(0, 1e4, true));
    cmd->add_option("--contact-height", args->prepare.contact.max_height,
                    "Foot contact: max toe height above the window floor, m (ankles: plus their rest height above the toe)")
        ->capture_default_str()->check(number_in(0, 10, true));
    cmd->add_option("--contact-vertical-speed", args->prepare.contact.max_vertical_speed,
                    "Foot contact: max vertical speed of a foot joint in contact, m/s")
        ->capture_default_str()->check(number_in(0, 100, true));
    cmd->add_option("--python", args->source.python, "humanact12: Python interpreter that runs vmdm.datasets")->capture_default_str();
    cmd->add_option("--jobs", args->jobs, "Clips processed in parallel (0 = every available CPU)")->capture_default_str()->check(CLI::NonNegativeNumber);
    cmd->add_flag("--no-progress", args->no_progress, "Do not draw the progress bar");

    cmd->callback([args]() {
        configure_runtime();
        auto& a = *args;
        a.source.up = up_axis_from_name(a.up);
        a.source.humanml3d_fps = a.source.humanact12_fps = a.input_fps;
        if (a.source.python_path.empty()) a.source.python_path = python_package_dir();
        a.prepare.command = command_line();
        a.prepare.sources = {a.source.source + ":" + a.source.input};
        std::cerr << "vmdm prepare: reading " << a.source.source << " from " << a.source.input << "\n";
        PrepareSummary s = prepare_dataset(a.source, a.prepare, a.out, !a.no_progress, a.jobs);
        std::cout << "wrote " << a.out << "\n" << format_summary(s);
    });
}

}  // namespace vmdm::cli
