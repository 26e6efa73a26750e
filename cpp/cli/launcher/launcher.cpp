// `vmdm`: the command a user types. It does not link LibTorch, so it starts in a millisecond.
// `vmdm sample ...` goes to a running `vmdm serve` when one listens (serve_protocol.h), which has
// LibTorch loaded, oneDNN's kernels generated and the model in memory: a one-motion sample then
// costs about what it costs through the Python API. Everything else, and `sample` when no server
// answers, is busy or is another build, runs `vmdm-core` (the full command line) in this process.
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <climits>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "../serve_protocol.h"

extern char** environ;

namespace {

namespace proto = vmdm::serve_protocol;

bool wait_readable(int fd, int timeout_ms) {
    struct pollfd p {fd, POLLIN, 0};
    int r;
    do r = ::poll(&p, 1, timeout_ms);
    while (r < 0 && errno == EINTR);
    return r > 0;
}

// Runs the command on the server: its exit status, or -1 when this process should run it itself.
int run_on_server(const std::string& core, int argc, char** argv) {
    const std::string path = proto::socket_path();
    struct stat st {};
    if (path.empty() || path.size() >= sizeof(sockaddr_un::sun_path) || ::stat(path.c_str(), &st) != 0 || !S_ISSOCK(st.st_mode))
        return -1;
    int sock = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (sock < 0) return -1;
    struct Closer {
        int fd;
        ~Closer() { ::close(fd); }
    } closer{sock};
    sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    std::memcpy(addr.sun_path, path.c_str(), path.size() + 1);
    if (::connect(sock, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) return -1;  // stale socket: no server
    // Only a server of this user gets our terminal and environment.
    struct ucred cred {};
    socklen_t len = sizeof cred;
    if (::getsockopt(sock, SOL_SOCKET, SO_PEERCRED, &cred, &len) != 0 || cred.uid != ::getuid()) return -1;
    char c = 0;
    if (!wait_readable(sock, 5000) || !proto::read_all(sock, &c, 1) || c != proto::kReady) return -1;  // hung or busy

    char cwd[PATH_MAX];
    if (!::getcwd(cwd, sizeof cwd)) return -1;
    const mode_t mask = ::umask(0);
    ::umask(mask);
    char mask_text[8];
    std::snprintf(mask_text, sizeof mask_text, "%o", static_cast<unsigned>(mask));
    std::vector<std::string> fields{proto::kMagic, proto::file_identity(core), cwd, mask_text, std::to_string(argc)};
    for (int i = 0; i < argc; ++i) fields.emplace_back(argv[i]);
    std::size_t envc = 0;
    for (char** e = environ; *e; ++e) ++envc;
    fields.push_back(std::to_string(envc));
    for (char** e = environ; *e; ++e) fields.emplace_back(*e);
    const int fds[3] = {STDIN_FILENO, STDOUT_FILENO, STDERR_FILENO};
    if (!proto::send_request(sock, fields, fds)) return -1;
    if (!wait_readable(sock, 10000) || !proto::read_all(sock, &c, 1) || c != proto::kStarted) return -1;  // refused: run it here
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
