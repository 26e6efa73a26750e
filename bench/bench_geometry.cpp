// FK and encode/decode throughput (frames/s) for 64 x 64 frames, all six representations; JSON.
// The same report as `vmdm bench fk --json`.
#include <cstring>
#include <iostream>

#include "vmdm/bench.h"
#include "vmdm/runtime.h"

int main(int argc, char** argv) {
    for (int i = 1; i < argc; ++i)
        if (!std::strcmp(argv[i], "--help") || !std::strcmp(argv[i], "-h")) {
            std::cout << "bench_geometry: FK and encode/decode throughput (frames/s), 64 x 64 frames, JSON on stdout\n";
            return 0;
        }
    vmdm::configure_runtime();
    std::cout << vmdm::bench_fk().dump(2) << std::endl;
}
