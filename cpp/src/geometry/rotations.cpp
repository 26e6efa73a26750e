#include "vmdm/geometry/rotations.h"

#include <sstream>
#include <stdexcept>

namespace vmdm {
namespace detail {

std::string shape_string(at::IntArrayRef shape) {
    std::ostringstream s;
    s << "(";
    for (size_t i = 0; i < shape.size(); ++i) s << (i ? ", " : "") << shape[i];
    if (shape.size() == 1) s << ",";
    s << ")";
    return s.str();
}

void check_rotation_input(const at::Tensor& x, at::IntArrayRef trailing, const char* function) {
    std::string expected = "(...";
    for (auto d : trailing) expected += d < 0 ? std::string(", J") : ", " + std::to_string(d);
    expected += ")";
    if (!x.defined()) throw std::invalid_argument(std::string(function) + ": expected a tensor of shape " + expected);
    if (x.scalar_type() != at::kFloat && x.scalar_type() != at::kDouble)
        throw std::invalid_argument(std::string(function) + ": expected float32 or float64, got " +
                                    std::string(c10::toString(x.scalar_type())));
    bool ok = x.dim() >= static_cast<int64_t>(trailing.size());
    for (size_t i = 0; ok && i < trailing.size(); ++i)
        ok = trailing[i] < 0 || x.size(x.dim() - trailing.size() + i) == trailing[i];
    if (!ok)
        throw std::invalid_argument(std::string(function) + ": expected shape " + expected + ", got " +
                                    shape_string(x.sizes()));
}

}  // namespace detail

namespace {
using detail::check_rotation_input;

// sqrt that is 0 (with zero gradient) for x <= 0, so unused branches never produce inf/NaN.
at::Tensor safe_sqrt(const at::Tensor& x) {
    auto positive = x > 0;
    return at::where(positive, at::sqrt(at::where(positive, x, at::ones_like(x))), at::zeros_like(x));
}

// sin(x)/x from x^2, with a Taylor series near 0 so value and gradient are exact there.
at::Tensor sinc_from_squared(const at::Tensor& x2) {
    auto small = x2 < 1e-6;
    auto safe_x = at::sqrt(at::where(small, at::ones_like(x2), x2));
    auto taylor = 1.0 - x2 / 6.0 + x2 * x2 / 120.0;
    return at::where(small, taylor, at::sin(safe_x) / safe_x);
}

at::Tensor cross3(const at::Tensor& a, const at::Tensor& b) { return at::linalg_cross(a, b, -1); }

at::Tensor normalize(const at::Tensor& v, double eps = 1e-12) {
    return v / at::clamp_min(at::linalg_vector_norm(v, 2, {-1}, true), eps);
}
}  // namespace

std::vector<int64_t> rotation_shape(RotationFormat f) {
    switch (f) {
        case RotationFormat::AxisAngle: return {3};
        case RotationFormat::Quaternion: return {4};
        case RotationFormat::Rotation6D: return {6};
        case RotationFormat::Matrix: return {3, 3};
        case RotationFormat::EulerXYZ: return {3};
    }
    return {};
}

std::string rotation_format_name(RotationFormat f) {
    switch (f) {
        case RotationFormat::AxisAngle: return "axis_angle";
        case RotationFormat::Quaternion: return "quaternion";
        case RotationFormat::Rotation6D: return "rotation_6d";
        case RotationFormat::Matrix: return "matrix";
        case RotationFormat::EulerXYZ: return "euler_xyz";
    }
    return "";
}

RotationFormat rotation_format_from_name(const std::string& name) {
    for (auto f : {RotationFormat::AxisAngle, RotationFormat::Quaternion, RotationFormat::Rotation6D,
                   RotationFormat::Matrix, RotationFormat::EulerXYZ})
        if (rotation_format_name(f) == name) return f;
    throw std::invalid_argument("unknown rotation format '" + name +
                                "'; expected one of axis_angle, quaternion, rotation_6d, matrix, euler_xyz");
}

at::Tensor axis_angle_to_matrix(const at::Tensor& aa) {
    check_rotation_input(aa, {3}, "axis_angle_to_matrix");
    // Rodrigues: R = I + a K + b K^2 with a = sin(t)/t, b = (1 - cos t)/t^2 = sinc(t/2)^2 / 2.
    auto th2 = (aa * aa).sum(-1, true);
    auto a = sinc_from_squared(th2);
    auto half = sinc_from_squared(th2 / 4.0);
    auto b = 0.5 * half * half;
    auto x = aa.select(-1, 0), y = aa.select(-1, 1), z = aa.select(-1, 2);
    auto zero = at::zeros_like(x);
    auto K = at::stack({zero, -z, y, z, zero, -x, -y, x, zero}, -1).unflatten(-1, {3, 3});
    auto eye = at::eye(3, aa.options()).expand(K.sizes());
    return eye + a.unsqueeze(-1) * K + b.unsqueeze(-1) * at::matmul(K, K);
}

at::Tensor axis_angle_to_quaternion(const at::Tensor& aa) {
    check_rotation_input(aa, {3}, "axis_angle_to_quaternion");
    auto th2 = (aa * aa).sum(-1, true);
    auto small = th2 < 1e-6;
    auto th = at::sqrt(at::where(small, at::ones_like(th2), th2));
    auto w = at::where(small, 1.0 - th2 / 8.0 + th2 * th2 / 384.0, at::cos(th / 2.0));
    auto xyz = aa * (0.5 * sinc_from_squared(th2 / 4.0));
    auto q = at::cat({w, xyz}, -1);
    return at::where(w < 0, -q, q);  // |angle| > pi gives cos(angle/2) < 0: the same rotation with w >= 0
}

at::Tensor quaternion_normalize(const at::Tensor& q) {
    check_rotation_input(q, {4}, "quaternion_normalize");
    return normalize(q);
}

at::Tensor quaternion_to_axis_angle(const at::Tensor& quaternion) {
    check_rotation_input(quaternion, {4}, "quaternion_to_axis_angle");
    // Scaled by its largest entry first, so entries near 1e300 or 1e-300 neither overflow nor
    // underflow in the norm; the zero quaternion (no rotation) maps to the identity, not NaN.
    auto scale = quaternion.abs().amax(-1, true);
    auto none = scale == 0;
    auto q = normalize(quaternion / at::where(none, at::ones_like(scale), scale));
    auto identity = at::zeros_like(q);
    identity.select(-1, 0).fill_(1.0);
    q = at::where(none, identity, q);
    q = at::where(q.narrow(-1, 0, 1) < 0, -q, q);  // w >= 0: angle in [0, pi]
    auto w = q.narrow(-1, 0, 1);
    auto v = q.narrow(-1, 1, 3);
    auto s2 = (v * v).sum(-1, true);
    auto small = s2 < 1e-8;
    auto s = at::sqrt(at::where(small, at::ones_like(s2), s2));
    // angle / sin(angle/2) = 2 atan2(s, w) / s; near s = 0 (then w ~ 1) its series is 2/w - 2 s^2 / (3 w^3).
    auto safe_w = at::where(small, w, at::ones_like(w));
    auto taylor = 2.0 / safe_w - 2.0 * s2 / (3.0 * safe_w * safe_w * safe_w);
    auto factor = at::where(small, taylor, 2.0 * at::atan2(s, w) / s);
    return v * factor;
}

at::Tensor quaternion_to_matrix(const at::Tensor& quaternion) {
    check_rotation_input(quaternion, {4}, "quaternion_to_matrix");
    auto q = normalize(quaternion);
    auto w = q.select(-1, 0), x = q.select(-1, 1), y = q.select(-1, 2), z = q.select(-1, 3);
    auto m = at::stack({1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)},
                       -1);
    return m.unflatten(-1, {3, 3});
}

