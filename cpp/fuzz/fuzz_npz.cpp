// Fuzz target: the .npz (ZIP, ZIP64, deflate) and .npy readers. Malformed input must throw
// NpzError. An archive that reads is written back and read again: the arrays must come back equal.
#include <cstdint>
#include <stdexcept>
#include <string>

#include "fuzz_support.h"
#include "vmdm/io/npz.h"

namespace {

bool same(const vmdm::NpyArray& a, const vmdm::NpyArray& b) {
    return a.dtype == b.dtype && a.shape == b.shape && a.bytes == b.bytes && a.strings == b.strings;
}

void round_trip(const vmdm::NpzFile& f, bool compress) {
    std::string bytes;
    try {
        bytes = vmdm::npz_to_bytes(f, {compress});
    } catch (const std::invalid_argument&) {
        return;  // a member name that may not be written (path traversal): refused, as it must be
    }
    const vmdm::NpzFile back = vmdm::read_npz_bytes(bytes, "round-trip.npz");
    FUZZ_CHECK(back.names() == f.names());
    for (const auto& name : f.names()) FUZZ_CHECK(same(back.at(name), f.at(name)));
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string bytes(reinterpret_cast<const char*>(data), size);
    try {
        const vmdm::NpyArray a = vmdm::npy_from_bytes(bytes, "fuzz.npy");
        if (a.dtype != vmdm::DType::Unicode) {
            FUZZ_CHECK(a.bytes.size() == static_cast<size_t>(a.size()) * vmdm::dtype_itemsize(a.dtype));
            const vmdm::NpyArray back = vmdm::npy_from_bytes(vmdm::npy_to_bytes(a), "round-trip.npy");
            FUZZ_CHECK(same(a, back));
        }
    } catch (const vmdm::NpzError&) {
    }
    try {
        const auto entries = vmdm::list_npz_bytes(bytes, "fuzz.npz");
        (void)entries;
    } catch (const vmdm::NpzError&) {
    }
    try {
        const vmdm::NpzFile f = vmdm::read_npz_bytes(bytes, "fuzz.npz");
        for (const auto& name : f.names()) {
            const auto& a = f.at(name);
            if (a.dtype == vmdm::DType::Unicode) FUZZ_CHECK(a.strings.size() == static_cast<size_t>(a.size()));
            else FUZZ_CHECK(a.bytes.size() == static_cast<size_t>(a.size()) * vmdm::dtype_itemsize(a.dtype));
        }
        round_trip(f, false);
        round_trip(f, true);
    } catch (const vmdm::NpzError&) {
    }
    return 0;
}
