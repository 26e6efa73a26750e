// `vmdm serve`: a resident sampler for the command line. A `vmdm sample` process spends ~1 s
// before main() (the dynamic loader maps LibTorch and its static initialisers register every
// operator) and ~0.1 s generating oneDNN kernels, against ~0.15 s for a one-motion DDIM 50 sample
// on a loaded model. The server pays that once; the `vmdm` launcher (launcher/launcher.cpp) hands
// it each `sample` command with the user's working directory, environment, umask and terminal
// (serve_protocol.h). Commands run one at a time, in this process: a second client meanwhile is
// told "busy" and runs the command itself. The last model used stays loaded (reloaded when its
// file changes).
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <thread>

#include "commands.h"
#include "serve_protocol.h"

extern char** environ;

namespace vmdm::cli {

namespace {

namespace proto = serve_protocol;
namespace fs = std::filesystem;

std::atomic<bool> g_serving{false};
std::atomic<bool> g_cancel{false};
int g_signal_pipe[2] = {-1, -1};

void on_stop_signal(int) {
    const char c = 1;
    ssize_t ignored = ::write(g_signal_pipe[1], &c, 1);
    (void)ignored;
}

std::string errno_text() { return std::strerror(errno); }

struct UniqueFd {
    int fd = -1;
    explicit UniqueFd(int f = -1) : fd(f) {}
    UniqueFd(const UniqueFd&) = delete;
    UniqueFd& operator=(const UniqueFd&) = delete;
    ~UniqueFd() {
        if (fd >= 0) ::close(fd);
    }
};

void log_line(const std::string& text) {
    std::cerr << "vmdm serve: " << text << std::endl;
}

// The socket's folder: created private when missing; one another user owns or can write is refused
// (a server there would receive this user's terminal and environment).
void prepare_directory(const fs::path& dir) {
    if (dir.empty()) return;
    struct stat st {};
    if (::stat(dir.c_str(), &st) != 0) {
        if (::mkdir(dir.c_str(), 0700) != 0 && errno != EEXIST)
            throw std::runtime_error("cannot create the socket's folder " + dir.string() + ": " + errno_text());
        if (::stat(dir.c_str(), &st) != 0) throw std::runtime_error("cannot read the socket's folder " + dir.string() + ": " + errno_text());
    }
    if (!S_ISDIR(st.st_mode)) throw std::runtime_error(dir.string() + " is not a folder (the socket's folder)");
    const bool sticky_shared = (st.st_mode & S_ISVTX) != 0;  // /tmp itself: each user's files are their own
    if (st.st_uid != ::getuid() && !sticky_shared)
        throw std::runtime_error("the socket's folder " + dir.string() + " belongs to another user; pass --socket PATH in a folder of yours");
    if ((st.st_mode & 022) != 0 && !sticky_shared)
        throw std::runtime_error("the socket's folder " + dir.string() + " is writable by other users; make it private (chmod 700) or pass --socket");
}

int listen_on(const std::string& path) {
    if (path.size() >= sizeof(sockaddr_un::sun_path))
        throw std::runtime_error("--socket " + path + ": a Unix socket path has at most " + std::to_string(sizeof(sockaddr_un::sun_path) - 1) + " characters");
    prepare_directory(fs::path(path).parent_path());
    sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    std::memcpy(addr.sun_path, path.c_str(), path.size() + 1);
    struct stat st {};
    if (::lstat(path.c_str(), &st) == 0) {
        if (!S_ISSOCK(st.st_mode)) throw std::runtime_error(path + " exists and is not a socket; remove it or pass another --socket");
        UniqueFd probe(::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0));
        if (::connect(probe.fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0)
            throw std::runtime_error("another vmdm serve already listens on " + path + "; stop it first, or pass another --socket");
        ::unlink(path.c_str());  // left by a server that did not stop cleanly
    }
    int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0) throw std::runtime_error("cannot create a socket: " + errno_text());
    const mode_t old_mask = ::umask(077);  // the socket is born private
    const int bound = ::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr);
    ::umask(old_mask);
    if (bound != 0 || ::listen(fd, 16) != 0) {
        const std::string why = errno_text();
        ::close(fd);
        throw std::runtime_error("cannot listen on " + path + ": " + why);
    }
    return fd;
}

