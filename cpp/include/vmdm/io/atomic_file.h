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
    // Writes at `offset` (for writers that go back to fill in a header: libzip's .npz writer).
    void write_at(unsigned long long offset, const char* data, std::size_t n);
    // For writers that open files by name (LibTorch archives): write here, then commit().
    const std::string& temp_path() const { return tmp_; }
    void commit();

private:
    [[noreturn]] void fail(const std::string& what) const;
    std::string path_, tmp_;
    int fd_ = -1;
    bool committed_ = false;
};

// `fill(temp_path)` writes the content by name; then it is committed as above. An exception from
// `fill` becomes "cannot write PATH: ..." (saying "No space left on device" when the disk is full).
void write_file_atomically(const std::string& path, const std::function<void(const std::string& temp_path)>& fill);

// `fill(sink)` streams the content through sink(data, n) (the form LibTorch's
// OutputArchive::save_to(std::function<size_t(const void*, size_t)>) takes); then it is committed
// as above. The sink always returns n: a failed write (a full disk) is remembered, the rest is
// dropped, and the error ("cannot write PATH: write failed (No space left on device)") is thrown
// once fill returns. LibTorch must never see a failing write: its writer's destructor then
// throws a second time and the process aborts (std::terminate) instead of reporting.
using ByteSink = std::function<std::size_t(const void* data, std::size_t n)>;
void write_stream_atomically(const std::string& path, const std::function<void(const ByteSink& sink)>& fill);

// Removes temporary files PATH.tmp-<pid>-<n> left by writers that were killed (their pid is no
// longer running), so a SIGKILL during a write leaves nothing behind once the next run starts.
// Returns how many were removed.
int remove_stale_temp_files(const std::string& path);

}  // namespace vmdm
