// .npy / .npz reading and writing: every dtype, stored and deflated entries, ZIP64, atomic writes,
// and malformed files (each must fail with an NpzError naming the file and, where there is one, the entry).
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>

#include "vmdm/io/npz.h"

using namespace vmdm;
namespace fs = std::filesystem;

namespace {

struct TempDir {
    fs::path path;
    TempDir() {
        path = fs::temp_directory_path() /
               ("vmdm_npz_" + std::string(::testing::UnitTest::GetInstance()->current_test_info()->name()) + "_" +
                std::to_string(std::random_device{}()));
        fs::create_directories(path);
    }
    ~TempDir() { fs::remove_all(path); }
    std::string file(const std::string& name) const { return (path / name).string(); }
};

std::string read_bytes(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    std::ostringstream ss;
    ss << in.rdbuf();
    return ss.str();
}

void write_bytes(const std::string& path, const std::string& bytes) {
    std::ofstream out(path, std::ios::binary);
    out << bytes;
}

NpzFile sample_file() {
    NpzFile f;
    f.set("f32", NpyArray::from<float>({2, 3}, {1.5f, -2.f, 3.25f, 0.f, 1e-8f, 6.f}));
    f.set("f64", NpyArray::from<double>({3}, {1.0 / 3.0, -1e300, 2.5}));
    f.set("i64", NpyArray::from<int64_t>({2}, {-(int64_t(1) << 62), 42}));
    f.set("i32", NpyArray::from<int32_t>({2, 2}, {-7, 0, 7, 2147483647}));
    f.set("u8", NpyArray::from<uint8_t>({4}, {0, 1, 128, 255}));
    f.set("flags", NpyArray::from<bool>({3}, {true, false, true}));
    f.set("fps", NpyArray::scalar(30.0));
    f.set("window", NpyArray::scalar(64, DType::Int64));
    f.set("empty", NpyArray::empty(DType::Float32, {0, 24, 3}));
    f.set("vocab", NpyArray::from_strings({3}, {"walk", "", "caf\xc3\xa9 \xe2\x9c\x93 \xf0\x9f\x8f\x83"}));
    f.set("meta", NpyArray::scalar_string("{\"a\": [1, 2]}"));
    return f;
}

void expect_same(const NpzFile& a, const NpzFile& b) {
    ASSERT_EQ(a.names(), b.names());
    for (const auto& n : a.names()) {
        SCOPED_TRACE(n);
        const auto& x = a.at(n);
        const auto& y = b.at(n);
        EXPECT_EQ(x.dtype, y.dtype);
        EXPECT_EQ(x.shape, y.shape);
        EXPECT_EQ(x.bytes, y.bytes);
        EXPECT_EQ(x.strings, y.strings);
    }
}

// Expects `fn` to throw an NpzError whose message contains every one of `parts`.
template <class Fn>
void expect_npz_error(Fn fn, std::vector<std::string> parts) {
    try {
        fn();
        ADD_FAILURE() << "expected NpzError";
    } catch (const NpzError& e) {
        for (const auto& p : parts) EXPECT_NE(std::string(e.what()).find(p), std::string::npos) << e.what() << " lacks " << p;
    }
}

std::string npy_with_header(const std::string& dict, const std::string& data) {
    std::string h = "\x93NUMPY";
    h.push_back(1);
    h.push_back(0);
    std::string d = dict + "\n";
    h.push_back(static_cast<char>(d.size() & 0xFF));
    h.push_back(static_cast<char>(d.size() >> 8));
    return h + d + data;
}

}  // namespace

