// `vmdm`: the command a user types. It does not link LibTorch, so it starts in a millisecond.
// `vmdm sample ...` goes to a running `vmdm serve` when one listens (serve_protocol.h), which has
// LibTorch loaded, oneDNN's kernels generated and the model in memory: a one-motion sample then
// costs about what it costs through the Python API. Everything else, and `sample` when no server
// answers, is busy or is another build, runs `vmdm-core` (the full command line) in this process.
#include <fcntl.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "../serve_protocol.h"

extern char** environ;

namespace {

namespace proto = vmdm::serve_protocol;

constexpr int kConnectTimeoutMs = 2000;  // a server that stopped accepting (SIGSTOP, a full backlog) must not hang us
constexpr int kReadyTimeoutMs = 5000, kStartTimeoutMs = 10000;

bool wait_readable(int fd, int timeout_ms) {
    return proto::wait_readable_until(fd, proto::Clock::now() + std::chrono::milliseconds(timeout_ms));
}

// Runs the command on the server: its exit status, or -1 when this process should run it itself.
int run_on_server(const std::string& core, int argc, char** argv) {
    const std::string path = proto::socket_path();
    struct stat st {};
    if (path.empty() || path.size() >= sizeof(sockaddr_un::sun_path) || ::lstat(path.c_str(), &st) != 0 || !S_ISSOCK(st.st_mode))
        return -1;
    // A socket in a folder another user could have made or can write is not trusted (serve refuses such folders too).
    const std::string folder = std::filesystem::path(path).parent_path().string();
    if (!proto::socket_folder_problem(folder.empty() ? "." : folder).empty()) return -1;
    int sock = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (sock < 0) return -1;
    struct Closer {
        int fd;
        ~Closer() { ::close(fd); }
    } closer{sock};
    sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    std::memcpy(addr.sun_path, path.c_str(), path.size() + 1);
    // A Unix socket's connect waits (for room in the server's backlog) at most SO_SNDTIMEO.
    struct timeval connect_timeout {kConnectTimeoutMs / 1000, (kConnectTimeoutMs % 1000) * 1000}, none {0, 0};
    ::setsockopt(sock, SOL_SOCKET, SO_SNDTIMEO, &connect_timeout, sizeof connect_timeout);
    if (::connect(sock, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) return -1;  // stale socket or no answer: no server
    ::setsockopt(sock, SOL_SOCKET, SO_SNDTIMEO, &none, sizeof none);
    // Only a server of this user gets our terminal and environment.
    struct ucred cred {};
    socklen_t len = sizeof cred;
    if (::getsockopt(sock, SOL_SOCKET, SO_PEERCRED, &cred, &len) != 0 || cred.uid != ::getuid()) return -1;
    char c = 0;
    if (!wait_readable(sock, kReadyTimeoutMs) || !proto::read_all(sock, &c, 1) || c != proto::kReady) return -1;  // hung or busy

    // The working folder travels as a descriptor (O_PATH: a folder we may enter but not list works too).
    const int cwd = ::open(".", O_PATH | O_DIRECTORY | O_CLOEXEC);
    if (cwd < 0) return -1;
    struct Closer cwd_closer{cwd};
    proto::Request request;
    request.identity = proto::file_identity(core);
    request.umask = ::umask(0);
    ::umask(request.umask);
    request.argv.assign(argv, argv + argc);
    for (char** e = environ; *e; ++e) request.env.emplace_back(*e);
    const int fds[proto::kRequestFds] = {STDIN_FILENO, STDOUT_FILENO, STDERR_FILENO, cwd};
    if (!proto::send_request(sock, request, fds)) return -1;
    if (!wait_readable(sock, kStartTimeoutMs) || !proto::read_all(sock, &c, 1) || c != proto::kStarted) return -1;  // refused: run it here
    // From here the command is the server's: it writes to our stdout/stderr until it answers.
    int32_t status = 0;
    if (!proto::read_all(sock, &c, 1) || c != proto::kExited || !proto::read_i32(sock, status)) {
        std::fprintf(stderr,
                     "vmdm: the vmdm server at %s stopped while running this command (its log says why); "
                     "run it again, or with VMDM_SERVER=off to run it without the server\n",
                     path.c_str());
        return 70;
    }
    return status;
}

}  // namespace

int main(int argc, char** argv) {
    const std::string core = proto::executable_dir() + "/vmdm-core";
    if (argc >= 2 && std::strcmp(argv[1], "sample") == 0) {
        const int status = run_on_server(core, argc, argv);
        if (status >= 0) return status;
    }
    ::execv(core.c_str(), argv);
    std::fprintf(stderr, "vmdm: cannot run %s: %s (build it with `make build`)\n", core.c_str(), std::strerror(errno));
    return 127;
}
