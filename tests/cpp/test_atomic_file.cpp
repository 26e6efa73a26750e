// The one atomic-write helper: complete files or none, unique temporary names, nothing left behind.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>
#include <vector>

#include "vmdm/io/atomic_file.h"

namespace fs = std::filesystem;

namespace {
std::string slurp(const fs::path& p) {
    std::ifstream in(p, std::ios::binary);
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
}

size_t entries(const fs::path& dir) {
    size_t n = 0;
    for ([[maybe_unused]] const auto& e : fs::directory_iterator(dir)) ++n;
    return n;
}
}  // namespace

TEST(AtomicFile, ConcurrentWritersNeverMixOrLeaveTemporaries) {
    const auto dir = fs::temp_directory_path() / "vmdm_test_atomic";
    fs::remove_all(dir);
    fs::create_directories(dir);
    const auto target = (dir / "out.bin").string();
    // 8 writers, 20 times each, each a 256 KiB file of its own byte: the target is always one
    // writer's whole file (the old fixed PATH.tmp made two writers interleave in one file).
    std::vector<std::thread> writers;
    for (int w = 0; w < 8; ++w)
        writers.emplace_back([&, w] {
            const std::string content(256 * 1024, static_cast<char>('a' + w));
            for (int i = 0; i < 20; ++i) {
                vmdm::AtomicFile f(target);
                f.write(content.data(), content.size() / 2);
                f.write(content.data(), content.size() - content.size() / 2);
                f.commit();
            }
        });
    for (auto& t : writers) t.join();
    const auto got = slurp(target);
    ASSERT_EQ(got.size(), 256u * 1024);
    EXPECT_EQ(got.find_first_not_of(got[0]), std::string::npos);
    EXPECT_EQ(entries(dir), 1u);  // no temporary file left
    fs::remove_all(dir);
}

TEST(AtomicFile, FailedWriteKeepsTheOldFile) {
    const auto dir = fs::temp_directory_path() / "vmdm_test_atomic_fail";
    fs::remove_all(dir);
    fs::create_directories(dir);
    const auto target = (dir / "model.pt").string();
    vmdm::write_file_atomically(target, [](const std::string& tmp) { std::ofstream(tmp) << "version 1"; });
    EXPECT_EQ(slurp(target), "version 1");
    EXPECT_THROW(vmdm::write_file_atomically(target,
                                             [](const std::string& tmp) {
                                                 std::ofstream(tmp) << "half of version 2";
                                                 throw std::runtime_error("disk full");
                                             }),
                 std::runtime_error);
    EXPECT_EQ(slurp(target), "version 1");
    EXPECT_EQ(entries(dir), 1u);
    // an unwritable place is an error naming the target
    try {
        vmdm::AtomicFile f((dir / "no" / "such" / "folder.npz").string());
        FAIL() << "expected an error";
    } catch (const std::runtime_error& e) {
        EXPECT_NE(std::string(e.what()).find("folder.npz"), std::string::npos) << e.what();
    }
    fs::remove_all(dir);
}
