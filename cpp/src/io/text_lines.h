// Small text helpers shared by the motion-file readers (private to cpp/src/io).
#pragma once
#include <cctype>
#include <charconv>
#include <cmath>
#include <fstream>
#include <sstream>
#include <string>
#include <string_view>
#include <vector>

#include "vmdm/io/errors.h"

namespace vmdm::io_detail {

// Files larger than this are refused rather than read into memory (the largest motion files of
// the supported datasets are a few tens of MB).
inline constexpr std::streamoff kMaxFileBytes = std::streamoff(1) << 30;

// Size limits shared by the BVH and ASF/AMC readers, so that a short file cannot make a reader
// allocate gigabytes. A reader produces one pose per joint and frame (a 3x3 rotation and maybe an
// offset, ~100 bytes); it accepts at most kJointFramesPerByte of them per byte of input, plus
// kJointFramesAllowance (a 100-byte file gets at most ~65,900 joint-frames, ~7 MB). A dense real
// file needs several bytes per joint-frame (a 3-channel joint with "0 0 0 " is 6), so the limit
// only stops files made mostly of joints without values and frames without data.
inline constexpr long long kJointFramesPerByte = 4;
inline constexpr long long kJointFramesAllowance = 1 << 16;
inline long long joint_frame_budget(size_t input_bytes) {
    return kJointFramesAllowance + kJointFramesPerByte * static_cast<long long>(input_bytes);
}
// Joints per skeleton and depth of a hierarchy (skeletons of real capture data have at most a few
// hundred joints and are a few dozen deep; the limits keep recursive consumers safe).
inline constexpr int kMaxJoints = 10000;
inline constexpr int kMaxHierarchyDepth = 1000;

inline std::string read_text_file(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    if (!in) throw MotionFileError(path, 0, "cannot open the file for reading");
    in.seekg(0, std::ios::end);
    const std::streamoff size = in.tellg();
    if (size < 0) throw MotionFileError(path, 0, "cannot read the file");
    if (size > kMaxFileBytes) throw MotionFileError(path, 0, "file is larger than 1 GiB; refusing to read it");
    in.seekg(0, std::ios::beg);
    std::string text(static_cast<size_t>(size), '\0');
    in.read(text.data(), size);
    if (!in) throw MotionFileError(path, 0, "cannot read the file");
    return text;
}

// Iterates over the lines of a text, accepting LF, CRLF and lone CR line ends; numbers are 1-based.
class LineReader {
public:
    explicit LineReader(std::string_view text) : text_(text) {}
    // Next line without its line end; false at the end of the text.
    bool next(std::string_view& line) {
        if (pos_ >= text_.size()) return false;
        size_t end = pos_;
        while (end < text_.size() && text_[end] != '\n' && text_[end] != '\r') ++end;
        line = text_.substr(pos_, end - pos_);
        if (end < text_.size() && text_[end] == '\r' && end + 1 < text_.size() && text_[end + 1] == '\n') ++end;
        pos_ = end + 1;
        ++line_number_;
        return true;
    }
    int line_number() const { return line_number_; }  // of the line last returned

private:
    std::string_view text_;
    size_t pos_ = 0;
    int line_number_ = 0;
};

inline bool is_space(char c) { return c == ' ' || c == '\t' || c == '\f' || c == '\v' || c == '\r' || c == '\n'; }

inline std::vector<std::string_view> split_tokens(std::string_view line) {
    std::vector<std::string_view> tokens;
    size_t i = 0;
    while (i < line.size()) {
        while (i < line.size() && is_space(line[i])) ++i;
        size_t j = i;
        while (j < line.size() && !is_space(line[j])) ++j;
        if (j > i) tokens.push_back(line.substr(i, j - i));
        i = j;
    }
    return tokens;
}

// Parses the whole token as a number (an optional leading '+' is accepted). NaN and inf parse
// (so that callers can say "not finite" rather than "not a number").
inline bool parse_double(std::string_view tok, double& out) {
    if (!tok.empty() && tok[0] == '+') tok.remove_prefix(1);
    if (tok.empty()) return false;
    auto [ptr, ec] = std::from_chars(tok.data(), tok.data() + tok.size(), out);
    return ec == std::errc() && ptr == tok.data() + tok.size();
}

inline bool parse_integer(std::string_view tok, long long& out) {
    if (!tok.empty() && tok[0] == '+') tok.remove_prefix(1);
    if (tok.empty()) return false;
    auto [ptr, ec] = std::from_chars(tok.data(), tok.data() + tok.size(), out);
    return ec == std::errc() && ptr == tok.data() + tok.size();
}

inline std::string lower(std::string_view s) {
    std::string out(s);
    for (auto& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    return out;
}

// A token or line quoted for an error message, shortened so that a binary file or a very long
// line does not flood the message.
inline std::string show(std::string_view s) {
    constexpr size_t kMax = 60;
    std::string out = "'";
    for (size_t i = 0; i < s.size() && i < kMax; ++i) {
        const unsigned char c = static_cast<unsigned char>(s[i]);
        out += (c >= 32 && c < 127) ? static_cast<char>(c) : '?';
    }
    if (s.size() > kMax) out += "...";
    return out + "'";
}

inline std::string describe_line(std::string_view line) {
    const auto tokens = split_tokens(line);
    return tokens.empty() ? std::string("an empty line") : show(line.substr(tokens.front().data() - line.data()));
}

inline std::string fmt_number(double v) {
    std::ostringstream s;
    s.precision(10);
    s << v;
    return s.str();
}

}  // namespace vmdm::io_detail
