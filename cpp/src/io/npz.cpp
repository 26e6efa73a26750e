// .npy / .npz reading and writing (see npz.h for the format notes).
#include "vmdm/io/npz.h"

#include "vmdm/io/atomic_file.h"

#include <sys/stat.h>
#include <zip.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <exception>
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

namespace {

// An array's .npy form in two parts, so an archive writer can stream it without copying the data:
// the header, then `data` (the array's own bytes, or its strings as UTF-32 in `*unicode_data`).
struct NpyEncoding {
    std::string header;
    const char* data = nullptr;
    uint64_t data_size = 0;
};

NpyEncoding npy_encode(const NpyArray& a, std::string* unicode_data) {
    if (a.dtype != DType::Unicode && static_cast<int64_t>(a.bytes.size()) != a.size() * static_cast<int64_t>(dtype_itemsize(a.dtype)))
        throw std::invalid_argument("npy: array of shape " + a.shape_string() + " and dtype " + dtype_name(a.dtype) +
                                    " holds " + std::to_string(a.bytes.size()) + " bytes");
    if (a.dtype == DType::Unicode && static_cast<int64_t>(a.strings.size()) != a.size())
        throw std::invalid_argument("npy: string array of shape " + a.shape_string() + " holds " +
                                    std::to_string(a.strings.size()) + " strings");
    size_t width = 0;
    NpyEncoding out;
    out.header = npy_header(a, &width);
    if (a.dtype != DType::Unicode) {
        out.data = reinterpret_cast<const char*>(a.bytes.data());
        out.data_size = a.bytes.size();
        return out;
    }
    std::string& u32 = *unicode_data;
    u32.clear();
    u32.reserve(a.strings.size() * width * 4);
    for (const auto& s : a.strings) {
        auto u = utf8_to_utf32(s);
        u.resize(width, U'\0');
        for (char32_t cp : u)
            for (int k = 0; k < 4; ++k) u32.push_back(static_cast<char>((cp >> (8 * k)) & 0xFF));
    }
    out.data = u32.data();
    out.data_size = u32.size();
    return out;
}

}  // namespace

