// The resident sampler's wire format: `vmdm serve` (cpp/cli/serve.cpp) and the `vmdm` launcher
// (cpp/cli/launcher/launcher.cpp) talk over a Unix stream socket. No LibTorch here: the launcher
// must start in milliseconds, and the fuzz target fuzz_serve_protocol (cpp/fuzz) compiles it.
//
//   server -> client  'A' ready, or 'B' busy with another command (the client runs it itself)
//   client -> server  the request: u32 length (little endian), then NUL-terminated strings
//                     kMagic, build identity, umask (octal), argc, argv..., envc, env...; four
//                     descriptors ride along (SCM_RIGHTS): the client's stdin, stdout and stderr, so
//                     the command writes to the user's terminal or pipes as if run there, and its
//                     working folder (O_PATH), so relative paths resolve in that very folder and not
//                     in whatever a path string names by the time the server looks it up
//   server -> client  'R' + a reason line (refused: another build of vmdm, another confinement,
//                     other process-wide settings; the client runs the command itself), or 'S' (started)
//   server -> client  'X' + the exit status (i32, little endian) once the command has finished and
//                     the server has closed its copies of the client's descriptors
// The client hanging up while the command runs (Ctrl-C) cancels it at the next sampler step.
#pragma once
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <climits>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

namespace vmdm::serve_protocol {

inline constexpr char kMagic[] = "vmdm-serve-2";
inline constexpr std::size_t kMaxRequestBytes = 4u << 20;  // argv + environment; more is not a request
inline constexpr char kReady = 'A', kBusy = 'B', kRefused = 'R', kStarted = 'S', kExited = 'X';
inline constexpr int kRequestFds = 4;  // stdin, stdout, stderr, working folder
using Clock = std::chrono::steady_clock;

// Where the server listens: $VMDM_SERVER if set ("off" turns the server off for this client),
// else $XDG_RUNTIME_DIR/vmdm-server.sock, else /tmp/vmdm-<uid>/server.sock.
inline std::string socket_path() {
    if (const char* s = std::getenv("VMDM_SERVER"); s && *s) return std::strcmp(s, "off") == 0 ? std::string() : std::string(s);
    if (const char* x = std::getenv("XDG_RUNTIME_DIR"); x && *x) return std::string(x) + "/vmdm-server.sock";
    return "/tmp/vmdm-" + std::to_string(::getuid()) + "/server.sock";
}

// Why `dir` may not hold this user's socket, or "" when it may. Accepted: a real folder (lstat: a
// symlink could be pointed elsewhere later) owned by this user with no permission bits for group or
// others, or a sticky folder owned by root (/tmp itself: there each user's files stay their own).
// Anything else could be another user's: a vmdm-<uid> folder made in /tmp by someone else first
// (even with mode 1777) would let them replace the socket or watch who connects.
inline std::string socket_folder_problem(const std::string& dir) {
    struct stat st {};
    if (::lstat(dir.c_str(), &st) != 0) return "cannot read the socket's folder " + dir + ": " + std::strerror(errno);
    if (S_ISLNK(st.st_mode)) return "the socket's folder " + dir + " is a symbolic link; expected a real folder";
    if (!S_ISDIR(st.st_mode)) return dir + " is not a folder (the socket's folder)";
    if (st.st_uid == 0 && (st.st_mode & S_ISVTX)) return {};
    if (st.st_uid != ::getuid())
        return "the socket's folder " + dir + " belongs to another user (uid " + std::to_string(st.st_uid) +
               "); expected a folder of yours";
    if (st.st_mode & 077) {
        char mode[8];
        std::snprintf(mode, sizeof mode, "%o", static_cast<unsigned>(st.st_mode & 07777));
        return "the socket's folder " + dir + " has mode " + mode + "; expected no permissions for group and others (chmod 700)";
    }
    return {};
}

// Names one version of a file (device, inode, size, modification time; empty if it cannot be read).
// Of vmdm-core it names the build: a rebuilt or another build tree's differs, so a server started
// before a rebuild never runs a newer client's command with older code. Of a model file it keys
// the server's loaded model.
inline std::string file_identity(const std::string& path) {
    struct stat st {};
    if (::stat(path.c_str(), &st) != 0) return {};
    return std::to_string(st.st_dev) + ":" + std::to_string(st.st_ino) + ":" + std::to_string(st.st_size) + ":" +
           std::to_string(st.st_mtim.tv_sec) + "." + std::to_string(st.st_mtim.tv_nsec);
}

// Folder of the running executable (build/bin for a build tree).
inline std::string executable_dir() {
    char buf[PATH_MAX];
    ssize_t n = ::readlink("/proc/self/exe", buf, sizeof buf - 1);
    if (n <= 0) return ".";
    std::string path(buf, static_cast<std::size_t>(n));
    auto slash = path.find_last_of('/');
    return slash == std::string::npos ? "." : path.substr(0, slash);
}

// ---- the request, as data: pure functions (no I/O), fuzzed by fuzz_serve_protocol ----

struct Request {
    std::string identity;            // file_identity() of the client's vmdm-core
    unsigned umask = 022;
    std::vector<std::string> argv;   // "vmdm", "sample", ...
    std::vector<std::string> env;    // NAME=value
};

// A decimal count: digits only (no sign, blank or "0x": std::stoul would take "-2" as 2^64 - 2) and
// at most `max`, checked digit by digit so that nothing computed from it can wrap.
inline bool parse_count(std::string_view text, std::size_t max, std::size_t& value) {
    if (text.empty()) return false;
    std::size_t v = 0;
    for (char c : text) {
        if (c < '0' || c > '9') return false;
        const std::size_t digit = static_cast<std::size_t>(c - '0');
        if (digit > max || v > (max - digit) / 10) return false;
        v = v * 10 + digit;
    }
    value = v;
    return true;
}

// A umask in octal digits, at most 0777.
inline bool parse_umask(std::string_view text, unsigned& mask) {
    if (text.empty() || text.size() > 4) return false;
    unsigned v = 0;
    for (char c : text) {
        if (c < '0' || c > '7') return false;
        v = v * 8 + static_cast<unsigned>(c - '0');
    }
    if (v > 0777) return false;
    mask = v;
    return true;
}

// The request's body: its strings, each NUL-terminated.
inline std::string encode_request(const Request& r) {
    char mask[8];
    std::snprintf(mask, sizeof mask, "%o", r.umask & 0777);
    std::string body;
    auto add = [&](std::string_view s) { body.append(s).push_back('\0'); };
    add(kMagic);
    add(r.identity);
    add(mask);
    add(std::to_string(r.argv.size()));
    for (const auto& a : r.argv) add(a);
    add(std::to_string(r.env.size()));
    for (const auto& e : r.env) add(e);
    return body;
}

// Reads a body written by encode_request into `out`: "" on success, else why it is malformed. Every
// count is bounded by the fields actually present before it is used.
inline std::string parse_request(std::string_view body, Request& out) {
    if (body.empty() || body.back() != '\0') return "the request is not a list of NUL-terminated strings";
    std::vector<std::string_view> f;
    for (std::size_t at = 0; at < body.size();) {
        const std::size_t end = body.find('\0', at);  // found: the body ends with NUL
        f.push_back(body.substr(at, end - at));
        at = end + 1;
    }
    // magic, identity, umask, argc, argv[argc], envc, env[envc]
    if (f.size() < 5 || f[0] != kMagic) return "not a " + std::string(kMagic) + " request";
    Request r;
    r.identity = std::string(f[1]);
    if (!parse_umask(f[2], r.umask)) return "a malformed umask (expected octal digits, at most 777)";
    std::size_t argc = 0, envc = 0;
    if (!parse_count(f[3], f.size() - 5, argc) || argc < 2) return "a malformed argument count";
    const std::size_t env_at = 5 + argc;  // argc <= f.size() - 5: no wrap, envc's field exists
    if (!parse_count(f[4 + argc], f.size() - env_at, envc) || env_at + envc != f.size()) return "a malformed environment count";
    r.argv.assign(f.begin() + 4, f.begin() + static_cast<std::ptrdiff_t>(4 + argc));
    for (std::size_t i = env_at; i < f.size(); ++i) {
        const std::size_t eq = f[i].find('=');
        if (eq == 0 || eq == std::string_view::npos) return "environment entry " + std::to_string(i - env_at) + " is not NAME=value";
        r.env.emplace_back(f[i]);
    }
    out = std::move(r);
    return {};
}

// ---- the socket ----

inline int ms_until(Clock::time_point deadline) {
    const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
    return ms <= 0 ? 0 : ms > INT_MAX ? INT_MAX : static_cast<int>(ms);
}

// Waits until fd is readable, at most until `deadline`.
inline bool wait_readable_until(int fd, Clock::time_point deadline) {
    for (;;) {
        struct pollfd p {fd, POLLIN, 0};
        const int r = ::poll(&p, 1, ms_until(deadline));
        if (r < 0 && errno == EINTR) continue;
        return r > 0;
    }
}

inline bool write_all(int fd, const void* data, std::size_t n) {
    const char* p = static_cast<const char*>(data);
    while (n > 0) {
        ssize_t w = ::send(fd, p, n, MSG_NOSIGNAL);
        if (w < 0 && errno == EINTR) continue;
        if (w <= 0) return false;
        p += w;
        n -= static_cast<std::size_t>(w);
    }
    return true;
}

inline bool read_all(int fd, void* data, std::size_t n) {
    char* p = static_cast<char*>(data);
    while (n > 0) {
        ssize_t r = ::recv(fd, p, n, 0);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) return false;
        p += r;
        n -= static_cast<std::size_t>(r);
    }
    return true;
}