bool same_user(int conn) {
    struct ucred cred {};
    socklen_t len = sizeof cred;
    return ::getsockopt(conn, SOL_SOCKET, SO_PEERCRED, &cred, &len) == 0 && cred.uid == ::getuid();
}

// While a command runs: a client hanging up, or a stop signal to the server, cancels it; other
// clients are told "busy".
class Watcher {
public:
    Watcher(int conn, int listen_fd) : conn_(conn), listen_(listen_fd) {
        if (::pipe2(stop_, O_CLOEXEC) != 0) throw std::runtime_error("cannot create a pipe: " + errno_text());
        thread_ = std::thread([this] { run(); });
    }
    ~Watcher() {
        const char c = 1;
        ssize_t ignored = ::write(stop_[1], &c, 1);
        (void)ignored;
        thread_.join();
        ::close(stop_[0]);
        ::close(stop_[1]);
    }

private:
    void run() {
        bool watch_conn = true, watch_signal = true;
        for (;;) {
            struct pollfd p[4] = {{stop_[0], POLLIN, 0}, {listen_, POLLIN, 0}, {watch_conn ? conn_ : -1, POLLIN | POLLRDHUP, 0},
                                  {watch_signal ? g_signal_pipe[0] : -1, POLLIN, 0}};
            if (::poll(p, 4, -1) < 0) {
                if (errno == EINTR) continue;
                return;
            }
            if (p[0].revents) return;
            if (p[2].revents) {  // the client sends nothing more: readable means it hung up
                g_cancel = true;
                watch_conn = false;
            }
            if (p[3].revents) {  // SIGTERM/SIGINT/SIGHUP: stop this command; the main loop then exits (the byte stays)
                g_cancel = true;
                watch_signal = false;
            }
            if (p[1].revents & POLLIN) {
                UniqueFd other(::accept4(listen_, nullptr, nullptr, SOCK_CLOEXEC));
                if (other.fd >= 0) proto::write_all(other.fd, &proto::kBusy, 1);
            }
        }
    }
    int conn_, listen_;
    int stop_[2] = {-1, -1};
    std::thread thread_;
};

// Runs a client's command line here, as if this process had been started in its place.
int run_for_client(const std::vector<std::string>& argv_text, const std::vector<std::string>& env_text, const std::string& cwd,
                   mode_t mask, int client_fds[3], int conn, int listen_fd) {
    std::cout.flush();
    std::cerr.flush();
    std::fflush(nullptr);
    int saved[3];
    for (int i = 0; i < 3; ++i) saved[i] = ::fcntl(i, F_DUPFD_CLOEXEC, 3);
    UniqueFd saved_cwd(::open(".", O_RDONLY | O_DIRECTORY | O_CLOEXEC));
    const mode_t saved_mask = ::umask(mask);
    std::vector<char*> saved_env;
    for (char** e = environ; *e; ++e) saved_env.push_back(*e);
    std::ios saved_out_format(nullptr), saved_err_format(nullptr);
    saved_out_format.copyfmt(std::cout);
    saved_err_format.copyfmt(std::cerr);

    for (int i = 0; i < 3; ++i) {
        ::dup2(client_fds[i], i);
        ::close(client_fds[i]);
        client_fds[i] = -1;
    }
    std::vector<std::string> env_store(env_text);
    ::clearenv();
    for (auto& e : env_store)
        if (e.find('=') != std::string::npos) ::putenv(e.data());
    std::vector<std::string> args(argv_text);
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);

    int status = 1;
    if (::chdir(cwd.c_str()) != 0) {
        std::cerr << "vmdm: the vmdm server cannot enter the working folder " << cwd << ": " << errno_text()
                  << "; run with VMDM_SERVER=off\n";
    } else {
        g_cancel = false;
        g_serving = true;
        Watcher watcher(conn, listen_fd);
        try {
            status = run_command_line(static_cast<int>(args.size()), argv.data());
        } catch (const std::exception& e) {  // run_command_line catches what commands throw; this is the rest
            std::cerr << "vmdm: error: " << e.what() << "\n";
            status = 70;
        } catch (...) {
            std::cerr << "vmdm: error: an unknown exception\n";
            status = 70;
        }
        std::cout.flush();
        std::cerr.flush();
        std::fflush(nullptr);
        g_serving = false;
    }
    // Back to the server's own descriptors: the client's pipes close here, before it hears the status.
    for (int i = 0; i < 3; ++i) {
        ::dup2(saved[i], i);
        ::close(saved[i]);
    }
    std::cout.clear();  // a client that closed its stdout leaves the stream failed
    std::cerr.clear();
    std::cout.copyfmt(saved_out_format);
    std::cerr.copyfmt(saved_err_format);
    ::clearenv();
    for (char* e : saved_env) ::putenv(e);
    if (saved_cwd.fd >= 0 && ::fchdir(saved_cwd.fd) != 0) log_line("cannot return to the start folder: " + errno_text());
    ::umask(saved_mask);
    return status;
}

