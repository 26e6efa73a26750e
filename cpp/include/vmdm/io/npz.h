// NumPy .npy and .npz files, without numpy: the on-disk format of vMDM's motions, training data
// and (later) checkpoints' side files. Plain C++ (no LibTorch).
//
// .npy: format versions 1.0, 2.0 and 3.0 are read; 1.0 is written (2.0 when the header needs it),
// headers padded to 64 bytes as numpy does. dtypes: bool '|b1', uint8 '|u1', int8 '|i1', int16,
// int32, int64, uint16, uint32, uint64, float32, float64 ('<' written; '<', '>', '=' and '|' read),
// and unicode strings '<U{n}' (UTF-32 on disk, UTF-8 in memory). Byte strings '|S{n}' are read
// as strings too. Fortran-ordered arrays are read and turned into C order.
//
// .npz: a zip archive of "<name>.npy" entries, as numpy.savez / savez_compressed write it. The zip
// container is libzip's (reading, writing, CRC-32, deflate, ZIP64); the .npy layer, the limits
// below and the member-name rules are ours. Entries stored or deflate-compressed are read, ZIP64
// included (numpy always writes ZIP64 local headers). Writing stores entries uncompressed by
// default (or deflates them with `compress`, zlib level 6 as numpy), with ZIP64 records where
// libzip needs them (an entry or offset reaching 4 GiB), and atomically: the archive streams to a
// temporary file beside `path` (vmdm/io/atomic_file.h: fsync, rename) which is renamed over it, so
// readers never see a partial file and a failed write leaves an existing file untouched.
//
// Entries numpy can hold but vMDM cannot read (object arrays, which need pickle; structured or
// complex dtypes; zip members that are not .npy) do not stop the archive from opening: they are
// listed in NpzFile::unreadable() and reading one throws NpzError saying why.
//
// Every malformed input (not a zip, truncated, bad CRC, bad .npy header, data size not matching
// the shape, unsupported compression) throws NpzError naming the file and the entry. Memory stays
// bounded by the file: declared sizes are checked against the archive before anything is allocated.
//
// Zip bombs are refused (NpzError "refusing a possible zip bomb ..."), before anything is unpacked:
//  - an entry over kNpzRatioAllowanceBytes (64 MiB) unpacked may be at most kNpzMaxCompressionRatio
//    (200) times its compressed size (real motion data compresses 2-10:1; deflate's own ceiling,
//    ~1032:1, is refused as corrupt for every entry);
//  - the entries read together may unpack to at most 64 MiB + 200 x the archive's size (this also
//    catches several directory entries sharing the same compressed data), and never to more than
//    kNpzMaxTotalBytes (16 GiB).
// Inflated output grows with the data actually produced, so a header that lies costs nothing.
// Zero-width string dtypes ('<U0') with elements are refused (the data size cannot bound them).
//
// Entry names: on write, a name that would escape or misname a file when the archive is unpacked
// is refused (std::invalid_argument, or NpzError from write_npz): empty, "." or "..", or holding
// '/', '\\', ':' or a control character. Reading accepts any name (numpy writes 'a/b.npy' for the key
// "a/b"); vMDM never turns a member name into a file name.
#pragma once
#include <cstdint>
#include <cstring>
#include <map>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

