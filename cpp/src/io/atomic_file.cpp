#include "vmdm/io/atomic_file.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <atomic>
#include <exception>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <stdexcept>

namespace vmdm {

AtomicFile::AtomicFile(std::string path) : path_(std::move(path)) {
    static std::atomic<unsigned> counter{0};
    tmp_ = path_ + ".tmp-" + std::to_string(::getpid()) + "-" + std::to_string(counter++);
    fd_ = ::open(tmp_.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
    if (fd_ < 0) fail("cannot create a temporary file beside it");
}

AtomicFile::~AtomicFile() {
    if (fd_ >= 0) ::close(fd_);
    if (!committed_) ::unlink(tmp_.c_str());
}

void AtomicFile::write(const char* data, std::size_t n) {
    while (n > 0) {
        const ssize_t w = ::write(fd_, data, n);
        if (w < 0 && errno == EINTR) continue;
        if (w <= 0) fail("write failed");
        data += w;
        n -= static_cast<std::size_t>(w);
    }
}

void AtomicFile::write_at(unsigned long long offset, const char* data, std::size_t n) {
    while (n > 0) {
        const ssize_t w = ::pwrite(fd_, data, n, static_cast<off_t>(offset));
        if (w < 0 && errno == EINTR) continue;
        if (w <= 0) fail("write failed");
        data += w;
        offset += static_cast<unsigned long long>(w);
        n -= static_cast<std::size_t>(w);
    }
}

void AtomicFile::commit() {
    if (::fsync(fd_) != 0) fail("fsync failed");
    const int fd = fd_;
    fd_ = -1;
    if (::close(fd) != 0) fail("close failed");
    if (::rename(tmp_.c_str(), path_.c_str()) != 0) fail("cannot rename the temporary file over it");
    committed_ = true;
    // The rename itself reaches the disk with the folder's metadata.
    auto dir = std::filesystem::path(path_).parent_path();
    const int dfd = ::open(dir.empty() ? "." : dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dfd >= 0) {
        ::fsync(dfd);
        ::close(dfd);
    }
}

void AtomicFile::fail(const std::string& what) const {
    throw std::runtime_error("cannot write " + path_ + ": " + what + " (" + std::strerror(errno) + ")");
}

namespace {

// Whether the file system holding `path` is (nearly) full: after a failed write the temporary file
// still holds what fit, so a full disk shows as almost no free space.
bool file_system_full(const std::string& path) {
    struct statvfs st {};
    if (::statvfs(path.c_str(), &st) != 0) return false;
    return static_cast<unsigned long long>(st.f_bavail) * st.f_frsize < (64u << 10);
}

std::string first_line(const char* what) {
    std::string s(what ? what : "");
    s = s.substr(0, s.find('\n'));
    return s.size() > 300 ? s.substr(0, 300) + "..." : s;
}

}  // namespace

void write_file_atomically(const std::string& path, const std::function<void(const std::string&)>& fill) {
    AtomicFile file(path);
    try {
        errno = 0;
        fill(file.temp_path());
    } catch (const std::exception& e) {
        // Writers that open the file by name (LibTorch) report the temporary name and often not the
        // cause: say which file could not be written, and when the disk is full, say so. The
        // destructor removes the temporary file; `path` is untouched.
        const int err = errno;
        const bool full = err == ENOSPC || file_system_full(file.temp_path());
        throw std::runtime_error("cannot write " + path + ": " +
                                 (full ? std::string(std::strerror(ENOSPC)) + " (the previous file, if any, is unchanged; "
                                       : std::string("(")) +
                                 first_line(e.what()) + ")");
    }
    file.commit();
}

void write_stream_atomically(const std::string& path, const std::function<void(const ByteSink&)>& fill) {
    AtomicFile file(path);
    std::exception_ptr failure;
    const ByteSink sink = [&](const void* data, std::size_t n) -> std::size_t {
        if (!failure) {
            try {
                file.write(static_cast<const char*>(data), n);
            } catch (...) {
                failure = std::current_exception();
            }
        }
        return n;
    };
    fill(sink);
    if (failure) std::rethrow_exception(failure);
    file.commit();
}

int remove_stale_temp_files(const std::string& path) {
    namespace fs = std::filesystem;
    const fs::path target(path);
    const fs::path dir = target.parent_path().empty() ? fs::path(".") : target.parent_path();
    const std::string prefix = target.filename().string() + ".tmp-";
    std::error_code ec;
    int removed = 0;
    for (const auto& entry : fs::directory_iterator(dir, ec)) {
        const std::string name = entry.path().filename().string();
        if (name.compare(0, prefix.size(), prefix) != 0) continue;
        const std::string rest = name.substr(prefix.size());  // <pid>-<n>
        const auto dash = rest.find('-');
        if (dash == std::string::npos || dash == 0) continue;
        pid_t pid = 0;
        try {
            pid = static_cast<pid_t>(std::stol(rest.substr(0, dash)));
        } catch (...) {
            continue;
        }
        // kill(pid, 0) fails with ESRCH only when no such process exists: that writer is gone.
        if (pid > 0 && ::kill(pid, 0) != 0 && errno == ESRCH && fs::remove(entry.path(), ec)) ++removed;
    }
    return removed;
}

}  // namespace vmdm
