// Errors raised by the motion-file readers (BVH, ASF/AMC).
#pragma once
#include <stdexcept>
#include <string>

namespace vmdm {

// A motion file that cannot be read as written. The message always has the form
//   "<file>:<line>: <what was expected>, got <what was found>"
// (line 0 when the problem is not tied to one line, e.g. a missing file), so a user can open the
// file at the right place. file() and line() give the parts for callers that want them.
class MotionFileError : public std::runtime_error {
public:
    MotionFileError(const std::string& file, int line, const std::string& what)
        : std::runtime_error(file + ":" + std::to_string(line) + ": " + what), file_(file), line_(line) {}
    const std::string& file() const { return file_; }
    int line() const { return line_; }

private:
    std::string file_;
    int line_;
};

}  // namespace vmdm