TEST(Npz, RoundTripEveryDtypeStoredAndDeflated) {
    TempDir dir;
    NpzFile f = sample_file();
    for (bool compress : {false, true}) {
        std::string path = dir.file(compress ? "c.npz" : "s.npz");
        write_npz(path, f, {compress});
        expect_same(f, read_npz(path));
        for (const auto& e : list_npz(path)) EXPECT_EQ(e.compressed, compress) << e.name;
    }
    // typed accessors
    NpzFile r = read_npz(dir.file("s.npz"));
    EXPECT_EQ(r.at("f32").data<float>()[2], 3.25f);
    EXPECT_EQ(r.at("i64").to_int64s()[0], -(int64_t(1) << 62));
    EXPECT_DOUBLE_EQ(r.at("fps").scalar_value(), 30.0);
    EXPECT_EQ(r.at("meta").string_value(), "{\"a\": [1, 2]}");
    EXPECT_EQ(r.at("vocab").strings[2], "caf\xc3\xa9 \xe2\x9c\x93 \xf0\x9f\x8f\x83");
    EXPECT_THROW(r.at("f32").data<double>(), std::invalid_argument);
}

TEST(Npz, ReadsOnlyRequestedKeysAndNamesMissingOnes) {
    TempDir dir;
    write_npz(dir.file("a.npz"), sample_file());
    NpzFile r = read_npz(dir.file("a.npz"), {"fps", "vocab"});
    EXPECT_EQ(r.names(), (std::vector<std::string>{"fps", "vocab"}));
    expect_npz_error([&] { read_npz(dir.file("a.npz"), {"nope"}); }, {"a.npz", "nope", "f32"});
    expect_npz_error([&] { r.at("poses"); }, {"a.npz", "poses", "fps, vocab"});
}

TEST(Npz, ListShowsShapesWithoutLoading) {
    TempDir dir;
    write_npz(dir.file("a.npz"), sample_file(), {true});
    auto entries = list_npz(dir.file("a.npz"));
    ASSERT_EQ(entries.size(), 11u);
    EXPECT_EQ(entries[0].name, "f32");
    EXPECT_EQ(entries[0].descr, "<f4");
    EXPECT_EQ(entries[0].shape, (std::vector<int64_t>{2, 3}));
    EXPECT_EQ(entries[9].descr, "<U8");  // the longest string has 8 code points
    EXPECT_EQ(entries[6].shape, std::vector<int64_t>{});
}

TEST(Npy, HeaderIsNumpysLayout) {
    std::string b = npy_to_bytes(NpyArray::from<float>({2, 3}, {1, 2, 3, 4, 5, 6}));
    ASSERT_GE(b.size(), 10u);
    EXPECT_EQ(b.substr(0, 6), "\x93NUMPY");
    EXPECT_EQ(b[6], 1);
    size_t header = static_cast<unsigned char>(b[8]) | (static_cast<unsigned char>(b[9]) << 8);
    EXPECT_EQ((10 + header) % 64, 0u);  // data aligned as numpy aligns it
    EXPECT_NE(b.find("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }"), std::string::npos);
    EXPECT_EQ(b[10 + header - 1], '\n');
    EXPECT_EQ(b.size(), 10 + header + 24);
    EXPECT_NE(npy_to_bytes(NpyArray::from<int64_t>({5}, {1, 2, 3, 4, 5})).find("'shape': (5,)"), std::string::npos);
    EXPECT_NE(npy_to_bytes(NpyArray::scalar(1.0)).find("'shape': ()"), std::string::npos);
}

TEST(Npy, ReadsFortranOrderBigEndianAndByteStrings) {
    // 2 x 3 int32 in Fortran order: column-major 1 4 2 5 3 6 -> C order 1 2 3 4 5 6
    std::string data;
    for (int v : {1, 4, 2, 5, 3, 6}) data.append(reinterpret_cast<const char*>(&v), 4);
    auto a = npy_from_bytes(npy_with_header("{'descr': '<i4', 'fortran_order': True, 'shape': (2, 3), }", data));
    EXPECT_EQ(a.to_int64s(), (std::vector<int64_t>{1, 2, 3, 4, 5, 6}));
    // big-endian float64 1.5
    std::string be = {'\x3f', '\xf8', 0, 0, 0, 0, 0, 0};
    auto b = npy_from_bytes(npy_with_header("{'descr': '>f8', 'fortran_order': False, 'shape': (1,), }", be));
    EXPECT_DOUBLE_EQ(b.to_doubles()[0], 1.5);
    auto s = npy_from_bytes(npy_with_header("{'descr': '|S3', 'fortran_order': False, 'shape': (2,), }", std::string("ab\0xyz", 6)));
    EXPECT_EQ(s.strings, (std::vector<std::string>{"ab", "xyz"}));
}

