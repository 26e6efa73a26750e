// A private temporary folder for files no other user may predict, replace or read: created by
// mkdtemp in $TMPDIR (else /tmp), so its name is random, it did not exist before and its mode is
// 0700. A predictable name in the shared /tmp (vmdm-something-<pid>) can be taken first, or be a
// symlink another user planted, by the time the writer opens it. Removed with everything in it when
// the holder dies.
#pragma once
#include <string>

namespace vmdm {

class TempFolder {
public:
    // "<temp dir>/<prefix>-XXXXXX"; throws std::runtime_error naming the template when it cannot.
    explicit TempFolder(const std::string& prefix);
    ~TempFolder();
    TempFolder(const TempFolder&) = delete;
    TempFolder& operator=(const TempFolder&) = delete;

    const std::string& path() const { return path_; }
    std::string file(const std::string& name) const { return path_ + "/" + name; }

private:
    std::string path_;
};

}  // namespace vmdm
