// The resident sampler's wire format: `vmdm serve` (cpp/cli/serve.cpp) and the `vmdm` launcher
// (cpp/cli/launcher/launcher.cpp) talk over a Unix stream socket. No LibTorch here: the launcher
// must start in milliseconds.
//
//   server -> client  'A' ready, or 'B' busy with another command (the client runs it itself)
//   client -> server  the request: u32 length (little endian), then NUL-terminated strings
//                     kMagic, build identity, working directory, umask (octal), argc, argv..., envc,
//                     env...; the client's stdin, stdout and stderr ride along (SCM_RIGHTS), so the
//                     command writes to the user's terminal or pipes as if run there
//   server -> client  'R' + a reason line (refused: another build of vmdm; the client runs the
//                     command itself), or 'S' (started)
//   server -> client  'X' + the exit status (i32, little endian) once the command has finished and
//                     the server has closed its copies of the client's descriptors
// The client hanging up while the command runs (Ctrl-C) cancels it at the next sampler step.
#pragma once
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <climits>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

namespace vmdm::serve_protocol {

inline constexpr char kMagic[] = "vmdm-serve-1";
inline constexpr std::size_t kMaxRequestBytes = 4u << 20;  // argv + environment; more is not a request
inline constexpr char kReady = 'A', kBusy = 'B', kRefused = 'R', kStarted = 'S', kExited = 'X';

// Where the server listens: $VMDM_SERVER if set ("off" turns the server off for this client),
// else $XDG_RUNTIME_DIR/vmdm-server.sock, else /tmp/vmdm-<uid>/server.sock.
inline std::string socket_path() {
    if (const char* s = std::getenv("VMDM_SERVER"); s && *s) return std::strcmp(s, "off") == 0 ? std::string() : std::string(s);
    if (const char* x = std::getenv("XDG_RUNTIME_DIR"); x && *x) return std::string(x) + "/vmdm-server.sock";
    return "/tmp/vmdm-" + std::to_string(::getuid()) + "/server.sock";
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

// The request's 4-byte length as one message with room for three descriptors (SCM_RIGHTS).
struct LengthWithFds {
    unsigned char len[4] = {};
    struct iovec iov {len, sizeof len};
    alignas(struct cmsghdr) char control[CMSG_SPACE(3 * sizeof(int))] = {};
    struct msghdr msg {};
    LengthWithFds() {
        msg.msg_iov = &iov;
        msg.msg_iovlen = 1;
        msg.msg_control = control;
        msg.msg_controllen = sizeof control;
    }
    LengthWithFds(const LengthWithFds&) = delete;
    LengthWithFds& operator=(const LengthWithFds&) = delete;
};

// The request's strings, with three descriptors attached to its first byte.
inline bool send_request(int sock, const std::vector<std::string>& fields, const int fds[3]) {
    std::string body;
    for (const auto& f : fields) body.append(f).push_back('\0');
    if (body.size() > kMaxRequestBytes) return false;
    const uint32_t n = static_cast<uint32_t>(body.size());
    LengthWithFds m;
    for (int i = 0; i < 4; ++i) m.len[i] = static_cast<unsigned char>((n >> (8 * i)) & 0xff);
    struct msghdr& msg = m.msg;
    struct cmsghdr* cm = CMSG_FIRSTHDR(&msg);
    cm->cmsg_level = SOL_SOCKET;
    cm->cmsg_type = SCM_RIGHTS;
    cm->cmsg_len = CMSG_LEN(3 * sizeof(int));
    std::memcpy(CMSG_DATA(cm), fds, 3 * sizeof(int));
    ssize_t w;
    do w = ::sendmsg(sock, &msg, MSG_NOSIGNAL);
    while (w < 0 && errno == EINTR);
    return w == static_cast<ssize_t>(sizeof m.len) && write_all(sock, body.data(), body.size());
}

// Reads a request; on success `fds` holds the client's stdin, stdout and stderr (owned by the caller).
inline bool recv_request(int sock, std::vector<std::string>& fields, int fds[3], std::string& error) {
    fds[0] = fds[1] = fds[2] = -1;
    LengthWithFds m;
    struct msghdr& msg = m.msg;
    const unsigned char* len = m.len;
    ssize_t r;
    do r = ::recvmsg(sock, &msg, MSG_WAITALL | MSG_CMSG_CLOEXEC);
    while (r < 0 && errno == EINTR);
    int got = 0;
    for (struct cmsghdr* cm = CMSG_FIRSTHDR(&msg); cm; cm = CMSG_NXTHDR(&msg, cm)) {
        if (cm->cmsg_level != SOL_SOCKET || cm->cmsg_type != SCM_RIGHTS) continue;
        const int n = static_cast<int>((cm->cmsg_len - CMSG_LEN(0)) / sizeof(int));
        for (int i = 0; i < n; ++i) {
            int fd;
            std::memcpy(&fd, CMSG_DATA(cm) + i * sizeof(int), sizeof fd);
            if (got < 3) fds[got++] = fd;
            else ::close(fd);
        }
    }
    auto fail = [&](const std::string& why) {
        for (int i = 0; i < 3; ++i)
            if (fds[i] >= 0) ::close(fds[i]), fds[i] = -1;
        error = why;
        return false;
    };
    if (r != static_cast<ssize_t>(sizeof m.len)) return fail("the client sent no request");
    if (got != 3 || (msg.msg_flags & MSG_CTRUNC)) return fail("the request did not carry stdin, stdout and stderr");
    uint32_t n = 0;
    for (int i = 0; i < 4; ++i) n |= static_cast<uint32_t>(len[i]) << (8 * i);
    if (n > kMaxRequestBytes) return fail("a request of " + std::to_string(n) + " bytes (at most " + std::to_string(kMaxRequestBytes) + ")");
    std::string body(n, '\0');
    if (!read_all(sock, body.data(), n)) return fail("the request ended early");
    if (n == 0 || body.back() != '\0') return fail("the request is not a list of strings");
    fields.clear();
    for (std::size_t at = 0; at < body.size();) {
        const std::size_t end = body.find('\0', at);
        fields.emplace_back(body, at, end - at);
        at = end + 1;
    }
    return true;
}

}  // namespace vmdm::serve_protocol