TEST(Npy, MalformedHeadersAreClearErrors) {
    const std::string f = "file.npz", e = "poses.npy";
    std::string ok_data(24, '\0');
    expect_npz_error([&] { npy_from_bytes("NOTNUMPY....", f, e); }, {f, e, "magic"});
    expect_npz_error([&] { npy_from_bytes("\x93NUMPY", f, e); }, {f, e, "truncated"});
    expect_npz_error([&] { npy_from_bytes(npy_with_header("{'descr': '<f4', 'shape': (2, 3), }", ok_data), f, e); }, {f, e, "fortran_order"});
    expect_npz_error([&] { npy_from_bytes(npy_with_header("{'descr': '<f4', 'fortran_order': False, 'shape': (2, x), }", ok_data), f, e); },
                     {f, e, "shape"});
    expect_npz_error([&] { npy_from_bytes(npy_with_header("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 4), }", ok_data), f, e); },
                     {f, e, "needs 32 bytes", "has 24"});
    expect_npz_error([&] { npy_from_bytes(npy_with_header("{'descr': '<f4', 'fortran_order': False, 'shape': (99999999999, 99999999999), }", ok_data), f, e); },
                     {f, e, "too large"});
    expect_npz_error([&] { npy_from_bytes(npy_with_header("{'descr': '|O', 'fortran_order': False, 'shape': (1,), }", "x"), f, e); },
                     {f, e, "object", "pickle"});
    expect_npz_error([&] { npy_from_bytes(npy_with_header("{'descr': '<c16', 'fortran_order': False, 'shape': (1,), }", ok_data), f, e); },
                     {f, e, "<c16"});
    std::string v9 = npy_to_bytes(NpyArray::scalar(1.0));
    v9[6] = 9;
    expect_npz_error([&] { npy_from_bytes(v9, f, e); }, {f, e, "version 9"});
}

TEST(Npz, Zip64RecordsAreReadBack) {
    // numpy's files (ZIP64 local headers), and one with every ZIP64 record a file over 4 GiB has
    // (64-bit directory fields, ZIP64 end record and locator): seeds of the fuzz corpus, written by
    // cpp/fuzz/make_corpus.py with Python's zipfile
    const std::string corpus = std::string(VMDM_SOURCE_DIR) + "/cpp/fuzz/corpus/npz/";
    const std::string full = read_bytes(corpus + "zip64_full.npz");
    ASSERT_NE(full.find(std::string("PK\x06\x06", 4)), std::string::npos) << "the seed lacks a ZIP64 end record";
    const NpzFile f = read_npz(corpus + "zip64_full.npz");
    EXPECT_EQ(f.at("poses").shape, (std::vector<int64_t>{2, 3}));
    EXPECT_EQ(f.at("poses").to_doubles(), (std::vector<double>{0, 1, 2, 3, 4, 5}));
    EXPECT_EQ(f.at("name").string_value(), "walk");
    EXPECT_EQ(list_npz(corpus + "zip64_full.npz").size(), 2u);
    EXPECT_EQ(read_npz(corpus + "zip64.npz").at("big").size(), 8);
}

