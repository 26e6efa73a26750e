// .npy / .npz reading and writing (see npz.h for the format notes).
#include "vmdm/io/npz.h"

#include "vmdm/io/atomic_file.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <functional>
#include <fstream>
#include <limits>
#include <memory>
#include <sstream>

namespace vmdm {

// ---------------------------------------------------------------------------------------------
// dtypes
// ---------------------------------------------------------------------------------------------

size_t dtype_itemsize(DType t) {
    switch (t) {
        case DType::Bool: case DType::UInt8: case DType::Int8: return 1;
        case DType::Int16: case DType::UInt16: return 2;
        case DType::Int32: case DType::UInt32: case DType::Float32: return 4;
        case DType::Int64: case DType::UInt64: case DType::Float64: return 8;
        case DType::Unicode: return 0;
    }
    return 0;
}

std::string dtype_name(DType t) {
    switch (t) {
        case DType::Bool: return "bool";
        case DType::UInt8: return "uint8";
        case DType::Int8: return "int8";
        case DType::Int16: return "int16";
        case DType::Int32: return "int32";
        case DType::Int64: return "int64";
        case DType::UInt16: return "uint16";
        case DType::UInt32: return "uint32";
        case DType::UInt64: return "uint64";
        case DType::Float32: return "float32";
        case DType::Float64: return "float64";
        case DType::Unicode: return "str";
    }
    return "?";
}

std::string numeric_descr(DType t) {
    switch (t) {
        case DType::Bool: return "|b1";
        case DType::UInt8: return "|u1";
        case DType::Int8: return "|i1";
        case DType::Int16: return "<i2";
        case DType::Int32: return "<i4";
        case DType::Int64: return "<i8";
        case DType::UInt16: return "<u2";
        case DType::UInt32: return "<u4";
        case DType::UInt64: return "<u8";
        case DType::Float32: return "<f4";
        case DType::Float64: return "<f8";
        case DType::Unicode: break;
    }
    throw std::logic_error("numeric_descr: not numeric");
}

namespace {

bool mul_overflows(int64_t a, int64_t b, int64_t* out) { return __builtin_mul_overflow(a, b, out); }

template <class T> T load_le(const uint8_t* p) {
    T v;
    std::memcpy(&v, p, sizeof(T));
    return v;
}

// --- UTF-8 <-> code points (numpy's '<U' stores UTF-32LE) ---

std::u32string utf8_to_utf32(const std::string& s) {
    std::u32string out;
    size_t i = 0;
    auto bad = [&](const char* why) {
        throw std::invalid_argument(std::string("string is not valid UTF-8 (") + why + ") at byte " + std::to_string(i) +
                                    ": '" + s + "'");
    };
    while (i < s.size()) {
        unsigned char c = static_cast<unsigned char>(s[i]);
        char32_t cp;
        int extra;
        if (c < 0x80) { cp = c; extra = 0; }
        else if ((c >> 5) == 0x6) { cp = c & 0x1F; extra = 1; }
        else if ((c >> 4) == 0xE) { cp = c & 0x0F; extra = 2; }
        else if ((c >> 3) == 0x1E) { cp = c & 0x07; extra = 3; }
        else bad("bad lead byte");
        if (extra > 0 && i + extra >= s.size()) bad("truncated sequence");
        for (int k = 1; k <= extra; ++k) {
            unsigned char cc = static_cast<unsigned char>(s[i + k]);
            if ((cc >> 6) != 0x2) bad("bad continuation byte");
            cp = (cp << 6) | (cc & 0x3F);
        }
        static const char32_t kMin[] = {0, 0x80, 0x800, 0x10000};
        if (cp < kMin[extra] || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) bad("invalid code point");
        out.push_back(cp);
        i += 1 + extra;
    }
    return out;
}

void append_utf8(std::string& out, char32_t cp) {
    if (cp < 0x80) out.push_back(static_cast<char>(cp));
    else if (cp < 0x800) {
        out.push_back(static_cast<char>(0xC0 | (cp >> 6)));
        out.push_back(static_cast<char>(0x80 | (cp & 0x3F)));
    } else if (cp < 0x10000) {
        out.push_back(static_cast<char>(0xE0 | (cp >> 12)));
        out.push_back(static_cast<char>(0x80 | ((cp >> 6) & 0x3F)));
        out.push_back(static_cast<char>(0x80 | (cp & 0x3F)));
    } else {
        out.push_back(static_cast<char>(0xF0 | (cp >> 18)));
        out.push_back(static_cast<char>(0x80 | ((cp >> 12) & 0x3F)));
        out.push_back(static_cast<char>(0x80 | ((cp >> 6) & 0x3F)));
        out.push_back(static_cast<char>(0x80 | (cp & 0x3F)));
    }
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// NpyArray
// ---------------------------------------------------------------------------------------------

int64_t NpyArray::size() const {
    int64_t n = 1;
    for (auto d : shape) n *= d;
    return n;
}

std::string NpyArray::shape_string() const {
    std::string s = "(";
    for (size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
    if (shape.size() == 1) s += ",";
    return s + ")";
}

NpyArray NpyArray::empty(DType dtype, std::vector<int64_t> shape) {
    NpyArray a;
    a.dtype = dtype;
    a.shape = std::move(shape);
    int64_t n = 1;
    for (auto d : a.shape) {
        if (d < 0) throw std::invalid_argument("NpyArray: negative dimension in shape " + a.shape_string());
        if (mul_overflows(n, d, &n)) throw std::invalid_argument("NpyArray: shape " + a.shape_string() + " is too large");
    }
    if (dtype == DType::Unicode) a.strings.assign(static_cast<size_t>(n), std::string());
    else a.bytes.assign(static_cast<size_t>(n) * dtype_itemsize(dtype), 0);
    return a;
}

NpyArray NpyArray::from_strings(std::vector<int64_t> shape, std::vector<std::string> values) {
    NpyArray a = empty(DType::Unicode, std::move(shape));
    a.check_count(values.size());
    for (const auto& v : values) utf8_to_utf32(v);  // validate now, not at write time
    a.strings = std::move(values);
    return a;
}

NpyArray NpyArray::scalar(double value, DType dtype) {
    NpyArray a = empty(dtype, {});
    a.set_number(0, value);
    return a;
}

NpyArray NpyArray::scalar_string(const std::string& value) { return from_strings({}, {value}); }

void NpyArray::check_type(DType t) const {
    if (t != dtype)
        throw std::invalid_argument("npy array: expected dtype " + dtype_name(t) + ", got " + dtype_name(dtype));
}

void NpyArray::check_count(size_t n) const {
    if (static_cast<int64_t>(n) != size())
        throw std::invalid_argument("npy array: shape " + shape_string() + " needs " + std::to_string(size()) +
                                    " values, got " + std::to_string(n));
}

double NpyArray::number(int64_t i) const {
    const uint8_t* p = bytes.data() + static_cast<size_t>(i) * dtype_itemsize(dtype);
    switch (dtype) {
        case DType::Bool: return *p ? 1.0 : 0.0;
        case DType::UInt8: return *p;
        case DType::Int8: return static_cast<int8_t>(*p);
        case DType::Int16: return load_le<int16_t>(p);
        case DType::Int32: return load_le<int32_t>(p);
        case DType::Int64: return static_cast<double>(load_le<int64_t>(p));
        case DType::UInt16: return load_le<uint16_t>(p);
        case DType::UInt32: return load_le<uint32_t>(p);
        case DType::UInt64: return static_cast<double>(load_le<uint64_t>(p));
        case DType::Float32: return load_le<float>(p);
        case DType::Float64: return load_le<double>(p);
        case DType::Unicode: break;
    }
    throw std::invalid_argument("npy array: a string array has no numbers");
}

void NpyArray::set_number(int64_t i, double v) {
    uint8_t* p = bytes.data() + static_cast<size_t>(i) * dtype_itemsize(dtype);
    auto store = [&](auto x) { std::memcpy(p, &x, sizeof(x)); };
    switch (dtype) {
        case DType::Bool: *p = v != 0.0; return;
        case DType::UInt8: store(static_cast<uint8_t>(v)); return;
        case DType::Int8: store(static_cast<int8_t>(v)); return;
        case DType::Int16: store(static_cast<int16_t>(v)); return;
        case DType::Int32: store(static_cast<int32_t>(v)); return;
        case DType::Int64: store(static_cast<int64_t>(v)); return;
        case DType::UInt16: store(static_cast<uint16_t>(v)); return;
        case DType::UInt32: store(static_cast<uint32_t>(v)); return;
        case DType::UInt64: store(static_cast<uint64_t>(v)); return;
        case DType::Float32: store(static_cast<float>(v)); return;
        case DType::Float64: store(v); return;
        case DType::Unicode: break;
    }
    throw std::invalid_argument("npy array: cannot store a number in a string array");
}

std::vector<double> NpyArray::to_doubles() const {
    if (dtype == DType::Unicode) throw std::invalid_argument("npy array: expected numbers, got strings");
    std::vector<double> out(static_cast<size_t>(size()));
    if (dtype == DType::Float64) {
        if (!out.empty()) std::memcpy(out.data(), bytes.data(), bytes.size());
        return out;
    }
    for (int64_t i = 0; i < size(); ++i) out[i] = number(i);
    return out;
}

std::vector<int64_t> NpyArray::to_int64s() const {
    if (dtype == DType::Unicode || dtype == DType::Float32 || dtype == DType::Float64)
        throw std::invalid_argument("npy array: expected integers, got " + dtype_name(dtype));
    std::vector<int64_t> out(static_cast<size_t>(size()));
    for (int64_t i = 0; i < size(); ++i) {
        const uint8_t* p = bytes.data() + static_cast<size_t>(i) * dtype_itemsize(dtype);
        // int64/uint64 read directly so large values keep every bit
        if (dtype == DType::Int64) out[i] = load_le<int64_t>(p);
        else if (dtype == DType::UInt64) out[i] = static_cast<int64_t>(load_le<uint64_t>(p));
        else out[i] = static_cast<int64_t>(number(i));
    }
    return out;
}

const std::string& NpyArray::string_value() const {
    if (dtype != DType::Unicode) throw std::invalid_argument("npy array: expected a string, got " + dtype_name(dtype));
    if (strings.size() != 1) throw std::invalid_argument("npy array: expected one string, got shape " + shape_string());
    return strings[0];
}

double NpyArray::scalar_value() const {
    if (size() != 1) throw std::invalid_argument("npy array: expected one number, got shape " + shape_string());
    return number(0);
}

// ---------------------------------------------------------------------------------------------
// NpzFile
// ---------------------------------------------------------------------------------------------

void NpzFile::set(const std::string& name, NpyArray array) {
    if (name.empty()) throw std::invalid_argument("npz: entry names must not be empty");
    if (!arrays_.count(name)) order_.push_back(name);
    arrays_[name] = std::move(array);
    unreadable_.erase(name);
}

bool NpzFile::contains(const std::string& name) const { return arrays_.count(name) > 0; }

const NpyArray& NpzFile::at(const std::string& name) const {
    auto it = arrays_.find(name);
    if (it != arrays_.end()) return it->second;
    auto bad = unreadable_.find(name);
    if (bad != unreadable_.end()) throw NpzError(source_, name, bad->second);
    std::string present;
    for (const auto& n : order_) present += (present.empty() ? "" : ", ") + n;
    throw NpzError(source_, name, "no such entry; the file has: " + (present.empty() ? std::string("(none)") : present));
}

NpyArray& NpzFile::at(const std::string& name) { return const_cast<NpyArray&>(static_cast<const NpzFile&>(*this).at(name)); }

// ---------------------------------------------------------------------------------------------
// .npy encoding
// ---------------------------------------------------------------------------------------------

namespace {

const char kNpyMagic[] = "\x93NUMPY";

std::string header_dict(const std::string& descr, const std::vector<int64_t>& shape) {
    std::string s = "{'descr': '" + descr + "', 'fortran_order': False, 'shape': (";
    for (size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
    if (shape.size() == 1) s += ",";
    return s + "), }";
}

// Serialises the .npy header (magic, version, length, dict padded so the data starts at a
// multiple of 64 bytes, as numpy >= 1.? does for memory-mapping) and returns it.
std::string npy_header(const NpyArray& a, size_t* unicode_width) {
    std::string descr;
    if (a.dtype == DType::Unicode) {
        size_t width = 1;  // numpy's minimum '<U1', even for empty strings
        for (const auto& s : a.strings) width = std::max(width, utf8_to_utf32(s).size());
        *unicode_width = width;
        descr = "<U" + std::to_string(width);
    } else {
        descr = numeric_descr(a.dtype);
    }
    std::string dict = header_dict(descr, a.shape);
    // version 1.0: 2-byte header length; 2.0 when it does not fit
    bool v2 = dict.size() + 1 + 10 > 65535;
    size_t prefix = v2 ? 12 : 10;
    size_t total = prefix + dict.size() + 1;
    size_t padded = (total + 63) / 64 * 64;
    dict.append(padded - total, ' ');
    dict.push_back('\n');
    std::string h(kNpyMagic, 6);
    h.push_back(v2 ? 2 : 1);
    h.push_back(0);
    uint32_t len = static_cast<uint32_t>(dict.size());
    h.push_back(static_cast<char>(len & 0xFF));
    h.push_back(static_cast<char>((len >> 8) & 0xFF));
    if (v2) {
        h.push_back(static_cast<char>((len >> 16) & 0xFF));
        h.push_back(static_cast<char>((len >> 24) & 0xFF));
    }
    return h + dict;
}

}  // namespace

std::string npy_to_bytes(const NpyArray& a) {
    if (a.dtype != DType::Unicode && static_cast<int64_t>(a.bytes.size()) != a.size() * static_cast<int64_t>(dtype_itemsize(a.dtype)))
        throw std::invalid_argument("npy: array of shape " + a.shape_string() + " and dtype " + dtype_name(a.dtype) +
                                    " holds " + std::to_string(a.bytes.size()) + " bytes");
    if (a.dtype == DType::Unicode && static_cast<int64_t>(a.strings.size()) != a.size())
        throw std::invalid_argument("npy: string array of shape " + a.shape_string() + " holds " +
                                    std::to_string(a.strings.size()) + " strings");
    size_t width = 0;
    std::string out = npy_header(a, &width);
    if (a.dtype != DType::Unicode) {
        out.append(reinterpret_cast<const char*>(a.bytes.data()), a.bytes.size());
        return out;
    }
    out.reserve(out.size() + a.strings.size() * width * 4);
    for (const auto& s : a.strings) {
        auto u = utf8_to_utf32(s);
        u.resize(width, U'\0');
        for (char32_t cp : u)
            for (int k = 0; k < 4; ++k) out.push_back(static_cast<char>((cp >> (8 * k)) & 0xFF));
    }
    return out;
}

// ---------------------------------------------------------------------------------------------
// .npy decoding
// ---------------------------------------------------------------------------------------------

namespace {

// Thrown for a valid .npy whose dtype vMDM does not handle; read_npz records it instead of failing.
struct UnsupportedDtype : std::runtime_error {
    using std::runtime_error::runtime_error;
};

struct NpyHeader {
    std::string descr;
    bool fortran = false;
    std::vector<int64_t> shape;
    size_t data_offset = 0;
    // decoded descr
    DType dtype = DType::Float64;
    bool big_endian = false;
    bool byte_strings = false;  // '|S': one byte per character
    size_t itemsize = 0;        // bytes per element on disk
};

// A parser for the Python dict literal in the header: {'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }
class HeaderParser {
public:
    HeaderParser(const std::string& text, const std::string& file, const std::string& entry)
        : s_(text), file_(file), entry_(entry) {}

    NpyHeader parse() {
        NpyHeader h;
        bool have_descr = false, have_order = false, have_shape = false;
        expect('{');
        while (true) {
            skip_ws();
            if (peek() == '}') { ++i_; break; }
            std::string key = string_literal();
            expect(':');
            skip_ws();
            if (key == "descr") {
                if (peek() == '[') h.descr = raw_bracketed();  // structured dtype: kept raw, rejected later
                else h.descr = string_literal();
                have_descr = true;
            } else if (key == "fortran_order") {
                h.fortran = boolean();
                have_order = true;
            } else if (key == "shape") {
                h.shape = int_tuple();
                have_shape = true;
            } else {
                fail("unknown header key '" + key + "'");
            }
            skip_ws();
            if (peek() == ',') ++i_;
        }
        if (!have_descr || !have_order || !have_shape)
            fail("header must have 'descr', 'fortran_order' and 'shape'");
        return h;
    }

private:
    [[noreturn]] void fail(const std::string& what) const {
        // the header is quoted, shortened: a hostile one can be megabytes long
        constexpr size_t kShown = 200;
        std::string shown = s_.substr(0, kShown);
        for (auto& c : shown)
            if (static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) >= 0x7F) c = '?';
        const std::string said = what.size() > kShown ? what.substr(0, kShown) + "..." : what;
        throw NpzError(file_, entry_, "bad .npy header: " + said + " in " + shown + (s_.size() > kShown ? "..." : ""));
    }
    char peek() const { return i_ < s_.size() ? s_[i_] : '\0'; }
    void skip_ws() { while (i_ < s_.size() && std::isspace(static_cast<unsigned char>(s_[i_]))) ++i_; }
    void expect(char c) {
        skip_ws();
        if (peek() != c) fail(std::string("expected '") + c + "'");
        ++i_;
    }
    std::string string_literal() {
        skip_ws();
        char q = peek();
        if (q != '\'' && q != '"') fail("expected a quoted string");
        size_t end = s_.find(q, i_ + 1);
        if (end == std::string::npos) fail("unterminated string");
        std::string out = s_.substr(i_ + 1, end - i_ - 1);
        i_ = end + 1;
        return out;
    }
    std::string raw_bracketed() {
        int depth = 0;
        size_t start = i_;
        for (; i_ < s_.size(); ++i_) {
            if (s_[i_] == '[') ++depth;
            else if (s_[i_] == ']' && --depth == 0) { ++i_; return s_.substr(start, i_ - start); }
        }
        fail("unterminated '['");
    }
    bool boolean() {
        if (s_.compare(i_, 4, "True") == 0) { i_ += 4; return true; }
        if (s_.compare(i_, 5, "False") == 0) { i_ += 5; return false; }
        fail("expected True or False");
    }
    std::vector<int64_t> int_tuple() {
        std::vector<int64_t> out;
        expect('(');
        while (true) {
            skip_ws();
            if (peek() == ')') { ++i_; break; }
            if (!std::isdigit(static_cast<unsigned char>(peek()))) fail("expected a non-negative integer in 'shape'");
            int64_t v = 0;
            while (std::isdigit(static_cast<unsigned char>(peek()))) {
                if (mul_overflows(v, 10, &v) || __builtin_add_overflow(v, peek() - '0', &v)) fail("dimension too large");
                ++i_;
            }
            if (peek() == 'L') ++i_;  // Python 2 longs
            out.push_back(v);
            skip_ws();
            if (peek() == ',') ++i_;
            else if (peek() != ')') fail("expected ',' or ')' in 'shape'");
        }
        return out;
    }

    const std::string& s_;
    const std::string& file_;
    const std::string& entry_;
    size_t i_ = 0;
};

// Reads magic, version and header dict from the first bytes of an .npy; needs only the header bytes.
// Returns false (and sets *needed) when `bytes` is too short to hold the whole header.
bool parse_npy_header(const std::string& bytes, const std::string& file, const std::string& entry, NpyHeader* out,
                      size_t* needed) {
    if (bytes.size() < 10) { *needed = 12; return false; }
    if (bytes.compare(0, 6, std::string(kNpyMagic, 6)) != 0)
        throw NpzError(file, entry, "not an .npy array (bad magic; expected \\x93NUMPY)");
    int major = static_cast<unsigned char>(bytes[6]);
    size_t prefix, len;
    const auto* b = reinterpret_cast<const uint8_t*>(bytes.data());
    if (major == 1) {
        prefix = 10;
        len = b[8] | (b[9] << 8);
    } else if (major == 2 || major == 3) {
        prefix = 12;
        if (bytes.size() < 12) { *needed = 12; return false; }
        len = static_cast<size_t>(b[8]) | (static_cast<size_t>(b[9]) << 8) | (static_cast<size_t>(b[10]) << 16) |
              (static_cast<size_t>(b[11]) << 24);
    } else {
        throw NpzError(file, entry, "unsupported .npy format version " + std::to_string(major) + " (1, 2 or 3 expected)");
    }
    if (bytes.size() < prefix + len) { *needed = prefix + len; return false; }
    std::string dict = bytes.substr(prefix, len);
    // version 3 headers are UTF-8; 1 and 2 latin-1: the keys and values we accept are ASCII in both
    *out = HeaderParser(dict, file, entry).parse();
    NpyHeader& h = *out;  // filled in place so callers keep descr and shape even when the dtype is rejected
    h.data_offset = prefix + len;

    // decode descr
    const std::string& d = h.descr;
    if (!d.empty() && d[0] == '[')
        throw UnsupportedDtype("structured dtype " + d + " is not supported (plain numeric or string arrays only)");
    size_t k = 0;
    if (k < d.size() && (d[k] == '<' || d[k] == '>' || d[k] == '|' || d[k] == '=')) {
        h.big_endian = d[k] == '>';
        ++k;
    }
    if (k >= d.size()) throw NpzError(file, entry, "bad .npy header: empty dtype '" + d + "'");
    char kind = d[k++];
    std::string digits = d.substr(k);
    bool all_digits = !digits.empty() && std::all_of(digits.begin(), digits.end(), [](char c) { return std::isdigit(static_cast<unsigned char>(c)); });
    int n = all_digits && digits.size() < 9 ? std::stoi(digits) : -1;
    auto unsupported = [&](const std::string& why) { throw UnsupportedDtype("dtype '" + d + "' " + why); };
    switch (kind) {
        case 'b': if (n != 1) unsupported("is not a bool"); h.dtype = DType::Bool; break;
        case 'u':
            if (n == 1) h.dtype = DType::UInt8; else if (n == 2) h.dtype = DType::UInt16;
            else if (n == 4) h.dtype = DType::UInt32; else if (n == 8) h.dtype = DType::UInt64;
            else unsupported("is not a supported unsigned integer width");
            break;
        case 'i':
            if (n == 1) h.dtype = DType::Int8; else if (n == 2) h.dtype = DType::Int16;
            else if (n == 4) h.dtype = DType::Int32; else if (n == 8) h.dtype = DType::Int64;
            else unsupported("is not a supported integer width");
            break;
        case 'f':
            if (n == 4) h.dtype = DType::Float32; else if (n == 8) h.dtype = DType::Float64;
            else unsupported("is not supported (float32 and float64 only)");
            break;
        case 'U':
            if (n < 0) unsupported("has no valid width");
            h.dtype = DType::Unicode;
            h.itemsize = static_cast<size_t>(n) * 4;
            break;
        case 'S':
            if (n < 0) unsupported("has no valid width");
            h.dtype = DType::Unicode;
            h.byte_strings = true;
            h.itemsize = static_cast<size_t>(n);
            break;
        case 'O': unsupported("is an object array (it needs pickle, which vMDM does not run)"); break;
        default: unsupported("is not supported (bool, integer, float32/64 and string arrays only)");
    }
    if (h.dtype != DType::Unicode) h.itemsize = dtype_itemsize(h.dtype);
    return true;
}

// Element count of a shape, rejecting overflow.
int64_t element_count(const std::vector<int64_t>& shape, const std::string& file, const std::string& entry) {
    int64_t n = 1;
    for (auto d : shape)
        if (mul_overflows(n, d, &n)) throw NpzError(file, entry, "shape is too large");
    return n;
}

// Reorders elements from Fortran (column-major) to C order; `item` bytes per element.
std::vector<uint8_t> fortran_to_c(const uint8_t* src, const std::vector<int64_t>& shape, size_t item) {
    int64_t n = 1;
    for (auto d : shape) n *= d;
    std::vector<uint8_t> out(static_cast<size_t>(n) * item);
    std::vector<int64_t> idx(shape.size(), 0);
    for (int64_t c = 0; c < n; ++c) {
        int64_t f = 0, stride = 1;
        for (size_t k = 0; k < shape.size(); ++k) {
            f += idx[k] * stride;
            stride *= shape[k];
        }
        std::memcpy(out.data() + c * item, src + f * item, item);
        for (int k = static_cast<int>(shape.size()) - 1; k >= 0; --k) {
            if (++idx[k] < shape[k]) break;
            idx[k] = 0;
        }
    }
    return out;
}

NpyArray decode_npy(const std::string& bytes, const std::string& file, const std::string& entry) {
    NpyHeader h;
    size_t needed = 0;
    if (!parse_npy_header(bytes, file, entry, &h, &needed))
        throw NpzError(file, entry, "truncated .npy: the header needs " + std::to_string(needed) + " bytes, got " +
                                        std::to_string(bytes.size()));
    int64_t n = element_count(h.shape, file, entry);
    // A zero-width string dtype ('<U0', '|S0') has no bytes per element: the data size cannot bound
    // the element count, so refuse it rather than allocate one string per claimed element.
    if (h.itemsize == 0 && n > 0)
        throw NpzError(file, entry, "dtype '" + h.descr + "' has zero width, which an array of " + std::to_string(n) +
                                        " elements cannot have");
    int64_t data_bytes;
    if (mul_overflows(n, static_cast<int64_t>(h.itemsize), &data_bytes)) throw NpzError(file, entry, "shape is too large");
    size_t have = bytes.size() - h.data_offset;
    if (static_cast<uint64_t>(data_bytes) != have)
        throw NpzError(file, entry, "data size does not match the header: shape " + NpyArray{DType::Float64, h.shape, {}, {}}.shape_string() +
                                        " of '" + h.descr + "' needs " + std::to_string(data_bytes) + " bytes, the file has " +
                                        std::to_string(have));
    const uint8_t* src = reinterpret_cast<const uint8_t*>(bytes.data()) + h.data_offset;
    std::vector<uint8_t> ordered;
    if (h.fortran && h.shape.size() > 1) {
        ordered = fortran_to_c(src, h.shape, h.itemsize);
        src = ordered.data();
    }
    NpyArray a;
    a.dtype = h.dtype;
    a.shape = h.shape;
    if (h.dtype != DType::Unicode) {
        a.bytes.assign(src, src + data_bytes);
        if (h.big_endian && h.itemsize > 1)
            for (int64_t i = 0; i < n; ++i) std::reverse(a.bytes.begin() + i * h.itemsize, a.bytes.begin() + (i + 1) * h.itemsize);
        return a;
    }
    a.strings.resize(static_cast<size_t>(n));
    for (int64_t i = 0; i < n; ++i) {
        const uint8_t* e = src + i * h.itemsize;
        std::string s;
        if (h.byte_strings) {
            size_t len = h.itemsize;
            while (len > 0 && e[len - 1] == 0) --len;  // numpy strips trailing NULs
            for (size_t k = 0; k < len; ++k) append_utf8(s, e[k]);  // bytes read as latin-1
        } else {
            size_t chars = h.itemsize / 4;
            std::vector<char32_t> cps(chars);
            for (size_t k = 0; k < chars; ++k) {
                const uint8_t* c = e + 4 * k;
                cps[k] = h.big_endian ? (char32_t(c[0]) << 24 | char32_t(c[1]) << 16 | char32_t(c[2]) << 8 | c[3])
                                      : (char32_t(c[3]) << 24 | char32_t(c[2]) << 16 | char32_t(c[1]) << 8 | c[0]);
            }
            while (!cps.empty() && cps.back() == 0) cps.pop_back();
            for (char32_t cp : cps) {
                if (cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF))
                    throw NpzError(file, entry, "string element " + std::to_string(i) + " holds an invalid code point");
                append_utf8(s, cp);
            }
        }
        a.strings[i] = std::move(s);
    }
    return a;
}

}  // namespace

NpyArray npy_from_bytes(const std::string& bytes, const std::string& file, const std::string& entry) {
    try {
        return decode_npy(bytes, file, entry);
    } catch (const UnsupportedDtype& e) {
        throw NpzError(file, entry, e.what());
    }
}

// ---------------------------------------------------------------------------------------------
// Files
// ---------------------------------------------------------------------------------------------

namespace {

using Sink = std::function<void(const char*, size_t)>;

// --- little-endian field writers ---
void put16(std::string& s, uint32_t v) { s.push_back(char(v & 0xFF)); s.push_back(char((v >> 8) & 0xFF)); }
void put32(std::string& s, uint32_t v) { put16(s, v & 0xFFFF); put16(s, v >> 16); }
void put64(std::string& s, uint64_t v) { put32(s, static_cast<uint32_t>(v)); put32(s, static_cast<uint32_t>(v >> 32)); }

uint32_t crc32_of(const std::string& data) {
    uLong crc = crc32(0L, Z_NULL, 0);
    const auto* p = reinterpret_cast<const Bytef*>(data.data());
    size_t left = data.size();
    while (left > 0) {  // zlib takes uInt lengths
        uInt chunk = static_cast<uInt>(std::min<size_t>(left, 1u << 30));
        crc = crc32(crc, p, chunk);
        p += chunk;
        left -= chunk;
    }
    return static_cast<uint32_t>(crc);
}

std::string deflate_raw(const std::string& data, const std::string& name) {
    z_stream zs{};
    if (deflateInit2(&zs, Z_DEFAULT_COMPRESSION, Z_DEFLATED, -MAX_WBITS, 8, Z_DEFAULT_STRATEGY) != Z_OK)
        throw std::runtime_error("npz: deflateInit2 failed for " + name);
    std::string out;
    out.resize(deflateBound(&zs, data.size()) + 64);
    zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(data.data()));
    zs.next_out = reinterpret_cast<Bytef*>(&out[0]);
    size_t in_left = data.size(), out_left = out.size();
    int rc;
    do {  // feed in chunks that fit zlib's uInt counters
        uInt in_chunk = static_cast<uInt>(std::min<size_t>(in_left, 1u << 30));
        uInt out_chunk = static_cast<uInt>(std::min<size_t>(out_left, 1u << 30));
        zs.avail_in = in_chunk;
        zs.avail_out = out_chunk;
        rc = deflate(&zs, in_left == in_chunk ? Z_FINISH : Z_NO_FLUSH);
        in_left -= in_chunk - zs.avail_in;
        out_left -= out_chunk - zs.avail_out;
    } while (rc == Z_OK || (rc == Z_BUF_ERROR && out_left > 0));
    deflateEnd(&zs);
    if (rc != Z_STREAM_END) throw std::runtime_error("npz: deflate failed for " + name);
    out.resize(out.size() - out_left);
    return out;
}

// Writes a zip archive entry by entry; the central directory at the end.
class ZipWriter {
public:
    ZipWriter(Sink sink, uint64_t zip64_threshold) : sink_(std::move(sink)), limit_(zip64_threshold) {}

    void add(const std::string& name, const std::string& data, bool compress) {
        Entry e;
        e.name = name;
        e.crc = crc32_of(data);
        e.usize = data.size();
        e.offset = pos_;
        e.method = compress ? 8 : 0;
        std::string packed;
        if (compress) packed = deflate_raw(data, name);
        const std::string& payload = compress ? packed : data;
        e.csize = payload.size();
        e.zip64 = e.usize >= limit_ || e.csize >= limit_ || e.offset >= limit_;
        e.utf8 = std::any_of(name.begin(), name.end(), [](char c) { return static_cast<unsigned char>(c) >= 0x80; });

        std::string h;
        put32(h, 0x04034b50);
        put16(h, e.zip64 ? 45 : 20);             // version needed: 4.5 for ZIP64, 2.0 for deflate
        put16(h, e.utf8 ? 0x0800 : 0);           // bit 11: UTF-8 name
        put16(h, e.method);
        put16(h, 0);                             // time 00:00:00
        put16(h, 0x21);                          // date 1980-01-01: fixed, so output is reproducible
        put32(h, e.crc);
        put32(h, e.zip64 ? 0xFFFFFFFFu : static_cast<uint32_t>(e.csize));
        put32(h, e.zip64 ? 0xFFFFFFFFu : static_cast<uint32_t>(e.usize));
        put16(h, static_cast<uint32_t>(name.size()));
        put16(h, e.zip64 ? 20 : 0);
        h += name;
        if (e.zip64) {
            put16(h, 0x0001);
            put16(h, 16);
            put64(h, e.usize);
            put64(h, e.csize);
        }
        emit(h);
        emit(payload);
        entries_.push_back(std::move(e));
    }

    void finish() {
        uint64_t cd_offset = pos_;
        for (const auto& e : entries_) {
            std::string c;
            put32(c, 0x02014b50);
            put16(c, (3 << 8) | 45);             // made by: Unix, spec 4.5
            put16(c, e.zip64 ? 45 : 20);
            put16(c, e.utf8 ? 0x0800 : 0);
            put16(c, e.method);
            put16(c, 0);
            put16(c, 0x21);
            put32(c, e.crc);
            put32(c, e.zip64 ? 0xFFFFFFFFu : static_cast<uint32_t>(e.csize));
            put32(c, e.zip64 ? 0xFFFFFFFFu : static_cast<uint32_t>(e.usize));
            put16(c, static_cast<uint32_t>(e.name.size()));
            put16(c, e.zip64 ? 28 : 0);
            put16(c, 0);                         // comment
            put16(c, 0);                         // disk
            put16(c, 0);                         // internal attributes
            put32(c, 0644u << 16);               // external: Unix mode rw-r--r--
            put32(c, e.zip64 ? 0xFFFFFFFFu : static_cast<uint32_t>(e.offset));
            c += e.name;
            if (e.zip64) {
                put16(c, 0x0001);
                put16(c, 24);
                put64(c, e.usize);
                put64(c, e.csize);
                put64(c, e.offset);
            }
            emit(c);
        }
        uint64_t cd_size = pos_ - cd_offset;
        uint64_t n = entries_.size();
        bool zip64 = n >= 0xFFFF || cd_offset >= limit_ || cd_size >= limit_ ||
                     std::any_of(entries_.begin(), entries_.end(), [](const Entry& e) { return e.zip64; });
        std::string t;
        if (zip64) {
            uint64_t z_offset = pos_;
            put32(t, 0x06064b50);                // ZIP64 end of central directory record
            put64(t, 44);
            put16(t, (3 << 8) | 45);
            put16(t, 45);
            put32(t, 0);
            put32(t, 0);
            put64(t, n);
            put64(t, n);
            put64(t, cd_size);
            put64(t, cd_offset);
            put32(t, 0x07064b50);                // its locator
            put32(t, 0);
            put64(t, z_offset);
            put32(t, 1);
        }
        put32(t, 0x06054b50);
        put16(t, 0);
        put16(t, 0);
        put16(t, zip64 ? 0xFFFF : static_cast<uint32_t>(n));
        put16(t, zip64 ? 0xFFFF : static_cast<uint32_t>(n));
        put32(t, zip64 ? 0xFFFFFFFFu : static_cast<uint32_t>(cd_size));
        put32(t, zip64 ? 0xFFFFFFFFu : static_cast<uint32_t>(cd_offset));
        put16(t, 0);
        emit(t);
    }

private:
    struct Entry {
        std::string name;
        uint32_t crc = 0;
        uint64_t usize = 0, csize = 0, offset = 0;
        uint32_t method = 0;
        bool zip64 = false, utf8 = false;
    };
    void emit(const std::string& s) {
        sink_(s.data(), s.size());
        pos_ += s.size();
    }
    Sink sink_;
    uint64_t limit_;
    uint64_t pos_ = 0;
    std::vector<Entry> entries_;
};

// Entry names become file names when an archive is unpacked (unzip, numpy users' scripts), so they
// must be plain names: nothing that could climb out of the folder or name another one.
void check_member_name(const std::string& name) {
    std::string why;
    if (name.empty()) why = "is empty";
    else if (name == "." || name == "..") why = "is a folder reference";
    for (char ch : name) {
        if (!why.empty()) break;
        const unsigned char c = static_cast<unsigned char>(ch);
        if (c == '/' || c == '\\') why = "contains a path separator";
        else if (c == ':') why = "contains ':' (a drive or stream name on Windows)";
        else if (c < 0x20 || c == 0x7F) why = "contains a control character";
    }
    if (!why.empty())
        throw std::invalid_argument("npz: entry name '" + name + "' " + why +
                                    "; entry names become file names when the archive is unpacked, so they must be plain "
                                    "names (no '/', '\\', ':', '..' or control characters)");
}

void write_archive(const NpzFile& file, const NpzWriteOptions& options, uint64_t zip64_threshold, Sink sink) {
    for (const auto& name : file.names()) check_member_name(name);  // before anything is written
    ZipWriter zip(std::move(sink), zip64_threshold);
    for (const auto& name : file.names()) zip.add(name + ".npy", npy_to_bytes(file.at(name)), options.compress);
    zip.finish();
}

// --- reading ---

struct ZipEntry {
    std::string name;
    uint32_t flags = 0, method = 0, crc = 0;
    uint64_t csize = 0, usize = 0, offset = 0;
};

uint16_t get16(const uint8_t* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }
uint32_t get32(const uint8_t* p) { return static_cast<uint32_t>(get16(p)) | (static_cast<uint32_t>(get16(p + 2)) << 16); }
uint64_t get64(const uint8_t* p) { return static_cast<uint64_t>(get32(p)) | (static_cast<uint64_t>(get32(p + 4)) << 32); }

class ZipReader {
public:
    explicit ZipReader(const std::string& path) : path_(path), in_(path, std::ios::binary) {
        if (!in_) throw NpzError(path, "", std::string("cannot open the file (") + std::strerror(errno) + ")");
        in_.seekg(0, std::ios::end);
        const std::streamoff end = in_.tellg();
        if (end < 0) throw NpzError(path, "", "cannot read the file");
        size_ = static_cast<uint64_t>(end);
        read_directory();
    }
    // An archive in memory; `name` stands for the file in messages. `bytes` must outlive the reader.
    ZipReader(const std::string& name, const std::string& bytes) : path_(name), mem_(&bytes), size_(bytes.size()) {
        read_directory();
    }

    uint64_t archive_size() const { return size_; }

    const std::vector<ZipEntry>& entries() const { return entries_; }

    // The uncompressed bytes of an entry; `limit` stops early (no CRC check then) for header peeks.
    std::string data(const ZipEntry& e, uint64_t limit = std::numeric_limits<uint64_t>::max()) {
        if (e.flags & 0x1) throw NpzError(path_, e.name, "entry is encrypted");
        if (e.method != 0 && e.method != 8)
            throw NpzError(path_, e.name, "compression method " + std::to_string(e.method) +
                                              " is not supported (stored and deflate only, as numpy writes)");
        if (limit >= e.usize) check_sizes(e);
        uint8_t lh[30];
        read_at(e.offset, lh, 30, e.name);
        if (get32(lh) != 0x04034b50) throw NpzError(path_, e.name, "bad local file header (archive corrupt)");
        uint64_t start = e.offset + 30 + get16(lh + 26) + get16(lh + 28);
        if (start > size_ || e.csize > size_ - start)
            throw NpzError(path_, e.name, "entry data runs past the end of the file (truncated archive?)");
        if (e.method == 0 && e.csize != e.usize)
            throw NpzError(path_, e.name, "stored entry with different compressed and uncompressed sizes");
        uint64_t want = std::min(limit, e.usize);
        if (e.method == 0) {
            std::string out(static_cast<size_t>(want), '\0');
            read_at(start, &out[0], want, e.name);
            if (want == e.usize) check_crc(e, out);
            return out;
        }
        uint64_t read_len = limit < e.usize ? std::min<uint64_t>(e.csize, limit + 65536) : e.csize;
        std::string packed(static_cast<size_t>(read_len), '\0');
        read_at(start, &packed[0], read_len, e.name);
        std::string out = inflate_raw(packed, e, want);
        if (want == e.usize) check_crc(e, out);
        return out;
    }

    // The per-entry size rules, checked before an entry is unpacked in full.
    void check_sizes(const ZipEntry& e) const {
        if (e.method == 0 && e.csize != e.usize)
            throw NpzError(path_, e.name, "stored entry with different compressed and uncompressed sizes");
        // deflate cannot expand data more than ~1032:1, so a larger claimed size is a corrupt or hostile header
        if (e.method == 8 && e.usize > e.csize * 1032 + 1024)
            throw NpzError(path_, e.name, "implausible uncompressed size " + std::to_string(e.usize));
        if (e.method == 8 && e.usize > kNpzRatioAllowanceBytes && e.usize / kNpzMaxCompressionRatio > e.csize)
            throw NpzError(path_, e.name, "refusing a possible zip bomb: " + std::to_string(e.csize) + " compressed bytes claim to unpack to " +
                                              std::to_string(e.usize) + " (a ratio above " + std::to_string(kNpzMaxCompressionRatio) +
                                              ":1 for an entry over " + std::to_string(kNpzRatioAllowanceBytes >> 20) + " MiB)");
    }

private:
    void read_at(uint64_t offset, void* dst, uint64_t n, const std::string& entry) {
        if (offset > size_ || n > size_ - offset)
            throw NpzError(path_, entry, "unexpected end of file (truncated archive?)");
        if (mem_) {
            if (n > 0) std::memcpy(dst, mem_->data() + offset, static_cast<size_t>(n));
            return;
        }
        in_.clear();
        in_.seekg(static_cast<std::streamoff>(offset));
        in_.read(static_cast<char*>(dst), static_cast<std::streamsize>(n));
        if (static_cast<uint64_t>(in_.gcount()) != n) throw NpzError(path_, entry, "read failed");
    }

    void check_crc(const ZipEntry& e, const std::string& data) {
        if (crc32_of(data) != e.crc) throw NpzError(path_, e.name, "CRC-32 mismatch (the file is corrupt)");
    }

    // Inflates up to `want` bytes. The output grows with the data actually produced (doubling, up
    // to `want`), so a header that claims a large size for a small stream allocates little.
    std::string inflate_raw(const std::string& packed, const ZipEntry& e, uint64_t want) {
        std::string out;
        size_t produced = 0;
        z_stream zs{};
        if (inflateInit2(&zs, -MAX_WBITS) != Z_OK) throw NpzError(path_, e.name, "inflateInit2 failed");
        zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(packed.data()));
        size_t in_left = packed.size();
        bool prefix_only = want < e.usize;
        auto fail = [&](const std::string& what) {
            inflateEnd(&zs);
            throw NpzError(path_, e.name, what);
        };
        while (true) {
            if (produced == out.size() && out.size() < want) {
                const uint64_t grown = std::max<uint64_t>(uint64_t{1} << 16, 2 * static_cast<uint64_t>(out.size()));
                out.resize(static_cast<size_t>(std::min<uint64_t>(want, grown)));
            }
            size_t out_left = out.size() - produced;
            zs.next_out = reinterpret_cast<Bytef*>(out.empty() ? nullptr : &out[produced]);
            uInt in_chunk = static_cast<uInt>(std::min<size_t>(in_left, 1u << 30));
            uInt out_chunk = static_cast<uInt>(std::min<size_t>(out_left, 1u << 30));
            zs.avail_in = in_chunk;
            zs.avail_out = out_chunk;
            int rc = inflate(&zs, Z_NO_FLUSH);
            in_left -= in_chunk - zs.avail_in;
            produced += out_chunk - zs.avail_out;
            const uint64_t missing = want - produced;
            if (prefix_only && missing == 0 && (rc == Z_OK || rc == Z_BUF_ERROR || rc == Z_STREAM_END)) break;
            if (rc == Z_STREAM_END) {
                if (missing != 0) fail("deflate data is shorter than the recorded size (archive corrupt)");
                break;
            }
            if (rc == Z_OK) continue;
            if (rc == Z_BUF_ERROR) {  // no progress possible
                if (missing == 0) fail("deflate data is longer than the recorded size (archive corrupt)");
                if (produced < out.size() || in_left == 0) fail("deflate data ends early (truncated archive?)");
                continue;  // the output buffer was full: it grows on the next round
            }
            fail(std::string("deflate data is corrupt (") + (zs.msg ? zs.msg : "zlib error") + ")");
        }
        inflateEnd(&zs);
        return out;
    }

    void read_directory() {
        // End of central directory: 22 bytes plus a comment of up to 65535 bytes at the end of the file.
        if (size_ < 22) throw NpzError(path_, "", "not an .npz (zip) archive: the file is only " + std::to_string(size_) + " bytes");
        uint64_t tail = std::min<uint64_t>(size_, 22 + 65535);
        std::vector<uint8_t> buf(tail);
        read_at(size_ - tail, buf.data(), tail, "");
        int64_t at = -1;
        for (int64_t i = static_cast<int64_t>(tail) - 22; i >= 0; --i)
            if (get32(&buf[i]) == 0x06054b50) { at = i; break; }
        if (at < 0) throw NpzError(path_, "", "not an .npz (zip) archive: no end-of-central-directory record (truncated, or not a zip)");
        const uint8_t* eocd = &buf[at];
        uint64_t eocd_pos = size_ - tail + at;
        uint64_t n = get16(eocd + 10), cd_size = get32(eocd + 12), cd_offset = get32(eocd + 16);
        if (n == 0xFFFF || cd_size == 0xFFFFFFFFu || cd_offset == 0xFFFFFFFFu) {
            // ZIP64: the locator sits just before the classic record
            if (eocd_pos < 20) throw NpzError(path_, "", "ZIP64 locator missing (archive corrupt)");
            uint8_t loc[20];
            read_at(eocd_pos - 20, loc, 20, "");
            if (get32(loc) != 0x07064b50) throw NpzError(path_, "", "ZIP64 locator missing (archive corrupt)");
            uint8_t z[56];
            read_at(get64(loc + 8), z, 56, "");
            if (get32(z) != 0x06064b50) throw NpzError(path_, "", "bad ZIP64 end-of-central-directory record");
            n = get64(z + 32);
            cd_size = get64(z + 40);
            cd_offset = get64(z + 48);
        }
        if (cd_offset > size_ || cd_size > size_ - cd_offset)
            throw NpzError(path_, "", "central directory lies outside the file (truncated archive?)");
        if (n > cd_size / 46 + 1) throw NpzError(path_, "", "entry count does not fit the central directory (archive corrupt)");
        std::vector<uint8_t> cd(static_cast<size_t>(cd_size));
        read_at(cd_offset, cd.data(), cd_size, "");
        size_t p = 0;
        for (uint64_t i = 0; i < n; ++i) {
            if (p + 46 > cd.size() || get32(&cd[p]) != 0x02014b50)
                throw NpzError(path_, "", "bad central directory entry " + std::to_string(i) + " (archive corrupt)");
            ZipEntry e;
            e.flags = get16(&cd[p + 8]);
            e.method = get16(&cd[p + 10]);
            e.crc = get32(&cd[p + 16]);
            e.csize = get32(&cd[p + 20]);
            e.usize = get32(&cd[p + 24]);
            size_t name_len = get16(&cd[p + 28]), extra_len = get16(&cd[p + 30]), comment_len = get16(&cd[p + 32]);
            e.offset = get32(&cd[p + 42]);
            if (p + 46 + name_len + extra_len + comment_len > cd.size())
                throw NpzError(path_, "", "bad central directory entry " + std::to_string(i) + " (archive corrupt)");
            e.name.assign(reinterpret_cast<const char*>(&cd[p + 46]), name_len);
            // ZIP64 extra field: the 64-bit values of the fields saturated at 0xFFFFFFFF, in this order
            const uint8_t* x = &cd[p + 46 + name_len];
            for (size_t q = 0; q + 4 <= extra_len;) {
                uint16_t id = get16(x + q), len = get16(x + q + 2);
                if (q + 4 + len > extra_len) break;
                if (id == 0x0001) {
                    const uint8_t* v = x + q + 4;
                    size_t k = 0;
                    auto take = [&](uint64_t& field) {
                        if (field == 0xFFFFFFFFu && k + 8 <= len) { field = get64(v + k); k += 8; }
                    };
                    take(e.usize);
                    take(e.csize);
                    take(e.offset);
                }
                q += 4 + len;
            }
            p += 46 + name_len + extra_len + comment_len;
            entries_.push_back(std::move(e));
        }
    }

    std::string path_;
    std::ifstream in_;
    const std::string* mem_ = nullptr;  // the archive's bytes when reading from memory
    uint64_t size_ = 0;
    std::vector<ZipEntry> entries_;
};

std::string key_of(const std::string& member) {
    const std::string ext = ".npy";
    if (member.size() > ext.size() && member.compare(member.size() - ext.size(), ext.size(), ext) == 0)
        return member.substr(0, member.size() - ext.size());
    return member;
}

bool is_npy_member(const std::string& member) { return key_of(member) != member; }

}  // namespace

void write_file_atomic(const std::string& path, const std::string& bytes) {
    AtomicFile f(path);
    f.write(bytes.data(), bytes.size());
    f.commit();
}

NpyArray read_npy(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    if (!in) throw NpzError(path, "", std::string("cannot open the file (") + std::strerror(errno) + ")");
    std::ostringstream ss;
    ss << in.rdbuf();
    return npy_from_bytes(ss.str(), path, "");
}

void write_npy(const std::string& path, const NpyArray& array) { write_file_atomic(path, npy_to_bytes(array)); }

std::string npz_to_bytes(const NpzFile& file, const NpzWriteOptions& options, uint64_t zip64_threshold) {
    std::string out;
    write_archive(file, options, zip64_threshold, [&](const char* d, size_t n) { out.append(d, n); });
    return out;
}

void write_npz(const std::string& path, const NpzFile& file, const NpzWriteOptions& options) {
    try {
        AtomicFile f(path);
        // entries stream to disk one at a time: memory stays at one entry's bytes, not the archive's
        write_archive(file, options, 0xFFFFFFFFull, [&](const char* d, size_t n) { f.write(d, n); });
        f.commit();
    } catch (const NpzError&) {
        throw;
    } catch (const std::exception& e) {
        throw NpzError(path, "", e.what());
    }
}

namespace {

// Refuses to read entries whose sizes add up to more than the limits of npz.h (a zip bomb: small
// archive, huge contents, maybe through several directory entries sharing the same data).
void check_total_size(const ZipReader& zip, const std::vector<const ZipEntry*>& entries, const std::string& path) {
    for (const ZipEntry* e : entries) zip.check_sizes(*e);  // the clearer per-entry message first
    uint64_t total = 0;
    for (const ZipEntry* e : entries)
        if (__builtin_add_overflow(total, e->usize, &total)) total = std::numeric_limits<uint64_t>::max();
    if (total > kNpzMaxTotalBytes)
        throw NpzError(path, "", "the entries would unpack to " + std::to_string(total) + " bytes, more than the limit of " +
                                     std::to_string(kNpzMaxTotalBytes >> 30) + " GiB");
    const uint64_t size = zip.archive_size();
    const uint64_t allowed = size > (kNpzMaxTotalBytes / kNpzMaxCompressionRatio)
                                 ? kNpzMaxTotalBytes
                                 : kNpzRatioAllowanceBytes + kNpzMaxCompressionRatio * size;
    if (total > allowed)
        throw NpzError(path, "", "refusing a possible zip bomb: the entries would unpack to " + std::to_string(total) +
                                     " bytes from an archive of " + std::to_string(size) + " bytes (at most " +
                                     std::to_string(kNpzRatioAllowanceBytes >> 20) + " MiB + " +
                                     std::to_string(kNpzMaxCompressionRatio) + " x the archive size)");
}

NpzFile read_archive(ZipReader& zip, const std::string& path, const std::vector<std::string>& keys) {
    NpzFile out(path);
    std::map<std::string, const ZipEntry*> by_key;
    for (const auto& e : zip.entries()) by_key.emplace(key_of(e.name), &e);
    std::vector<std::string> wanted = keys;
    if (wanted.empty())
        for (const auto& e : zip.entries()) wanted.push_back(key_of(e.name));
    bool checked = false;  // the size limits, checked once before the first entry is unpacked
    for (const auto& key : wanted) {
        auto it = by_key.find(key);
        if (it == by_key.end()) {
            std::string present;
            for (const auto& e : zip.entries()) present += (present.empty() ? "" : ", ") + key_of(e.name);
            throw NpzError(path, key, "no such entry; the file has: " + (present.empty() ? std::string("(none)") : present));
        }
        const ZipEntry& e = *it->second;
        // an entry asked for by name must be readable; when reading everything, one that is not
        // is recorded (NpzFile::unreadable) so the rest of the archive still opens
        const bool asked = !keys.empty();
        if (!is_npy_member(e.name)) {
            std::string why = "zip member '" + e.name + "' is not an .npy array";
            if (asked) throw NpzError(path, e.name, why);
            out.mark_unreadable(key, why);
            continue;
        }
        if (out.contains(key)) continue;
        if (!checked) {
            std::vector<const ZipEntry*> to_read;
            std::map<std::string, bool> counted;
            for (const auto& k : wanted) {
                auto w = by_key.find(k);
                if (w != by_key.end() && is_npy_member(w->second->name) && !counted[k]) {
                    counted[k] = true;
                    to_read.push_back(w->second);
                }
            }
            check_total_size(zip, to_read, path);
            checked = true;
        }
        try {
            out.set(key, decode_npy(zip.data(e), path, e.name));
        } catch (const UnsupportedDtype& u) {
            if (asked) throw NpzError(path, e.name, u.what());
            out.mark_unreadable(key, u.what());
        }
    }
    return out;
}

std::vector<NpzEntryInfo> list_archive(ZipReader& zip, const std::string& path) {
    std::vector<NpzEntryInfo> out;
    for (const auto& e : zip.entries()) {
        NpzEntryInfo info;
        info.name = key_of(e.name);
        info.compressed = e.method != 0;
        info.compressed_size = e.csize;
        info.uncompressed_size = e.usize;
        if (!is_npy_member(e.name)) {
            info.unreadable = "not an .npy array";
            out.push_back(info);
            continue;
        }
        // decode only the header: read a growing prefix until it holds the whole dict
        uint64_t want = 128;
        while (true) {
            std::string prefix = zip.data(e, std::min<uint64_t>(want, e.usize));
            NpyHeader h;
            size_t needed = 0;
            try {
                if (parse_npy_header(prefix, path, e.name, &h, &needed)) {
                    info.descr = h.descr;
                    info.shape = h.shape;
                    break;
                }
            } catch (const UnsupportedDtype& u) {
                // the dict parsed (h holds descr and shape); only the dtype is one vMDM does not read
                info.descr = h.descr;
                info.shape = h.shape;
                info.unreadable = u.what();
                break;
            }
            if (needed <= prefix.size() || prefix.size() >= e.usize)
                throw NpzError(path, e.name, "truncated .npy header");
            want = needed;
        }
        out.push_back(info);
    }
    return out;
}

}  // namespace

NpzFile read_npz(const std::string& path, const std::vector<std::string>& keys) {
    ZipReader zip(path);
    return read_archive(zip, path, keys);
}

NpzFile read_npz_bytes(const std::string& bytes, const std::string& name, const std::vector<std::string>& keys) {
    ZipReader zip(name, bytes);
    return read_archive(zip, name, keys);
}

std::vector<NpzEntryInfo> list_npz(const std::string& path) {
    ZipReader zip(path);
    return list_archive(zip, path);
}

std::vector<NpzEntryInfo> list_npz_bytes(const std::string& bytes, const std::string& name) {
    ZipReader zip(name, bytes);
    return list_archive(zip, name);
}

}  // namespace vmdm