at::Tensor matrix_to_quaternion(const at::Tensor& matrix) {
    check_rotation_input(matrix, {3, 3}, "matrix_to_quaternion");
    auto m = matrix.flatten(-2);
    auto m00 = m.select(-1, 0), m01 = m.select(-1, 1), m02 = m.select(-1, 2);
    auto m10 = m.select(-1, 3), m11 = m.select(-1, 4), m12 = m.select(-1, 5);
    auto m20 = m.select(-1, 6), m21 = m.select(-1, 7), m22 = m.select(-1, 8);
    // 2|w|, 2|x|, 2|y|, 2|z| from the diagonal; each gives a candidate quaternion, and the one with the
    // largest magnitude (always >= 1) is well conditioned (Shepperd's method).
    auto mag = safe_sqrt(at::stack({1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                                    1 - m00 + m11 - m22, 1 - m00 - m11 + m22}, -1));
    auto c0 = at::stack({mag.select(-1, 0).square(), m21 - m12, m02 - m20, m10 - m01}, -1);
    auto c1 = at::stack({m21 - m12, mag.select(-1, 1).square(), m10 + m01, m02 + m20}, -1);
    auto c2 = at::stack({m02 - m20, m10 + m01, mag.select(-1, 2).square(), m12 + m21}, -1);
    auto c3 = at::stack({m10 - m01, m20 + m02, m21 + m12, mag.select(-1, 3).square()}, -1);
    auto candidates = at::stack({c0, c1, c2, c3}, -2);                          // (..., 4, 4)
    candidates = candidates / (2.0 * at::clamp_min(mag, 0.1)).unsqueeze(-1);  // divide each row by 2 * mag
    std::vector<int64_t> idx_shape(candidates.sizes().begin(), candidates.sizes().end());
    idx_shape[idx_shape.size() - 2] = 1;
    auto q = candidates.gather(-2, mag.argmax(-1, true).unsqueeze(-1).expand(idx_shape)).squeeze(-2);
    q = normalize(q);
    return at::where(q.narrow(-1, 0, 1) < 0, -q, q);
}

