// Writing a file so that a crash, a full disk or a concurrent writer never leaves a half-written
// target: the one helper every writer of the project uses (npz, BVH, checkpoints, evaluators).
#pragma once
#include <cstddef>
#include <functional>
#include <string>

namespace vmdm {

// A temporary file beside `path` (same file system, so the rename is atomic), named
// PATH.tmp-<pid>-<n> and created exclusively, so two writers never share it. commit() fsyncs it,
// renames it over `path` and fsyncs the folder; if commit() is never reached the destructor
// removes it and `path` is untouched. Errors throw std::runtime_error "cannot write PATH: ...".
class AtomicFile {
public:
    explicit AtomicFile(std::string path);
    ~AtomicFile();
    AtomicFile(const AtomicFile&) = delete;
    AtomicFile& operator=(const AtomicFile&) = delete;

    void write(const char* data, std::size_t n);  // appends through the open descriptor
    // For writers that open files by name (LibTorch archives): write here, then commit().
    const std::string& temp_path() const { return tmp_; }
    void commit();

private:
    [[noreturn]] void fail(const std::string& what) const;
    std::string path_, tmp_;
    int fd_ = -1;
    bool committed_ = false;
};

// `fill(temp_path)` writes the content by name; then it is committed as above.
void write_file_atomically(const std::string& path, const std::function<void(const std::string& temp_path)>& fill);

}  // namespace vmdm
