// The `vmdm` command line: one file per subcommand, each adding itself to the app.
// A new command is a new cpp/cli/<name>.cpp with an add_<name>_command(app) and one line in main.cpp.
#pragma once
#include <CLI/CLI.hpp>

#include <string>

namespace vmdm::cli {

void add_prepare_command(CLI::App& app);
void add_info_command(CLI::App& app);
void add_train_command(CLI::App& app);
void add_sample_command(CLI::App& app);
void add_bench_command(CLI::App& app);
void add_retarget_command(CLI::App& app);
void add_train_evaluator_command(CLI::App& app);
void add_eval_command(CLI::App& app);
void add_export_command(CLI::App& app);
void add_merge_command(CLI::App& app);

// The command line as typed (for the files' metadata).
const std::string& command_line();
void set_command_line(int argc, char** argv);
// Folder of the running executable (build/bin for a build tree).
std::string executable_dir();

}  // namespace vmdm::cli