namespace vmdm {

class NpzError : public std::runtime_error {
public:
    // "<file>: entry '<entry>': <what>" (without the entry part when entry is empty).
    NpzError(const std::string& file, const std::string& entry, const std::string& what)
        : std::runtime_error(file + ": " + (entry.empty() ? "" : "entry '" + entry + "': ") + what),
          file_(file), entry_(entry) {}
    const std::string& file() const { return file_; }
    const std::string& entry() const { return entry_; }

private:
    std::string file_, entry_;
};

// Zip-bomb limits (see above).
inline constexpr uint64_t kNpzMaxCompressionRatio = 200;
inline constexpr uint64_t kNpzRatioAllowanceBytes = uint64_t{64} << 20;
inline constexpr uint64_t kNpzMaxTotalBytes = uint64_t{16} << 30;

enum class DType { Bool, UInt8, Int8, Int16, Int32, Int64, UInt16, UInt32, UInt64, Float32, Float64, Unicode };

// Bytes per element on disk (0 for Unicode, whose width depends on the longest string).
size_t dtype_itemsize(DType t);
// numpy-style name: "bool", "uint8", ..., "float64", "str".
std::string dtype_name(DType t);
// numpy's descr of a numeric dtype as written, little-endian ("<f4", "|u1", ...); throws for Unicode.
std::string numeric_descr(DType t);

template <class T> constexpr DType dtype_of();
template <> constexpr DType dtype_of<bool>() { return DType::Bool; }
template <> constexpr DType dtype_of<uint8_t>() { return DType::UInt8; }
template <> constexpr DType dtype_of<int8_t>() { return DType::Int8; }
template <> constexpr DType dtype_of<int16_t>() { return DType::Int16; }
template <> constexpr DType dtype_of<int32_t>() { return DType::Int32; }
template <> constexpr DType dtype_of<int64_t>() { return DType::Int64; }
template <> constexpr DType dtype_of<uint16_t>() { return DType::UInt16; }
template <> constexpr DType dtype_of<uint32_t>() { return DType::UInt32; }
template <> constexpr DType dtype_of<uint64_t>() { return DType::UInt64; }
template <> constexpr DType dtype_of<float>() { return DType::Float32; }
template <> constexpr DType dtype_of<double>() { return DType::Float64; }

// One n-dimensional array. Numeric data is kept as raw little-endian bytes in C order; strings as
// a vector of UTF-8 strings in C order. A 0-d array (numpy scalar) has an empty shape and one element.
struct NpyArray {
    DType dtype = DType::Float64;
    std::vector<int64_t> shape;
    std::vector<uint8_t> bytes;         // numeric dtypes: size() * itemsize bytes
    std::vector<std::string> strings;   // DType::Unicode: size() elements

    int64_t size() const;               // number of elements (product of shape; 1 for 0-d)
    int ndim() const { return static_cast<int>(shape.size()); }
    std::string shape_string() const;   // "(3, 4)", "(3,)", "()"

    // Builders. The value count must equal the product of the shape (std::invalid_argument otherwise).
    template <class T>
    static NpyArray from(std::vector<int64_t> shape, const std::vector<T>& values) {
        NpyArray a = empty(dtype_of<T>(), std::move(shape));
        a.check_count(values.size());
        if constexpr (std::is_same_v<T, bool>) {  // std::vector<bool> is packed: no data()
            for (size_t i = 0; i < values.size(); ++i) a.bytes[i] = values[i] ? 1 : 0;
        } else if (!values.empty()) {
            std::memcpy(a.bytes.data(), values.data(), a.bytes.size());
        }
        return a;
    }
    // Numeric values of any type converted to `dtype` (e.g. doubles stored as float32).
    template <class T>
    static NpyArray convert(DType dtype, std::vector<int64_t> shape, const std::vector<T>& values) {
        NpyArray a = empty(dtype, std::move(shape));
        a.check_count(values.size());
        for (size_t i = 0; i < values.size(); ++i) a.set_number(static_cast<int64_t>(i), static_cast<double>(values[i]));
        return a;
    }
    static NpyArray from_strings(std::vector<int64_t> shape, std::vector<std::string> values);
    static NpyArray scalar(double value, DType dtype = DType::Float64);
    static NpyArray scalar_string(const std::string& value);
    // A zero-filled array (empty strings for Unicode).
    static NpyArray empty(DType dtype, std::vector<int64_t> shape);

