// The bindings that compute with LibTorch give the caching CPU allocator's idle blocks back when
// they return. The allocator keeps freed blocks for reuse within a call (sampling steps, IK
// iterations); between calls a host such as Blender stays open for hours, and the blocks a call to
// fk, foot_lock, retarget or the evaluator left would stay resident (up to min(RAM/4, 4 GiB)).
#pragma once
#include <pybind11/pybind11.h>

#include "vmdm/runtime.h"

namespace vmdm::py_bind {

struct ReleaseIdleMemoryOnReturn {
    ReleaseIdleMemoryOnReturn() = default;
    ReleaseIdleMemoryOnReturn(const ReleaseIdleMemoryOnReturn&) = delete;
    ReleaseIdleMemoryOnReturn& operator=(const ReleaseIdleMemoryOnReturn&) = delete;
    ~ReleaseIdleMemoryOnReturn() { release_cached_memory(); }
};
// Pass as an extra of m.def / .def: the guard lives for the whole call, so every tensor of the
// call is freed (and its block returned) before the destructor runs.
using release_idle_memory = pybind11::call_guard<ReleaseIdleMemoryOnReturn>;

}  // namespace vmdm::py_bind
