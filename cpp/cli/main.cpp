// vmdm: the command-line front end of the vMDM library (SPEC §7).

#include <c10/util/Exception.h>
#include <torch/version.h>

#include <iostream>

#include "commands.h"
#include "vmdm/diffusion/distributed.h"
#include "vmdm/runtime.h"

namespace vmdm::cli {

namespace {
std::string g_command_line;

// What this build was made with: scripts and tests ask it (e.g. whether more than one process can
// train on the CPU, which needs Gloo).
std::string version_text() {
    std::string backends;
    if (dist::have_gloo()) backends = "gloo";
    if (dist::have_nccl()) backends += backends.empty() ? "nccl" : " nccl";
    return std::string("vmdm 0.1.0 (LibTorch ") + TORCH_VERSION + "; distributed: " + (backends.empty() ? "none" : backends) + ")";
}
}  // namespace

const std::string& command_line() { return g_command_line; }

void set_command_line(int argc, char** argv) {
    g_command_line.clear();
    for (int i = 0; i < argc; ++i) {
        std::string a = argv[i];
        bool quote = a.empty() || a.find_first_of(" \t\"'\\$") != std::string::npos;
        g_command_line += (i ? " " : "") + (quote ? "'" + a + "'" : a);
    }
}

int run_command_line(int argc, char** argv) {
    CLI::App app{"vMDM: human-motion generation by diffusion (prepare, train, sample, info)", "vmdm"};
    app.require_subcommand(1);
    app.set_version_flag("--version", version_text());
    set_command_line(argc, argv);
    add_prepare_command(app);
    add_merge_command(app);
    add_info_command(app);
    add_train_command(app);
    add_sample_command(app);
    add_serve_command(app);
    add_train_evaluator_command(app);
    add_eval_command(app);
    add_retarget_command(app);
    add_bench_command(app);
    add_export_command(app);
    // A word where a (sub)command is expected that names none: say so, and list the commands
    // (CLI11 alone answers "A subcommand is required").
    {
        CLI::App* level = &app;
        for (int i = 1; i < argc && level && !level->get_subcommands({}).empty(); ++i) {
            std::string word = argv[i];
            if (word.empty() || word[0] == '-') break;
            CLI::App* sub = nullptr;
            try {
                sub = level->get_subcommand(word);
            } catch (const CLI::OptionNotFound&) {
                std::string names;
                for (auto* c : level->get_subcommands({})) names += (names.empty() ? "" : ", ") + c->get_name();
                std::string where = level == &app ? "vmdm" : "vmdm " + level->get_name();
                std::cerr << where << ": error: unknown command '" << word << "'; expected one of: " << names << "\n";
                return 2;
            }
            level = sub;
        }
    }
    try {
        app.parse(argc, argv);  // subcommand callbacks run here
    } catch (const CLI::ParseError& e) {
        return app.exit(e);
    } catch (const c10::Error& e) {  // LibTorch: its message without the C++ backtrace
        std::string cmd = app.get_subcommands().empty() ? "vmdm" : "vmdm " + app.get_subcommands()[0]->get_name();
        std::cerr << cmd << ": error: " << e.what_without_backtrace() << "\n";
        return 1;
    } catch (const std::exception& e) {
        std::string cmd = app.get_subcommands().empty() ? "vmdm" : "vmdm " + app.get_subcommands()[0]->get_name();
        std::cerr << cmd << ": error: " << e.what() << "\n";
        return 1;
    }
    return 0;
}

}  // namespace vmdm::cli

int main(int argc, char** argv) { return vmdm::cli::run_command_line(argc, argv); }
