// `vmdm serve`: a resident sampler for the command line. A `vmdm sample` process spends ~1 s
// before main() (the dynamic loader maps LibTorch and its static initialisers register every
// operator) and ~0.1 s generating oneDNN kernels, against ~0.15 s for a one-motion DDIM 50 sample
// on a loaded model. The server pays that once; the `vmdm` launcher (launcher/launcher.cpp) hands
// it each `sample` command with the user's working folder, environment, umask and terminal
// (serve_protocol.h). Commands run one at a time, in this process: a second client meanwhile is
// told "busy" and runs the command itself. The last model used stays loaded (reloaded when its
// file changes).
//
// The working folder arrives as a descriptor and the command runs after fchdir() to it. The
// current folder is process-wide, which is safe here because only one command runs at a time and
// the server's other thread (Watcher) resolves no paths; the server returns to its own folder
// afterwards. A client is served only when it is this user, in the server's mount namespace, root
// folder and cgroups (else its command would see other files or escape its limits), and when its
// values of the settings read once per process (process_settings) are the server's; otherwise it
// is refused and runs the command itself.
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
#include <fstream>
#include <iostream>
#include <map>
#include <sstream>
#include <string_view>
#include <thread>

#include "commands.h"
#include "serve_protocol.h"
#include "vmdm/io/temp_folder.h"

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

