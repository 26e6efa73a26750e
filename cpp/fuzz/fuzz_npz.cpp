// Fuzz target: the .npz (ZIP, ZIP64, deflate) and .npy readers, and the reader of `vmdm sample`'s
// own output on top (first_sample_motion: --keyframes / --source). Malformed input must throw
// NpzError. An archive that reads is written back and read again: the arrays must come back equal.
#include <cstdint>
#include <stdexcept>
#include <string>

#include "fuzz_support.h"
#include "vmdm/data/samples_file.h"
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

// Every archive is also tried as a samples file, whatever its format says (the fuzzer rarely
// spells "vmdm.samples"): what comes back must hold exactly one motion's values.
void samples_motion(const vmdm::NpzFile& f) {
    const vmdm::Motion m = vmdm::first_sample_motion(f);
    FUZZ_CHECK(m.num_frames >= 1 && (m.num_joints == 24 || m.num_joints == 22) && m.fps > 0);
    FUZZ_CHECK(m.poses.size() == static_cast<size_t>(m.num_frames) * m.num_joints * 3);
    FUZZ_CHECK(m.trans.size() == static_cast<size_t>(m.num_frames) * 3);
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
        samples_motion(f);
    } catch (const vmdm::NpzError&) {
    }
    return 0;
}
