// Starting a helper program (the Python side of `vmdm prepare --source humanact12`, the loss plot).
#pragma once
#include <string>
#include <vector>

namespace vmdm {

struct RunProgramOptions {
    std::string python_path;  // prepended to PYTHONPATH when not empty
    bool quiet = false;       // its stdout and stderr go to /dev/null
};

// Runs argv[0] (a bare name is looked up in PATH) with the arguments argv[1..] as they are: no
// shell, so paths with quotes, spaces or `$` need no quoting. Waits for it and returns its exit
// status (128 + the signal number when a signal ended it); throws std::runtime_error "cannot run
// PROGRAM: ..." when it cannot be started.
int run_program(const std::vector<std::string>& argv, const RunProgramOptions& options = {});

}  // namespace vmdm