inline bool write_i32(int fd, char tag, int32_t v) {
    unsigned char b[5] = {static_cast<unsigned char>(tag)};
    for (int i = 0; i < 4; ++i) b[1 + i] = static_cast<unsigned char>((static_cast<uint32_t>(v) >> (8 * i)) & 0xff);
    return write_all(fd, b, sizeof b);
}

inline bool read_i32(int fd, int32_t& v) {
    unsigned char b[4];
    if (!read_all(fd, b, 4)) return false;
    uint32_t u = 0;
    for (int i = 0; i < 4; ++i) u |= static_cast<uint32_t>(b[i]) << (8 * i);
    v = static_cast<int32_t>(u);
    return true;
}

// One recvmsg/sendmsg of up to n bytes with room for the request's descriptors (SCM_RIGHTS).
struct MessageWithFds {
    struct iovec iov {};
    alignas(struct cmsghdr) char control[CMSG_SPACE(kRequestFds * sizeof(int))] = {};
    struct msghdr msg {};
    MessageWithFds(void* data, std::size_t n) {
        iov = {data, n};
        msg.msg_iov = &iov;
        msg.msg_iovlen = 1;
        msg.msg_control = control;
        msg.msg_controllen = sizeof control;
    }
    MessageWithFds(const MessageWithFds&) = delete;
    MessageWithFds& operator=(const MessageWithFds&) = delete;
};