void serve_connection(int conn, int listen_fd, const std::string& identity) {
    if (!same_user(conn)) {
        log_line("refused a client of another user");
        return;
    }
    if (!proto::write_all(conn, &proto::kReady, 1)) return;
    struct timeval tv {10, 0};
    ::setsockopt(conn, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    std::vector<std::string> f;
    int fds[3];
    std::string error;
    if (!proto::recv_request(conn, f, fds, error)) {
        log_line("dropped a request: " + error);
        return;
    }
    struct Closer {
        int* fds;
        ~Closer() {
            for (int i = 0; i < 3; ++i)
                if (fds[i] >= 0) ::close(fds[i]);
        }
    } closer{fds};
    auto refuse = [&](const std::string& why) {
        const std::string msg = std::string(1, proto::kRefused) + why + "\n";
        proto::write_all(conn, msg.data(), msg.size());
        log_line("refused a request: " + why);
    };
    // magic, identity, cwd, umask, argc, argv..., envc, env...
    std::size_t argc = 0, envc = 0;
    try {
        if (f.size() < 6 || f[0] != proto::kMagic) return refuse("not a " + std::string(proto::kMagic) + " request");
        argc = std::stoul(f[4]);
        if (argc < 2 || 5 + argc >= f.size()) return refuse("a malformed argument list");
        envc = std::stoul(f[5 + argc]);
        if (6 + argc + envc != f.size()) return refuse("a malformed environment");
    } catch (const std::exception&) {
        return refuse("a malformed request");
    }
    if (f[1] != identity) return refuse("another build of vmdm (this server runs " + identity + ", the client " + f[1] + ")");
    if (f[6] != "sample") return refuse("the server runs `vmdm sample` only, not `" + f[6] + "`");
    mode_t mask = 022;
    try {
        mask = static_cast<mode_t>(std::stoul(f[3], nullptr, 8) & 0777);
    } catch (const std::exception&) {
    }
    if (!proto::write_all(conn, &proto::kStarted, 1)) return;
    tv = {0, 0};
    ::setsockopt(conn, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    const std::vector<std::string> argv(f.begin() + 5, f.begin() + 5 + static_cast<std::ptrdiff_t>(argc));
    const std::vector<std::string> env(f.begin() + 6 + static_cast<std::ptrdiff_t>(argc), f.end());
    const auto t0 = std::chrono::steady_clock::now();
    const int status = run_for_client(argv, env, f[2], mask, fds, conn, listen_fd);
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const bool cancelled = g_cancel.load();
    std::string line;
    for (std::size_t i = 1; i < argv.size(); ++i) line += (i > 1 ? " " : "") + argv[i];
    char timing[64];
    std::snprintf(timing, sizeof timing, "%.3f s", seconds);
    // logged before the client hears the status, so the log is complete when the client returns
    log_line("ran `vmdm " + line + "` in " + f[2] + ": exit " + std::to_string(status) +
             (cancelled ? " (cancelled: the client hung up or the server is stopping)" : "") + ", " + timing);
    proto::write_i32(conn, proto::kExited, status);
}

struct ServeOptions {
    std::string socket;
    double idle_exit_minutes = 0;
    std::string warm_up;
};

void serve(const ServeOptions& o) {
    if (::pipe2(g_signal_pipe, O_CLOEXEC) != 0) throw std::runtime_error("cannot create a pipe: " + errno_text());
    const std::string self = fs::read_symlink("/proc/self/exe").string();
    const std::string identity = proto::file_identity(self);
    UniqueFd listener(listen_on(o.socket));
    struct Unlinker {
        std::string path;
        ~Unlinker() { ::unlink(path.c_str()); }
    } unlinker{o.socket};
    ::signal(SIGPIPE, SIG_IGN);  // a client's closed pipe is an EPIPE, not the server's end
    struct sigaction sa {};
    sa.sa_handler = on_stop_signal;
    ::sigaction(SIGINT, &sa, nullptr);
    ::sigaction(SIGTERM, &sa, nullptr);
    ::sigaction(SIGHUP, &sa, nullptr);

    if (!o.warm_up.empty()) {
        // One tiny sample: loads the model and generates oneDNN's kernels for batch 1.
        const auto t0 = std::chrono::steady_clock::now();
        const fs::path tmp = fs::temp_directory_path() / ("vmdm-serve-warm-up-" + std::to_string(::getpid()) + ".npz");
        std::vector<std::string> args{"vmdm", "sample", "--model", o.warm_up, "--num", "1", "--steps", "2", "--no-progress", "--out", tmp.string()};
        std::vector<char*> argv;
        for (auto& a : args) argv.push_back(a.data());
        std::cout.setstate(std::ios::failbit);  // its "generated ..." lines are not the user's
        g_serving = true;
        const int status = run_command_line(static_cast<int>(args.size()), argv.data());
        g_serving = false;
        std::cout.clear();
        std::error_code ec;
        fs::remove(tmp, ec);
        if (status != 0) throw std::runtime_error("--warm-up " + o.warm_up + ": the warm-up sample failed (above)");
        char timing[64];
        std::snprintf(timing, sizeof timing, "%.2f s", std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
        log_line("warmed up with " + o.warm_up + " in " + timing);
    }
    log_line("serving `vmdm sample` on " + o.socket + " (pid " + std::to_string(::getpid()) +
             "); stop it with Ctrl-C or `kill " + std::to_string(::getpid()) + "`");
    using Clock = std::chrono::steady_clock;
    auto last = Clock::now();
    for (;;) {
        int timeout = -1;
        if (o.idle_exit_minutes > 0) {
            const double left = o.idle_exit_minutes * 60 - std::chrono::duration<double>(Clock::now() - last).count();
            if (left <= 0) {
                log_line("idle for " + CLI::detail::to_string(o.idle_exit_minutes) + " min: stopping");
                break;
            }
            timeout = static_cast<int>(left * 1000) + 1;
        }
        struct pollfd p[2] = {{listener.fd, POLLIN, 0}, {g_signal_pipe[0], POLLIN, 0}};
        const int r = ::poll(p, 2, timeout);
        if (r < 0 && errno == EINTR) continue;
        if (r < 0) throw std::runtime_error("poll: " + errno_text());
        if (p[1].revents) {
            log_line("stopping");
            break;
        }
        if (p[0].revents & POLLIN) {
            UniqueFd conn(::accept4(listener.fd, nullptr, nullptr, SOCK_CLOEXEC));
            if (conn.fd >= 0) serve_connection(conn.fd, listener.fd, identity);
            last = Clock::now();
        }
    }
}

}  // namespace

bool serving() { return g_serving.load(); }
const std::atomic<bool>* serve_cancel_flag() { return g_serving.load() ? &g_cancel : nullptr; }

void add_serve_command(CLI::App& app) {
    auto o = std::make_shared<ServeOptions>();
    o->socket = proto::socket_path();
    auto* cmd = app.add_subcommand(
        "serve",
        "Keep a sampler resident: `vmdm sample` then runs in this process (LibTorch loaded, kernels ready, the model in "
        "memory) instead of starting one, ~1 s less per call. Uses $VMDM_SERVER, else $XDG_RUNTIME_DIR/vmdm-server.sock, "
        "else /tmp/vmdm-<uid>/server.sock; VMDM_SERVER=off makes `vmdm sample` ignore it");
    cmd->add_option("--socket", o->socket, "the Unix socket to listen on")->capture_default_str();
    cmd->add_option("--idle-exit", o->idle_exit_minutes, "stop after this many minutes without a request (0: never)")
        ->check(number_in(0, 1e6))
        ->capture_default_str();
    cmd->add_option("--warm-up", o->warm_up, "a model to load and run once at start, so the first request is fast too")
        ->check(CLI::ExistingFile);
    cmd->callback([o] {
        if (o->socket.empty()) throw std::invalid_argument("--socket: VMDM_SERVER=off names no socket; pass --socket PATH");
        serve(*o);
    });
}

}  // namespace vmdm::cli
