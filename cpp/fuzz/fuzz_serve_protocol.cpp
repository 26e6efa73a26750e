// Fuzz target: what `vmdm serve` does with a request's body (cpp/cli/serve_protocol.h,
// parse_request): the strings, the octal umask, and the argument and environment counts a client
// controls ("-2" or 2^64 - 1 once wrapped the server's bounds and crashed it). Malformed input
// must give a reason, never an exception or a crash. A request that parses holds what its counts
// say, and encoding it gives a body that parses to the same request.
#include <cstdint>
#include <string>

#include "../cli/serve_protocol.h"
#include "fuzz_support.h"

namespace proto = vmdm::serve_protocol;

namespace {

bool same(const proto::Request& a, const proto::Request& b) {
    return a.identity == b.identity && a.umask == b.umask && a.argv == b.argv && a.env == b.env;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string body(reinterpret_cast<const char*>(data), size);
    proto::Request r;
    const std::string why = proto::parse_request(body, r);
    if (!why.empty()) {
        FUZZ_CHECK(r.argv.empty() && r.env.empty());  // nothing half-filled
        return 0;
    }
    FUZZ_CHECK(r.argv.size() >= 2 && r.umask <= 0777);
    std::size_t fields = 0;
    for (char c : body) fields += c == '\0';
    FUZZ_CHECK(fields == 5 + r.argv.size() + r.env.size());
    for (const auto& e : r.env) FUZZ_CHECK(e.find('=') != std::string::npos && e.find('=') > 0);
    proto::Request again;
    FUZZ_CHECK(proto::parse_request(proto::encode_request(r), again).empty());
    FUZZ_CHECK(same(r, again));
    return 0;
}