// The request, with the descriptors attached to its first byte.
inline bool send_request(int sock, const Request& request, const int fds[kRequestFds]) {
    const std::string body = encode_request(request);
    if (body.size() > kMaxRequestBytes) return false;
    const uint32_t n = static_cast<uint32_t>(body.size());
    unsigned char len[4];
    for (int i = 0; i < 4; ++i) len[i] = static_cast<unsigned char>((n >> (8 * i)) & 0xff);
    MessageWithFds m(len, sizeof len);
    struct cmsghdr* cm = CMSG_FIRSTHDR(&m.msg);
    cm->cmsg_level = SOL_SOCKET;
    cm->cmsg_type = SCM_RIGHTS;
    cm->cmsg_len = CMSG_LEN(kRequestFds * sizeof(int));
    std::memcpy(CMSG_DATA(cm), fds, kRequestFds * sizeof(int));
    ssize_t w;
    do w = ::sendmsg(sock, &m.msg, MSG_NOSIGNAL);
    while (w < 0 && errno == EINTR);
    return w == static_cast<ssize_t>(sizeof len) && write_all(sock, body.data(), body.size());
}

// Reads a request's body by `deadline` (one deadline for the whole request: a client sending a
// byte at a time cannot hold the server). On success `fds` holds the client's stdin, stdout,
// stderr and working folder (owned by the caller); on failure none is open and `error` says why.
inline bool recv_request(int sock, std::string& body, int fds[kRequestFds], Clock::time_point deadline, std::string& error) {
    for (int i = 0; i < kRequestFds; ++i) fds[i] = -1;
    int got = 0;
    bool truncated = false;
    auto fail = [&](const std::string& why) {
        for (int i = 0; i < kRequestFds; ++i)
            if (fds[i] >= 0) ::close(fds[i]), fds[i] = -1;
        error = why;
        return false;
    };
    // Reads exactly n bytes, without blocking past the deadline; descriptors may come with any read.
    auto receive = [&](unsigned char* p, std::size_t n) -> std::string {
        while (n > 0) {
            MessageWithFds m(p, n);
            const ssize_t r = ::recvmsg(sock, &m.msg, MSG_DONTWAIT | MSG_CMSG_CLOEXEC);
            if (m.msg.msg_flags & MSG_CTRUNC) truncated = true;
            if (r >= 0 && m.msg.msg_controllen > 0)
                for (struct cmsghdr* cm = CMSG_FIRSTHDR(&m.msg); cm; cm = CMSG_NXTHDR(&m.msg, cm)) {
                    if (cm->cmsg_level != SOL_SOCKET || cm->cmsg_type != SCM_RIGHTS) continue;
                    const std::size_t count = (cm->cmsg_len - CMSG_LEN(0)) / sizeof(int);
                    for (std::size_t i = 0; i < count; ++i) {
                        int fd;
                        std::memcpy(&fd, CMSG_DATA(cm) + i * sizeof(int), sizeof fd);
                        if (got < kRequestFds) fds[got++] = fd;
                        else ::close(fd), truncated = true;
                    }
                }
            if (r > 0) {
                p += r;
                n -= static_cast<std::size_t>(r);
            } else if (r == 0) {
                return "the client hung up before its request was complete";
            } else if (errno == EAGAIN || errno == EWOULDBLOCK) {
                if (!wait_readable_until(sock, deadline)) return "the request was not complete within the deadline";
            } else if (errno != EINTR) {
                return std::string("cannot read the request: ") + std::strerror(errno);
            }
        }
        return {};
    };
    unsigned char len[4];
    if (auto why = receive(len, sizeof len); !why.empty()) return fail(why);
    if (got != kRequestFds || truncated) return fail("the request did not carry stdin, stdout, stderr and the working folder");
    uint32_t n = 0;
    for (int i = 0; i < 4; ++i) n |= static_cast<uint32_t>(len[i]) << (8 * i);
    if (n > kMaxRequestBytes) return fail("a request of " + std::to_string(n) + " bytes (at most " + std::to_string(kMaxRequestBytes) + ")");
    body.assign(n, '\0');
    if (auto why = receive(reinterpret_cast<unsigned char*>(body.data()), n); !why.empty()) return fail(why);
    if (truncated) return fail("the request carried more descriptors than stdin, stdout, stderr and the working folder");
    return true;
}

}  // namespace vmdm::serve_protocol