std::string npy_to_bytes(const NpyArray& a) {
    std::string unicode_data;
    const NpyEncoding e = npy_encode(a, &unicode_data);
    std::string out;
    out.reserve(e.header.size() + e.data_size);
    out += e.header;
    out.append(e.data, e.data_size);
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
// Files: the zip container is libzip's; only the limits, the names and the .npy layer are ours.
// ---------------------------------------------------------------------------------------------

namespace {

// A libzip error in the reader's words, with libzip's own text (and errno's) in parentheses.
std::string zip_error_phrase(zip_error_t* error) {
    const int code = zip_error_code_zip(error);
    const std::string detail = std::string(" (libzip: ") + zip_error_strerror(error) + ")";
    switch (code) {
        case ZIP_ER_CRC: return "CRC-32 mismatch: the file is corrupt" + detail;
        case ZIP_ER_NOZIP: return "not an .npz (zip) archive: no end-of-central-directory record (truncated, or not a zip)" + detail;
        case ZIP_ER_EOF: return "unexpected end of file (truncated archive?)" + detail;
        case ZIP_ER_READ: case ZIP_ER_SEEK: return "cannot read the file" + detail;
        case ZIP_ER_INCONS: return "the archive is inconsistent (corrupt or truncated)" + detail;
        case ZIP_ER_ZLIB: case ZIP_ER_COMPRESSED_DATA: return "deflate data is corrupt" + detail;
        default: return std::string(zip_error_strerror(error));
    }
}

struct ZipDiscard {
    void operator()(zip_t* za) const { zip_discard(za); }
};
using ZipArchive = std::unique_ptr<zip_t, ZipDiscard>;

// --- writing ---

// Where an archive's bytes go. libzip writes each local header twice (before the data, then again
// with its size and CRC), so the output takes positioned writes.
struct ArchiveOutput {
    std::function<void(uint64_t offset, const char* data, size_t n)> write_at;
    uint64_t position = 0, end = 0;
    std::exception_ptr failure;   // what the output threw (a full disk), rethrown after zip_close
    zip_error_t error{};
};

// libzip's callback for the output: a new, write-only archive.
zip_int64_t archive_output_callback(void* user, void* data, zip_uint64_t len, zip_source_cmd_t cmd) {
    auto* out = static_cast<ArchiveOutput*>(user);
    switch (cmd) {
        case ZIP_SOURCE_SUPPORTS: return ZIP_SOURCE_SUPPORTS_WRITABLE;
        case ZIP_SOURCE_STAT:   // no previous archive to update: zip_open starts an empty one
            zip_error_set(&out->error, ZIP_ER_READ, ENOENT);
            return -1;
        case ZIP_SOURCE_ERROR: return zip_error_to_data(&out->error, data, len);
        case ZIP_SOURCE_BEGIN_WRITE: out->position = out->end = 0; return 0;
        case ZIP_SOURCE_WRITE:
            try {
                out->write_at(out->position, static_cast<const char*>(data), static_cast<size_t>(len));
            } catch (...) {
                out->failure = std::current_exception();
                zip_error_set(&out->error, ZIP_ER_WRITE, errno);
                return -1;
            }
            out->position += len;
            out->end = std::max(out->end, out->position);
            return static_cast<zip_int64_t>(len);
        case ZIP_SOURCE_SEEK_WRITE: {
            const zip_int64_t to = zip_source_seek_compute_offset(out->position, out->end, data, len, &out->error);
            if (to < 0) return -1;
            out->position = static_cast<uint64_t>(to);
            return 0;
        }
        case ZIP_SOURCE_TELL_WRITE: return static_cast<zip_int64_t>(out->position);
        case ZIP_SOURCE_COMMIT_WRITE: case ZIP_SOURCE_ROLLBACK_WRITE: case ZIP_SOURCE_REMOVE:
        case ZIP_SOURCE_CLOSE: case ZIP_SOURCE_FREE: return 0;   // the caller commits or drops the output
        default: zip_error_set(&out->error, ZIP_ER_OPNOTSUPP, 0); return -1;
    }
}

// One entry's .npy bytes served to libzip as it writes: the header, then the array's own bytes
// (strings converted to UTF-32 here), so a numeric entry is never copied.
struct EntrySource {
    explicit EntrySource(const NpyArray& a) { encoded = npy_encode(a, &unicode_data); }
    NpyEncoding encoded;
    std::string unicode_data;
    uint64_t position = 0;
    zip_error_t error{};

    uint64_t size() const { return encoded.header.size() + encoded.data_size; }
    size_t read(char* dst, size_t n) {
        size_t done = 0;
        const uint64_t header = encoded.header.size();
        if (position < header) {
            done = static_cast<size_t>(std::min<uint64_t>(n, header - position));
            std::memcpy(dst, encoded.header.data() + position, done);
            position += done;
        }
        const uint64_t at = position - header;
        const size_t more = static_cast<size_t>(std::min<uint64_t>(n - done, encoded.data_size - at));
        if (more > 0) std::memcpy(dst + done, encoded.data + at, more);
        position += more;
        return done + more;
    }
};

zip_int64_t entry_source_callback(void* user, void* data, zip_uint64_t len, zip_source_cmd_t cmd) {
    auto* e = static_cast<EntrySource*>(user);
    switch (cmd) {
        case ZIP_SOURCE_SUPPORTS:
            return zip_source_make_command_bitmap(ZIP_SOURCE_OPEN, ZIP_SOURCE_READ, ZIP_SOURCE_CLOSE, ZIP_SOURCE_STAT,
                                                  ZIP_SOURCE_ERROR, ZIP_SOURCE_FREE, -1);
        case ZIP_SOURCE_OPEN: e->position = 0; return 0;
        case ZIP_SOURCE_READ: return static_cast<zip_int64_t>(e->read(static_cast<char*>(data), static_cast<size_t>(len)));
        case ZIP_SOURCE_STAT: {
            auto* st = ZIP_SOURCE_GET_ARGS(zip_stat_t, data, len, &e->error);
            if (!st) return -1;
            st->size = e->size();
            st->valid |= ZIP_STAT_SIZE;
            return sizeof(*st);
        }
        case ZIP_SOURCE_ERROR: return zip_error_to_data(&e->error, data, len);
        case ZIP_SOURCE_CLOSE: case ZIP_SOURCE_FREE: return 0;   // owned by write_archive
        default: zip_error_set(&e->error, ZIP_ER_OPNOTSUPP, 0); return -1;
    }
}

bool is_utf8(const std::string& s) {
    try {
        utf8_to_utf32(s);
        return true;
    } catch (const std::invalid_argument&) {
        return false;
    }
}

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

// Writes the archive through `write_at`, entry by entry (memory: the headers and string arrays,
// never a copy of the numeric data). Throws std::invalid_argument for a bad name or array, what
// `write_at` threw, or std::runtime_error for a libzip failure.
void write_archive(const NpzFile& file, const NpzWriteOptions& options,
                   const std::function<void(uint64_t, const char*, size_t)>& write_at) {
    for (const auto& name : file.names()) check_member_name(name);  // before anything is written
    if (file.names().empty()) {
        // libzip does not write archives without entries; numpy does: an end record alone
        static const char kEmptyZip[22] = {'P', 'K', 5, 6};
        write_at(0, kEmptyZip, sizeof(kEmptyZip));
        return;
    }
    std::vector<std::unique_ptr<EntrySource>> entries;  // outlive the archive, which reads them in zip_close
    for (const auto& name : file.names()) entries.push_back(std::make_unique<EntrySource>(file.at(name)));

    ArchiveOutput out;
    out.write_at = write_at;
    zip_error_t error;
    zip_error_init(&error);
    zip_source_t* sink = zip_source_function_create(archive_output_callback, &out, &error);
    ZipArchive za(sink ? zip_open_from_source(sink, ZIP_CREATE | ZIP_TRUNCATE, &error) : nullptr);
    if (!za) {
        if (sink) zip_source_free(sink);
        const std::string why = zip_error_strerror(&error);
        zip_error_fini(&error);
        throw std::runtime_error("npz: cannot start the archive (" + why + ")");
    }
    zip_error_fini(&error);
    auto fail = [&](const std::string& what) {
        throw std::runtime_error("npz: " + what + " (" + zip_strerror(za.get()) + ")");
    };
    for (size_t i = 0; i < entries.size(); ++i) {
        const std::string member = file.names()[i] + ".npy";
        zip_source_t* src = zip_source_function(za.get(), entry_source_callback, entries[i].get());
        if (!src) fail("cannot add entry '" + member + "'");
        // UTF-8 names get zip's UTF-8 flag (numpy, unzip show them right); other bytes (a CP437 name
        // read from an old archive) are written as they are, as libzip would refuse them as UTF-8
        const zip_int64_t index = zip_file_add(za.get(), member.c_str(), src, is_utf8(member) ? ZIP_FL_ENC_UTF_8 : ZIP_FL_ENC_GUESS);
        if (index < 0) {
            zip_source_free(src);
            fail("cannot add entry '" + member + "'");
        }
        const auto at = static_cast<zip_uint64_t>(index);
        // deflate at zlib's default level 6, as numpy.savez_compressed (libzip's own default is 9: slower)
        if (zip_set_file_compression(za.get(), at, options.compress ? ZIP_CM_DEFLATE : ZIP_CM_STORE, 6) != 0 ||
            zip_file_set_dostime(za.get(), at, 0, 0x21, 0) != 0 ||   // 1980-01-01 00:00: output is reproducible
            zip_file_set_external_attributes(za.get(), at, 0, ZIP_OPSYS_UNIX, 0100644u << 16) != 0)
            fail("cannot set the attributes of entry '" + member + "'");
    }
    if (zip_close(za.get()) != 0) {
        if (out.failure) std::rethrow_exception(out.failure);
        fail("cannot write the archive");
    }
    za.release();  // zip_close freed it
}

// --- reading ---

struct ZipEntry {
    std::string name;
    zip_uint64_t index = 0;
    uint16_t method = 0;
    bool encrypted = false;
    uint64_t csize = 0, usize = 0;
};

class ZipReader {
public:
    explicit ZipReader(const std::string& path) : path_(path) {
        std::FILE* f = std::fopen(path.c_str(), "rb");
        struct stat st {};
        if (!f || ::fstat(::fileno(f), &st) != 0 || !S_ISREG(st.st_mode)) {
            const int err = !f ? errno : S_ISDIR(st.st_mode) ? EISDIR : errno;
            if (f) std::fclose(f);
            throw NpzError(path, "", std::string("cannot open the file (") + std::strerror(err) + ")");
        }
        size_ = static_cast<uint64_t>(st.st_size);
        zip_error_t error;
        zip_error_init(&error);
        zip_source_t* src = size_ >= 22 ? zip_source_filep_create(f, 0, -1, &error) : nullptr;
        if (!src) std::fclose(f);
        open(src, &error);
    }
    // An archive in memory; `name` stands for the file in messages. `bytes` must outlive the reader.
    ZipReader(const std::string& name, const std::string& bytes) : path_(name), size_(bytes.size()) {
        zip_error_t error;
        zip_error_init(&error);
        open(size_ >= 22 ? zip_source_buffer_create(bytes.data(), bytes.size(), 0, &error) : nullptr, &error);
    }

    uint64_t archive_size() const { return size_; }

    const std::vector<ZipEntry>& entries() const { return entries_; }

    // The uncompressed bytes of an entry; `limit` stops early (no CRC check then) for header peeks.
    std::string data(const ZipEntry& e, uint64_t limit = std::numeric_limits<uint64_t>::max()) {
        if (e.encrypted) throw NpzError(path_, e.name, "entry is encrypted");
        if (e.method != ZIP_CM_STORE && e.method != ZIP_CM_DEFLATE)
            throw NpzError(path_, e.name, "compression method " + std::to_string(e.method) +
                                              " is not supported (stored and deflate only, as numpy writes)");
        if (limit >= e.usize) check_sizes(e);
        if (e.method == ZIP_CM_STORE && e.csize != e.usize)
            throw NpzError(path_, e.name, "stored entry with different compressed and uncompressed sizes");
        zip_file_t* zf = zip_fopen_index(za_.get(), e.index, 0);
        if (!zf) throw NpzError(path_, e.name, zip_error_phrase(zip_get_error(za_.get())));
        auto fail = [&](const std::string& what) {
            zip_fclose(zf);
            throw NpzError(path_, e.name, what);
        };
        // Stored data cannot be longer than the file, so it is allocated at once; inflated output
        // grows with the data actually produced (doubling, up to `want`), so a header that claims
        // a large size for a small stream allocates little.
        const uint64_t want = std::min(limit, e.usize);
        if (e.method == ZIP_CM_STORE && want > size_) fail("entry data runs past the end of the file (truncated archive?)");
        std::string out(e.method == ZIP_CM_STORE ? static_cast<size_t>(want) : 0, '\0');
        uint64_t produced = 0;
        while (produced < want) {
            if (produced == out.size())
                out.resize(static_cast<size_t>(std::min<uint64_t>(want, std::max<uint64_t>(uint64_t{1} << 16, 2 * out.size()))));
            const zip_int64_t n = zip_fread(zf, &out[produced], out.size() - produced);
            if (n < 0) fail(zip_error_phrase(zip_file_get_error(zf)));
            if (n == 0) fail("the data is shorter than the recorded size (archive corrupt)");
            produced += static_cast<uint64_t>(n);
        }
        if (want == e.usize) {  // reading to the end makes libzip check the CRC and the size
            char extra;
            const zip_int64_t n = zip_fread(zf, &extra, 1);
            if (n < 0) fail(zip_error_phrase(zip_file_get_error(zf)));
            if (n > 0) fail("the data is longer than the recorded size (archive corrupt)");
        }
        zip_fclose(zf);
        return out;
    }

    // The per-entry size rules, checked before an entry is unpacked in full.
    void check_sizes(const ZipEntry& e) const {
        if (e.method == ZIP_CM_STORE && e.csize != e.usize)
            throw NpzError(path_, e.name, "stored entry with different compressed and uncompressed sizes");
        // deflate cannot expand data more than ~1032:1, so a larger claimed size is a corrupt or hostile header
        if (e.method == ZIP_CM_DEFLATE && e.usize > e.csize * 1032 + 1024)
            throw NpzError(path_, e.name, "implausible uncompressed size " + std::to_string(e.usize));
        if (e.method == ZIP_CM_DEFLATE && e.usize > kNpzRatioAllowanceBytes && e.usize / kNpzMaxCompressionRatio > e.csize)
            throw NpzError(path_, e.name, "refusing a possible zip bomb: " + std::to_string(e.csize) + " compressed bytes claim to unpack to " +
                                              std::to_string(e.usize) + " (a ratio above " + std::to_string(kNpzMaxCompressionRatio) +
                                              ":1 for an entry over " + std::to_string(kNpzRatioAllowanceBytes >> 20) + " MiB)");
    }

private:
    // Opens the archive from `src` (null when the file is too short to hold an end record or the
    // source could not be made) and reads the directory.
    void open(zip_source_t* src, zip_error_t* error) {
        if (size_ < 22) {
            zip_error_fini(error);
            throw NpzError(path_, "", "not an .npz (zip) archive: the file is only " + std::to_string(size_) + " bytes");
        }
        if (src) za_.reset(zip_open_from_source(src, ZIP_RDONLY, error));
        if (!za_) {
            if (src) zip_source_free(src);
            const std::string why = zip_error_phrase(error);
            zip_error_fini(error);
            throw NpzError(path_, "", why);
        }
        zip_error_fini(error);
        const zip_int64_t n = zip_get_num_entries(za_.get(), 0);
        for (zip_int64_t i = 0; i < n; ++i) {
            zip_stat_t st;
            if (zip_stat_index(za_.get(), static_cast<zip_uint64_t>(i), ZIP_FL_ENC_RAW, &st) != 0)
                throw NpzError(path_, "", "bad central directory entry " + std::to_string(i) + ": " +
                                              zip_error_phrase(zip_get_error(za_.get())));
            ZipEntry e;
            e.index = static_cast<zip_uint64_t>(i);
            e.name = (st.valid & ZIP_STAT_NAME) && st.name ? st.name : "";
            e.method = st.comp_method;
            e.encrypted = st.encryption_method != ZIP_EM_NONE;
            e.csize = st.comp_size;
            e.usize = st.size;
            entries_.push_back(std::move(e));
        }
    }

    std::string path_;
    uint64_t size_ = 0;
    ZipArchive za_;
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

std::string npz_to_bytes(const NpzFile& file, const NpzWriteOptions& options) {
    std::string out;
    write_archive(file, options, [&](uint64_t offset, const char* d, size_t n) {
        if (offset + n > out.size()) out.resize(offset + n);
        std::memcpy(&out[offset], d, n);
    });
    return out;
}

void write_npz(const std::string& path, const NpzFile& file, const NpzWriteOptions& options) {
    try {
        AtomicFile f(path);
        // entries stream to disk one at a time: memory stays at the headers, not the archive's bytes
        write_archive(file, options, [&](uint64_t offset, const char* d, size_t n) { f.write_at(offset, d, n); });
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