TEST(Npz, CorruptDataFailsTheCrcCheck) {
    TempDir dir;
    NpzFile f;
    f.set("poses", NpyArray::from<float>({4}, {1, 2, 3, 4}));
    std::string bytes = npz_to_bytes(f);
    std::string marker(reinterpret_cast<const char*>(f.at("poses").bytes.data()), 16);
    size_t at = bytes.find(marker);
    ASSERT_NE(at, std::string::npos);
    bytes[at + 5] ^= 0x40;
    write_bytes(dir.file("bad.npz"), bytes);
    expect_npz_error([&] { read_npz(dir.file("bad.npz")); }, {"bad.npz", "poses.npy", "CRC"});

    // a corrupt deflate stream: either zlib or the CRC must notice
    std::string packed = npz_to_bytes(sample_file(), {true});
    for (size_t i = 40; i < 50; ++i) packed[i] = static_cast<char>(packed[i] ^ 0x5A);
    write_bytes(dir.file("badz.npz"), packed);
    expect_npz_error([&] { read_npz(dir.file("badz.npz")); }, {"badz.npz", "f32.npy"});
}

TEST(Npz, EveryTruncationIsAnErrorNotACrash) {
    TempDir dir;
    for (bool compress : {false, true}) {
        std::string bytes = npz_to_bytes(sample_file(), {compress});
        for (size_t n = 0; n < bytes.size(); n += (n < 64 ? 1 : 7)) {
            write_bytes(dir.file("t.npz"), bytes.substr(0, n));
            EXPECT_THROW(read_npz(dir.file("t.npz")), NpzError) << n;
        }
    }
}

TEST(Npz, NotAZipAndMissingFiles) {
    TempDir dir;
    write_bytes(dir.file("text.npz"), std::string(200, 'x'));
    expect_npz_error([&] { read_npz(dir.file("text.npz")); }, {"text.npz", "not an .npz"});
    expect_npz_error([&] { read_npz(dir.file("none.npz")); }, {"none.npz", "cannot open"});
    write_bytes(dir.file("tiny.npz"), "PK");
    expect_npz_error([&] { read_npz(dir.file("tiny.npz")); }, {"tiny.npz"});
}

TEST(Npz, ImplausibleSizesAreRejectedBeforeAllocating) {
    TempDir dir;
    std::string bytes = npz_to_bytes(sample_file(), {true});
    // patch the first central-directory entry's uncompressed size to 3.9 GB
    size_t cd = bytes.find(std::string("PK\x01\x02", 4));
    ASSERT_NE(cd, std::string::npos);
    uint32_t huge = 0xE8000000u;
    std::memcpy(&bytes[cd + 24], &huge, 4);
    write_bytes(dir.file("huge.npz"), bytes);
    expect_npz_error([&] { read_npz(dir.file("huge.npz")); }, {"huge.npz", "f32.npy", "implausible"});
}

TEST(Npz, WritesAtomically) {
    TempDir dir;
    std::string path = dir.file("data.npz");
    write_npz(path, sample_file());
    NpzFile small;
    small.set("x", NpyArray::scalar(1.0));
    write_npz(path, small);  // replaces
    EXPECT_EQ(read_npz(path).names(), std::vector<std::string>{"x"});
    // a write that fails halfway (an invalid UTF-8 string is found while encoding) leaves the old file
    NpzFile bad = sample_file();
    NpyArray s = NpyArray::empty(DType::Unicode, {1});
    s.strings[0] = "\xff\xfe";
    bad.set("zzz_bad", s);
    EXPECT_THROW(write_npz(path, bad), NpzError);
    EXPECT_EQ(read_npz(path).names(), std::vector<std::string>{"x"});
    int files = 0;
    for (const auto& e : fs::directory_iterator(dir.path)) files += e.is_regular_file();
    EXPECT_EQ(files, 1) << "temporary files were left behind";
    expect_npz_error([&] { write_npz(dir.file("no/such/dir/x.npz"), small); }, {"no/such/dir/x.npz"});
}