at::Tensor matrix_to_axis_angle(const at::Tensor& matrix) {
    check_rotation_input(matrix, {3, 3}, "matrix_to_axis_angle");
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix));
}

at::Tensor rotation_6d_to_matrix(const at::Tensor& d6) {
    check_rotation_input(d6, {6}, "rotation_6d_to_matrix");
    auto a1 = d6.narrow(-1, 0, 3), a2 = d6.narrow(-1, 3, 3);
    auto b1 = normalize(a1);
    auto b2 = normalize(a2 - (b1 * a2).sum(-1, true) * b1);
    auto b3 = cross3(b1, b2);
    return at::stack({b1, b2, b3}, -2);
}

at::Tensor matrix_to_rotation_6d(const at::Tensor& matrix) {
    check_rotation_input(matrix, {3, 3}, "matrix_to_rotation_6d");
    return matrix.narrow(-2, 0, 2).flatten(-2);
}

at::Tensor euler_xyz_to_matrix(const at::Tensor& euler) {
    check_rotation_input(euler, {3}, "euler_xyz_to_matrix");
    auto cx = at::cos(euler.select(-1, 0)), sx = at::sin(euler.select(-1, 0));
    auto cy = at::cos(euler.select(-1, 1)), sy = at::sin(euler.select(-1, 1));
    auto cz = at::cos(euler.select(-1, 2)), sz = at::sin(euler.select(-1, 2));
    // Rz(z) Ry(y) Rx(x), written out.
    auto m = at::stack({cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx,
                        sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx,
                        -sy, cy * sx, cy * cx},
                       -1);
    return m.unflatten(-1, {3, 3});
}

at::Tensor matrix_to_euler_xyz(const at::Tensor& matrix) {
    check_rotation_input(matrix, {3, 3}, "matrix_to_euler_xyz");
    auto m = matrix.flatten(-2);
    auto m00 = m.select(-1, 0), m01 = m.select(-1, 1), m02 = m.select(-1, 2);
    auto m10 = m.select(-1, 3), m11 = m.select(-1, 4), m12 = m.select(-1, 5);
    auto m20 = m.select(-1, 6), m21 = m.select(-1, 7), m22 = m.select(-1, 8);
    // x from the last row (cos y * (sin x, cos x)); at gimbal lock that row vanishes and x = 0.
    auto r2 = m21 * m21 + m22 * m22;
    auto locked = r2 < 1e-20;
    auto x = at::where(locked, at::zeros_like(m21),
                       at::atan2(at::where(locked, at::zeros_like(m21), m21), at::where(locked, at::ones_like(m22), m22)));
    auto y = at::atan2(-m20, safe_sqrt(m00 * m00 + m10 * m10));
    // z from R Rx(x)^T = Rz Ry, whose middle column is (-sin z, cos z, 0): well conditioned for any y,
    // and consistent with the x just chosen even near gimbal lock.
    auto cx = at::cos(x), sx = at::sin(x);
    auto z = at::atan2(sx * m02 - cx * m01, cx * m11 - sx * m12);
    return at::stack({x, y, z}, -1);
}

at::Tensor axis_angle_to_rotation_6d(const at::Tensor& x) { return matrix_to_rotation_6d(axis_angle_to_matrix(x)); }
at::Tensor axis_angle_to_euler_xyz(const at::Tensor& x) { return matrix_to_euler_xyz(axis_angle_to_matrix(x)); }
at::Tensor quaternion_to_rotation_6d(const at::Tensor& x) { return matrix_to_rotation_6d(quaternion_to_matrix(x)); }
at::Tensor quaternion_to_euler_xyz(const at::Tensor& x) { return matrix_to_euler_xyz(quaternion_to_matrix(x)); }
at::Tensor rotation_6d_to_axis_angle(const at::Tensor& x) { return matrix_to_axis_angle(rotation_6d_to_matrix(x)); }
at::Tensor rotation_6d_to_quaternion(const at::Tensor& x) { return matrix_to_quaternion(rotation_6d_to_matrix(x)); }
at::Tensor rotation_6d_to_euler_xyz(const at::Tensor& x) { return matrix_to_euler_xyz(rotation_6d_to_matrix(x)); }
at::Tensor euler_xyz_to_axis_angle(const at::Tensor& x) { return matrix_to_axis_angle(euler_xyz_to_matrix(x)); }
at::Tensor euler_xyz_to_quaternion(const at::Tensor& x) { return matrix_to_quaternion(euler_xyz_to_matrix(x)); }
at::Tensor euler_xyz_to_rotation_6d(const at::Tensor& x) { return matrix_to_rotation_6d(euler_xyz_to_matrix(x)); }