    // Typed access: T must be the array's exact dtype (std::invalid_argument otherwise).
    template <class T> const T* data() const { check_type(dtype_of<T>()); return reinterpret_cast<const T*>(bytes.data()); }
    template <class T> T* mutable_data() { check_type(dtype_of<T>()); return reinterpret_cast<T*>(bytes.data()); }
    // Any numeric dtype converted element by element (bool -> 0/1). Throws for strings.
    std::vector<double> to_doubles() const;
    std::vector<int64_t> to_int64s() const;   // integers and bools only; floats throw
    double number(int64_t index) const;
    void set_number(int64_t index, double value);
    // The single string of a 0-d or one-element string array.
    const std::string& string_value() const;
    // The single number of a 0-d or one-element numeric array.
    double scalar_value() const;

private:
    void check_type(DType t) const;
    void check_count(size_t n) const;
};

// An .npz archive in memory: named arrays in insertion order (the order written to the file).
class NpzFile {
public:
    NpzFile() = default;
    explicit NpzFile(std::string source) : source_(std::move(source)) {}

    // Adds or replaces an entry (a replaced entry keeps its position). Names must be non-empty.
    void set(const std::string& name, NpyArray array);
    bool contains(const std::string& name) const;
    // The entry; throws NpzError naming the file and the entries present (or why it is unreadable).
    const NpyArray& at(const std::string& name) const;
    NpyArray& at(const std::string& name);
    const std::vector<std::string>& names() const { return order_; }
    // Entries present in the file that could not be read, with the reason.
    const std::map<std::string, std::string>& unreadable() const { return unreadable_; }
    void mark_unreadable(const std::string& name, const std::string& reason) { unreadable_[name] = reason; }
    const std::string& source() const { return source_; }   // the file read, for messages

private:
    std::string source_ = "<npz>";
    std::vector<std::string> order_;
    std::map<std::string, NpyArray> arrays_;
    std::map<std::string, std::string> unreadable_;
};

// What an archive holds without loading the data (only each entry's .npy header is decoded).
struct NpzEntryInfo {
    std::string name;                 // key, without ".npy"
    std::string descr;                // numpy dtype string, e.g. "<f4" ("" when unreadable)
    std::vector<int64_t> shape;
    bool compressed = false;
    uint64_t compressed_size = 0, uncompressed_size = 0;
    std::string unreadable;           // reason when the entry cannot be read, else empty
};

// --- .npy ---
std::string npy_to_bytes(const NpyArray& array);
// `file` and `entry` name the data in error messages.
NpyArray npy_from_bytes(const std::string& bytes, const std::string& file = "<npy>", const std::string& entry = "");
NpyArray read_npy(const std::string& path);
void write_npy(const std::string& path, const NpyArray& array);   // atomic

// --- .npz ---
struct NpzWriteOptions {
    bool compress = false;   // deflate every entry (as numpy.savez_compressed); stored otherwise
};
// Reads every entry (or only `keys`, which must exist and be readable; an empty list means all,
// with unreadable entries recorded in NpzFile::unreadable() instead of failing).
NpzFile read_npz(const std::string& path, const std::vector<std::string>& keys = {});
std::vector<NpzEntryInfo> list_npz(const std::string& path);
// The same for an archive in memory; `name` stands for the file in messages.
NpzFile read_npz_bytes(const std::string& bytes, const std::string& name = "<npz>", const std::vector<std::string>& keys = {});
std::vector<NpzEntryInfo> list_npz_bytes(const std::string& bytes, const std::string& name = "<npz>");
// Atomic write of every entry of `file` as "<name>.npy". Throws NpzError when the file cannot be written.
void write_npz(const std::string& path, const NpzFile& file, const NpzWriteOptions& options = {});
// The same archive as bytes in memory (the tests and the fuzz target).
std::string npz_to_bytes(const NpzFile& file, const NpzWriteOptions& options = {});

// Writes `bytes` to `path` through a temporary file in the same folder and a rename (atomic on
// POSIX). Throws std::runtime_error naming the path when any step fails.
void write_file_atomic(const std::string& path, const std::string& bytes);

}  // namespace vmdm
