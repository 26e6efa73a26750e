#include "vmdm/process.h"

#include <fcntl.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <stdexcept>

extern char** environ;

namespace vmdm {

int run_program(const std::vector<std::string>& argv, const RunProgramOptions& options) {
    if (argv.empty()) throw std::invalid_argument("run_program: no program given");
    std::vector<std::string> env_strings;
    bool had_python_path = false;
    for (char** e = environ; *e; ++e) {
        std::string kv = *e;
        if (!options.python_path.empty() && kv.rfind("PYTHONPATH=", 0) == 0) {
            kv = "PYTHONPATH=" + options.python_path + ":" + kv.substr(11);
            had_python_path = true;
        }
        env_strings.push_back(kv);
    }
    if (!options.python_path.empty() && !had_python_path) env_strings.push_back("PYTHONPATH=" + options.python_path);
    std::vector<char*> args, envp;
    for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
    args.push_back(nullptr);
    for (const auto& e : env_strings) envp.push_back(const_cast<char*>(e.c_str()));
    envp.push_back(nullptr);

    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    if (options.quiet) {
        posix_spawn_file_actions_addopen(&actions, 1, "/dev/null", O_WRONLY, 0);
        posix_spawn_file_actions_adddup2(&actions, 1, 2);
    }
    pid_t pid = 0;
    const int rc = ::posix_spawnp(&pid, argv[0].c_str(), &actions, nullptr, args.data(), envp.data());
    posix_spawn_file_actions_destroy(&actions);
    if (rc != 0) throw std::runtime_error("cannot run " + argv[0] + ": " + std::strerror(rc));
    int status = 0;
    while (::waitpid(pid, &status, 0) < 0)
        if (errno != EINTR) throw std::runtime_error("cannot run " + argv[0] + ": waitpid failed (" + std::strerror(errno) + ")");
    return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

}  // namespace vmdm