namespace {
at::Tensor to_matrix(const at::Tensor& x, RotationFormat from) {
    switch (from) {
        case RotationFormat::AxisAngle: return axis_angle_to_matrix(x);
        case RotationFormat::Quaternion: return quaternion_to_matrix(x);
        case RotationFormat::Rotation6D: return rotation_6d_to_matrix(x);
        case RotationFormat::Matrix: check_rotation_input(x, {3, 3}, "convert_rotation"); return x;
        case RotationFormat::EulerXYZ: return euler_xyz_to_matrix(x);
    }
    return x;
}
}  // namespace

at::Tensor convert_rotation(const at::Tensor& x, RotationFormat from, RotationFormat to) {
    if (from == to) {
        check_rotation_input(x, rotation_shape(from), "convert_rotation");
        return x;
    }
    // Direct quaternion <-> axis-angle paths avoid a detour through the matrix.
    if (from == RotationFormat::AxisAngle && to == RotationFormat::Quaternion) return axis_angle_to_quaternion(x);
    if (from == RotationFormat::Quaternion && to == RotationFormat::AxisAngle) return quaternion_to_axis_angle(x);
    auto m = to_matrix(x, from);
    switch (to) {
        case RotationFormat::AxisAngle: return matrix_to_axis_angle(m);
        case RotationFormat::Quaternion: return matrix_to_quaternion(m);
        case RotationFormat::Rotation6D: return matrix_to_rotation_6d(m);
        case RotationFormat::Matrix: return m;
        case RotationFormat::EulerXYZ: return matrix_to_euler_xyz(m);
    }
    return m;
}

at::Tensor quaternion_multiply(const at::Tensor& a, const at::Tensor& b) {
    check_rotation_input(a, {4}, "quaternion_multiply");
    check_rotation_input(b, {4}, "quaternion_multiply");
    auto aw = a.select(-1, 0), ax = a.select(-1, 1), ay = a.select(-1, 2), az = a.select(-1, 3);
    auto bw = b.select(-1, 0), bx = b.select(-1, 1), by = b.select(-1, 2), bz = b.select(-1, 3);
    return at::stack({aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw},
                     -1);
}

at::Tensor quaternion_continuity(const at::Tensor& q, int64_t time_dim) {
    check_rotation_input(q, {4}, "quaternion_continuity");
    time_dim = time_dim < 0 ? time_dim + q.dim() : time_dim;
    if (time_dim < 0 || time_dim >= q.dim() - 1)
        throw std::invalid_argument("quaternion_continuity: time_dim must index a batch dimension of " +
                                    detail::shape_string(q.sizes()));
    const int64_t n = q.size(time_dim);
    if (n < 2) return q;
    auto dots = (q.narrow(time_dim, 1, n - 1) * q.narrow(time_dim, 0, n - 1)).sum(-1, true);
    auto flips = at::where(dots < 0, -at::ones_like(dots), at::ones_like(dots));
    auto signs = at::cat({at::ones_like(flips.narrow(time_dim, 0, 1)), flips.cumprod(time_dim)}, time_dim);
    return q * signs;
}

at::Tensor matrix_project_to_rotation(const at::Tensor& matrix) {
    check_rotation_input(matrix, {3, 3}, "matrix_project_to_rotation");
    auto [U, S, Vh] = at::linalg_svd(matrix, false);
    auto det = at::linalg_det(at::matmul(U, Vh));
    auto d = at::stack({at::ones_like(det), at::ones_like(det), at::sign(det)}, -1);
    return at::matmul(U * d.unsqueeze(-2), Vh);
}

at::Tensor matrix_angle_between(const at::Tensor& a, const at::Tensor& b) {
    check_rotation_input(a, {3, 3}, "matrix_angle_between");
    check_rotation_input(b, {3, 3}, "matrix_angle_between");
    auto rel = at::matmul(a.transpose(-1, -2), b);
    return at::linalg_vector_norm(matrix_to_axis_angle(rel), 2, {-1});
}

}  // namespace vmdm