// The socket's folder: created private when missing; one that another user owns or could have
// made, or that is a symlink or open to group or others, is refused (a server there would receive
// this user's terminal and environment). The launcher applies the same test before it connects.
void prepare_directory(const fs::path& dir) {
    const std::string folder = dir.empty() ? "." : dir.string();
    if (::mkdir(folder.c_str(), 0700) != 0 && errno != EEXIST)
        throw std::runtime_error("cannot create the socket's folder " + folder + ": " + errno_text());
    if (const std::string problem = proto::socket_folder_problem(folder); !problem.empty())
        throw std::runtime_error(problem + "; pass --socket PATH in a folder of yours with mode 700");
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

// What confines a process besides its uid. A command served for a client in another mount
// namespace, root folder (chroot) or cgroup would see other files, or escape its memory and CPU
// limits; such a client runs the command itself. Fields are empty where /proc cannot be read.
struct Confinement {
    std::string mount_namespace, root, cgroups;
};

Confinement confinement_of(const std::string& proc) {  // "/proc/self" or "/proc/<pid>"
    Confinement c;
    char link[256];
    const ssize_t n = ::readlink((proc + "/ns/mnt").c_str(), link, sizeof link);
    if (n > 0) c.mount_namespace.assign(link, static_cast<std::size_t>(n));
    struct stat st {};
    if (::stat((proc + "/root").c_str(), &st) == 0) c.root = std::to_string(st.st_dev) + ":" + std::to_string(st.st_ino);
    std::ifstream in(proc + "/cgroup");
    std::ostringstream text;
    if (in) text << in.rdbuf();
    c.cgroups = text.str();
    return c;
}

// Why a client confined as `client` must run its command itself ("" when it may be served here).
std::string confinement_difference(const Confinement& server, const Confinement& client) {
    auto differs = [](const std::string& s, const std::string& c, const std::string& what) -> std::string {
        if (s == c) return {};
        return c.empty() ? "cannot read the client's " + what + " (/proc)" : "the client runs in another " + what;
    };
    for (const auto& why : {differs(server.mount_namespace, client.mount_namespace, "mount namespace"),
                            differs(server.root, client.root, "root folder (chroot)"), differs(server.cgroups, client.cgroups, "cgroup")})
        if (!why.empty()) return why;
    return {};
}

// The environment variables this process reads once (at start, or on first use) and never again,
// so a served command would run with the server's values: the dynamic loader's and malloc's,
// libgomp's (OMP_*, GOMP_*), oneDNN's (DNNL_*, ONEDNN_*), OpenBLAS's, and vMDM's CPU allocator and
// product split (runtime.cpp, gemm.cpp). VMDM_NUM_THREADS and the like are read per command.
bool read_once_per_process(std::string_view name) {
    static constexpr std::string_view exact[] = {"VMDM_GEMM_SERIAL_MFLOP", "VMDM_CPU_ALLOCATOR", "LD_PRELOAD", "LD_LIBRARY_PATH",
                                                 "GLIBC_TUNABLES"};
    static constexpr std::string_view prefixes[] = {"OMP_", "GOMP_", "DNNL_", "ONEDNN_", "OPENBLAS_", "MALLOC_"};
    for (auto e : exact)
        if (name == e) return true;
    for (auto p : prefixes)
        if (name.substr(0, p.size()) == p) return true;
    return false;
}

using Settings = std::map<std::string, std::string>;  // name -> value, of the variables above

Settings process_settings(const std::vector<std::string>& env) {
    Settings out;
    for (const auto& e : env) {
        const auto eq = e.find('=');
        if (eq != std::string::npos && read_once_per_process(std::string_view(e).substr(0, eq))) out[e.substr(0, eq)] = e.substr(eq + 1);
    }
    return out;
}

// "" when the client's values are the server's, else which differ.
std::string settings_difference(const Settings& server, const Settings& client) {
    std::string names;
    auto note = [&](const std::string& name) { names += (names.empty() ? "" : ", ") + name; };
    for (const auto& [name, value] : client)
        if (auto it = server.find(name); it == server.end() || it->second != value) note(name);
    for (const auto& entry : server)
        if (!client.count(entry.first)) note(entry.first);
    return names.empty() ? std::string() : "the client's values of " + names + " differ from the server's (read once per process)";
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

// Runs a client's command line here, as if this process had been started in its place: its
// stdin/stdout/stderr, environment, umask and working folder (client_fds[3], entered by fchdir).
// `folder` gets the working folder's path, for the log.
int run_for_client(const proto::Request& request, int client_fds[proto::kRequestFds], int conn, int listen_fd, std::string& folder) {
    std::cout.flush();
    std::cerr.flush();
    std::fflush(nullptr);
    int saved[3];
    for (int i = 0; i < 3; ++i) saved[i] = ::fcntl(i, F_DUPFD_CLOEXEC, 3);
    UniqueFd saved_cwd(::open(".", O_PATH | O_DIRECTORY | O_CLOEXEC));
    const mode_t saved_mask = ::umask(static_cast<mode_t>(request.umask & 0777));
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
    std::vector<std::string> env_store(request.env);
    ::clearenv();
    for (auto& e : env_store) ::putenv(e.data());  // parse_request checked NAME=value
    std::vector<std::string> args(request.argv);
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);

    int status = 1;
    if (::fchdir(client_fds[3]) != 0) {
        std::cerr << "vmdm: the vmdm server cannot enter the working folder: " << errno_text() << "; run with VMDM_SERVER=off\n";
    } else {
        std::error_code ec;
        folder = fs::read_symlink("/proc/self/cwd", ec).string();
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

struct ServeOptions {
    std::string socket;
    double idle_exit_minutes = 0;
    double request_timeout_seconds = 10;
    std::string warm_up;
};

// What a request is checked against: this build, and the server's own settings read once per process.
struct ServerState {
    std::string identity;
    Settings settings;
    std::chrono::milliseconds request_timeout{10000};
};

void serve_connection(int conn, int listen_fd, const ServerState& server) {
    struct ucred peer {};
    socklen_t peer_len = sizeof peer;
    if (::getsockopt(conn, SOL_SOCKET, SO_PEERCRED, &peer, &peer_len) != 0 || peer.uid != ::getuid()) {
        log_line("refused a client of another user (uid " + std::to_string(peer.uid) + ")");
        return;
    }
    const auto deadline = proto::Clock::now() + server.request_timeout;  // for the whole request, however it trickles in
    if (!proto::write_all(conn, &proto::kReady, 1)) return;
    std::string body, error;
    int fds[proto::kRequestFds];
    if (!proto::recv_request(conn, body, fds, deadline, error)) {
        log_line("dropped a request: " + error);
        return;
    }
    struct Closer {
        int* fds;
        ~Closer() {
            for (int i = 0; i < proto::kRequestFds; ++i)
                if (fds[i] >= 0) ::close(fds[i]);
        }
    } closer{fds};
    auto refuse = [&](const std::string& why) {
        const std::string msg = std::string(1, proto::kRefused) + why + "\n";
        proto::write_all(conn, msg.data(), msg.size());
        log_line("refused a request: " + why);
    };
    proto::Request request;
    if (const std::string why = proto::parse_request(body, request); !why.empty()) return refuse(why);
    if (request.identity != server.identity)
        return refuse("another build of vmdm (this server runs " + server.identity + ", the client " + request.identity + ")");
    if (request.argv[1] != "sample") return refuse("the server runs `vmdm sample` only, not `" + request.argv[1] + "`");
    struct stat folder {};
    if (::fstat(fds[3], &folder) != 0 || !S_ISDIR(folder.st_mode)) return refuse("the working folder sent is not a folder");
    const std::string confined = confinement_difference(confinement_of("/proc/self"), confinement_of("/proc/" + std::to_string(peer.pid)));
    if (!confined.empty()) return refuse(confined + "; it runs the command itself");
    const std::string unlike = settings_difference(server.settings, process_settings(request.env));
    if (!unlike.empty()) return refuse(unlike + "; it runs the command itself");
    if (!proto::write_all(conn, &proto::kStarted, 1)) return;
    const auto t0 = std::chrono::steady_clock::now();
    std::string cwd;
    const int status = run_for_client(request, fds, conn, listen_fd, cwd);
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const bool cancelled = g_cancel.load();
    std::string line;
    for (std::size_t i = 1; i < request.argv.size(); ++i) line += (i > 1 ? " " : "") + request.argv[i];
    char timing[64];
    std::snprintf(timing, sizeof timing, "%.3f s", seconds);
    // logged before the client hears the status, so the log is complete when the client returns
    log_line("ran `vmdm " + line + "` in " + cwd + ": exit " + std::to_string(status) +
             (cancelled ? " (cancelled: the client hung up or the server is stopping)" : "") + ", " + timing);
    proto::write_i32(conn, proto::kExited, status);
}

void serve(const ServeOptions& o) {
    if (::pipe2(g_signal_pipe, O_CLOEXEC) != 0) throw std::runtime_error("cannot create a pipe: " + errno_text());
    ServerState state;
    state.identity = proto::file_identity(fs::read_symlink("/proc/self/exe").string());
    std::vector<std::string> own_env;
    for (char** e = environ; *e; ++e) own_env.emplace_back(*e);
    state.settings = process_settings(own_env);
    state.request_timeout = std::chrono::milliseconds(static_cast<int64_t>(o.request_timeout_seconds * 1000));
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
        // Its output goes to a private folder: a predictable name in the shared /tmp could be taken first.
        const TempFolder tmp("vmdm-serve-warm-up");
        std::vector<std::string> args{"vmdm", "sample", "--model", o.warm_up, "--num", "1", "--steps", "2", "--no-progress", "--out", tmp.file("warm-up.npz")};
        std::vector<char*> argv;
        for (auto& a : args) argv.push_back(a.data());
        std::cout.setstate(std::ios::failbit);  // its "generated ..." lines are not the user's
        g_serving = true;
        const int status = run_command_line(static_cast<int>(args.size()), argv.data());
        g_serving = false;
        std::cout.clear();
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
            if (conn.fd >= 0) serve_connection(conn.fd, listener.fd, state);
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
    cmd->add_option("--request-timeout", o->request_timeout_seconds,
                    "seconds a client may take to send its whole request before it is dropped")
        ->check(number_in(0, 3600, true))
        ->capture_default_str();
    cmd->add_option("--warm-up", o->warm_up, "a model to load and run once at start, so the first request is fast too")
        ->check(CLI::ExistingFile);
    cmd->callback([o] {
        if (o->socket.empty()) throw std::invalid_argument("--socket: VMDM_SERVER=off names no socket; pass --socket PATH");
        serve(*o);
    });
}

}  // namespace vmdm::cli
