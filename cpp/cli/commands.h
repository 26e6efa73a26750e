// The `vmdm` command line: one file per subcommand, each adding itself to the app.
// A new command is a new cpp/cli/<name>.cpp with an add_<name>_command(app) and one line in main.cpp.
#pragma once
#include <CLI/CLI.hpp>

#include <atomic>
#include <cmath>
#include <limits>
#include <string>

#include "serve_protocol.h"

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
void add_serve_command(CLI::App& app);

// The whole command line (main.cpp); `vmdm serve` runs its clients' commands through it as well.
int run_command_line(int argc, char** argv);

// Inside `vmdm serve` (serve.cpp), while a client's command runs: true, and the flag that turns
// true when the client hangs up (the samplers poll it and stop). Outside: false and nullptr.
bool serving();
const std::atomic<bool>* serve_cancel_flag();

// A number option that must be finite and within [lo, hi] (CLI11's own range checks let NaN
// through): `--steps -1` and `--guidance nan` fail at parse time with
// "--steps: expected a finite number >= 1, got -1".
inline CLI::Validator number_in(double lo, double hi = std::numeric_limits<double>::infinity(), bool lo_open = false) {
    std::string want = "a finite number";
    if (std::isfinite(lo) && std::isfinite(hi)) want += " in " + std::string(lo_open ? "(" : "[") + CLI::detail::to_string(lo) + ", " + CLI::detail::to_string(hi) + "]";
    else if (std::isfinite(lo)) want += (lo_open ? " > " : " >= ") + CLI::detail::to_string(lo);
    return CLI::Validator(
        [=](std::string& text) -> std::string {
            double v = 0;
            try {
                size_t used = 0;
                v = std::stod(text, &used);
                if (used != text.size()) return "expected " + want + ", got '" + text + "'";
            } catch (const std::exception&) {
                return "expected " + want + ", got '" + text + "'";
            }
            if (!std::isfinite(v) || v < lo || v > hi || (lo_open && v == lo)) return "expected " + want + ", got " + text;
            return {};
        },
        want);
}

// The command line as typed (for the files' metadata).
const std::string& command_line();
void set_command_line(int argc, char** argv);
using serve_protocol::executable_dir;  // folder of the running executable (build/bin for a build tree)

}  // namespace vmdm::cli