TEST(Npy, WriteAndReadFile) {
    TempDir dir;
    auto a = NpyArray::convert(DType::Float32, {2, 2}, std::vector<double>{1, 2, 3, 4});
    write_npy(dir.file("a.npy"), a);
    auto b = read_npy(dir.file("a.npy"));
    EXPECT_EQ(b.dtype, DType::Float32);
    EXPECT_EQ(b.to_doubles(), (std::vector<double>{1, 2, 3, 4}));
    EXPECT_THROW(NpyArray::from<float>({3}, {1.f, 2.f}), std::invalid_argument);
    EXPECT_THROW(NpyArray::from_strings({1}, {"\xc3"}), std::invalid_argument);  // truncated UTF-8
}

// ---- archive safety and size limits (issue 13) ----

namespace {
uint32_t le32(const std::string& s, size_t at) {
    uint32_t v;
    std::memcpy(&v, s.data() + at, 4);
    return v;
}
void set16(std::string& s, size_t at, uint16_t v) { std::memcpy(&s[at], &v, 2); }
void set32(std::string& s, size_t at, uint32_t v) { std::memcpy(&s[at], &v, 4); }
}  // namespace

TEST(NpzSafety, ZipBombIsRefusedByRatio) {
    TempDir dir;
    NpzFile f;
    f.set("zeros", NpyArray::empty(DType::UInt8, {100 << 20}));  // 100 MiB of zeros deflate to ~100 kB
    const std::string bytes = npz_to_bytes(f, {true});
    ASSERT_LT(bytes.size(), size_t{1} << 20);
    write_bytes(dir.file("bomb.npz"), bytes);
    expect_npz_error([&] { read_npz(dir.file("bomb.npz")); }, {"bomb.npz", "zeros.npy", "zip bomb", "200:1"});
    expect_npz_error([&] { read_npz_bytes(bytes, "mem.npz"); }, {"mem.npz", "zip bomb"});
    // listing reads only the header: still allowed, and it shows the claimed size
    const auto entries = list_npz(dir.file("bomb.npz"));
    ASSERT_EQ(entries.size(), 1u);
    EXPECT_EQ(entries[0].uncompressed_size, (uint64_t{100} << 20) + 128);  // data + .npy header
    // the same data under the limit reads
    NpzFile small;
    small.set("zeros", NpyArray::empty(DType::UInt8, {8 << 20}));
    EXPECT_EQ(read_npz_bytes(npz_to_bytes(small, {true})).at("zeros").size(), 8 << 20);
}

TEST(NpzSafety, ZipBombOfSharedDataIsRefusedByTotalSize) {
    // One deflated 1 MiB entry, then 100 central-directory entries that all point at its data:
    // 100 MiB from a ~7 kB archive, each entry on its own within the per-entry ratio.
    NpzFile f;
    f.set("aa", NpyArray::empty(DType::UInt8, {1 << 20}));
    const std::string one = npz_to_bytes(f, {true});
    const size_t eocd = one.size() - 22;
    ASSERT_EQ(le32(one, eocd), 0x06054b50u);
    const uint32_t cd_offset = le32(one, eocd + 16), cd_size = le32(one, eocd + 12);
    const std::string entry = one.substr(cd_offset, cd_size);
    ASSERT_EQ(entry.size(), 46u + 6u);  // "aa.npy", no extra field
    std::string bomb = one.substr(0, cd_offset);
    const int n = 100;
    for (int i = 0; i < n; ++i) {
        std::string e = entry;
        e[46] = static_cast<char>('a' + i / 26);
        e[47] = static_cast<char>('a' + i % 26);
        bomb += e;
    }
    std::string tail = one.substr(eocd);
    set16(tail, 8, n);
    set16(tail, 10, n);
    set32(tail, 12, static_cast<uint32_t>(n * entry.size()));
    bomb += tail;
    expect_npz_error([&] { read_npz_bytes(bomb, "shared.npz"); }, {"shared.npz", "zip bomb", "104870400"});
    // one of the entries alone is fine: the limit is on what is unpacked
    EXPECT_EQ(read_npz_bytes(bomb, "shared.npz", {"ab"}).at("ab").size(), 1 << 20);
    EXPECT_EQ(list_npz_bytes(bomb).size(), size_t(n));
}

TEST(NpzSafety, MemberNamesCannotEscapeOnWrite) {
    TempDir dir;
    for (const std::string bad : {"../evil", "a/b", "/abs", "..", ".", "c:\\x", "x\\y", "C:evil", "new\nline", ""}) {
        NpzFile f;
        if (bad.empty()) continue;  // NpzFile::set refuses empty names itself
        f.set(bad, NpyArray::scalar(1.0));
        EXPECT_THROW(npz_to_bytes(f), std::invalid_argument) << bad;
        const std::string path = dir.file("out.npz");
        try {
            write_npz(path, f);
            ADD_FAILURE() << "wrote an entry named '" << bad << "'";
        } catch (const NpzError& e) {
            EXPECT_NE(std::string(e.what()).find("out.npz"), std::string::npos) << e.what();
            EXPECT_NE(std::string(e.what()).find("entry name"), std::string::npos) << e.what();
        }
        EXPECT_FALSE(fs::exists(path)) << bad;
    }
    NpzFile ok;
    ok.set("label_style-2.v1", NpyArray::scalar(1.0));
    write_npz(dir.file("ok.npz"), ok);
    EXPECT_EQ(read_npz(dir.file("ok.npz")).names(), std::vector<std::string>{"label_style-2.v1"});
}

TEST(NpzSafety, ZeroWidthStringsCannotClaimElements) {
    // Regression: '<U0' has no bytes per element, so the data size (0) matched any shape and the
    // reader allocated one string per claimed element (10^12 here).
    std::string dict = "{'descr': '<U0', 'fortran_order': False, 'shape': (1000000000000,), }";
    dict.resize(117, ' ');
    dict += '\n';
    std::string npy = std::string("\x93NUMPY\x01\x00", 8);
    npy += static_cast<char>(dict.size() & 0xFF);
    npy += static_cast<char>(dict.size() >> 8);
    npy += dict;
    expect_npz_error([&] { npy_from_bytes(npy, "u0.npy"); }, {"u0.npy", "zero width"});
    // an empty '<U0' array is fine
    std::string empty = npy;
    const size_t at = empty.find("1000000000000");
    empty.replace(at, 13, "0            ");
    EXPECT_EQ(npy_from_bytes(empty, "u0.npy").size(), 0);
}

TEST(NpzSafety, HugeHeadersGiveShortMessages) {
    std::string dict = "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), 'junk" + std::string(200000, 'x') + "': 1}";
    dict += '\n';
    std::string npy = std::string("\x93NUMPY\x02\x00", 8);
    const uint32_t len = static_cast<uint32_t>(dict.size());
    npy.append(reinterpret_cast<const char*>(&len), 4);
    npy += dict + std::string(8, '\0');
    try {
        npy_from_bytes(npy, "junk.npy");
        FAIL() << "a header with an unknown key was read";
    } catch (const NpzError& e) {
        EXPECT_LT(std::string(e.what()).size(), 600u) << "message of " << std::string(e.what()).size() << " bytes";
        EXPECT_NE(std::string(e.what()).find("unknown header key"), std::string::npos);
    }
}

TEST(NpzSafety, MemoryReadersMatchTheFileReaders) {
    TempDir dir;
    const NpzFile f = sample_file();
    for (bool compress : {false, true}) {
        const std::string bytes = npz_to_bytes(f, {compress});
        write_bytes(dir.file("s.npz"), bytes);
        const NpzFile a = read_npz(dir.file("s.npz")), b = read_npz_bytes(bytes, "s.npz");
        ASSERT_EQ(a.names(), b.names());
        for (const auto& name : a.names()) {
            EXPECT_EQ(a.at(name).bytes, b.at(name).bytes) << name;
            EXPECT_EQ(a.at(name).strings, b.at(name).strings) << name;
        }
        EXPECT_EQ(list_npz(dir.file("s.npz")).size(), list_npz_bytes(bytes).size());
    }
}
