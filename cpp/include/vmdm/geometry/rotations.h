// Rotation conversions on torch tensors (roma / pytorch3d style).
//
// Conventions (SPEC §2): matrices act on column vectors; quaternions are (w, x, y, z);
// axis-angle is the rotation vector; 6D is the first two *rows* of the matrix, flattened;
// Euler angles are Blender's 'XYZ' mode, R = Rz(z) * Ry(y) * Rx(x), radians.
//
// Every function takes any leading batch shape (...), float32 or float64, and is differentiable
// with finite gradients at zero angle and at pi. Bad shapes or dtypes throw std::invalid_argument
// naming the function and the expected shape.
#pragma once
#include <ATen/ATen.h>

#include <string>

namespace vmdm {

enum class RotationFormat { AxisAngle, Quaternion, Rotation6D, Matrix, EulerXYZ };

// Trailing shape of one rotation in a format: {3}, {4}, {6}, {3, 3}, {3}.
std::vector<int64_t> rotation_shape(RotationFormat f);
// "axis_angle", "quaternion", "rotation_6d", "matrix", "euler_xyz" (and back; throws on unknown names).
std::string rotation_format_name(RotationFormat f);
RotationFormat rotation_format_from_name(const std::string& name);

// (..., 3) -> (..., 3, 3)
at::Tensor axis_angle_to_matrix(const at::Tensor& axis_angle);
// (..., 3, 3) -> (..., 3); angle in [0, pi]
at::Tensor matrix_to_axis_angle(const at::Tensor& matrix);
// (..., 3) -> (..., 4), w >= 0
at::Tensor axis_angle_to_quaternion(const at::Tensor& axis_angle);
// (..., 4) -> (..., 3); the input need not be normalised; q and -q give the same result
at::Tensor quaternion_to_axis_angle(const at::Tensor& quaternion);
// (..., 4) -> (..., 3, 3); the input need not be normalised
at::Tensor quaternion_to_matrix(const at::Tensor& quaternion);
// (..., 3, 3) -> (..., 4), w >= 0
at::Tensor matrix_to_quaternion(const at::Tensor& matrix);
// (..., 6) -> (..., 3, 3) by Gram-Schmidt on the two rows
at::Tensor rotation_6d_to_matrix(const at::Tensor& rotation_6d);
// (..., 3, 3) -> (..., 6)
at::Tensor matrix_to_rotation_6d(const at::Tensor& matrix);
// (..., 3) -> (..., 3, 3)
at::Tensor euler_xyz_to_matrix(const at::Tensor& euler);
// (..., 3, 3) -> (..., 3); x, z in (-pi, pi], y in [-pi/2, pi/2]; at gimbal lock x = 0
at::Tensor matrix_to_euler_xyz(const at::Tensor& matrix);

// The remaining pairs, composed through the matrix or the quaternion.
at::Tensor axis_angle_to_rotation_6d(const at::Tensor& x);  // (..., 3) -> (..., 6)
at::Tensor axis_angle_to_euler_xyz(const at::Tensor& x);    // (..., 3) -> (..., 3)
at::Tensor quaternion_to_rotation_6d(const at::Tensor& x);  // (..., 4) -> (..., 6)
at::Tensor quaternion_to_euler_xyz(const at::Tensor& x);    // (..., 4) -> (..., 3)
at::Tensor rotation_6d_to_axis_angle(const at::Tensor& x);  // (..., 6) -> (..., 3)
at::Tensor rotation_6d_to_quaternion(const at::Tensor& x);  // (..., 6) -> (..., 4)
at::Tensor rotation_6d_to_euler_xyz(const at::Tensor& x);   // (..., 6) -> (..., 3)
at::Tensor euler_xyz_to_axis_angle(const at::Tensor& x);    // (..., 3) -> (..., 3)
at::Tensor euler_xyz_to_quaternion(const at::Tensor& x);    // (..., 3) -> (..., 4)
at::Tensor euler_xyz_to_rotation_6d(const at::Tensor& x);   // (..., 3) -> (..., 6)

// Any format to any other (identity when from == to).
at::Tensor convert_rotation(const at::Tensor& x, RotationFormat from, RotationFormat to);

// (..., 4) -> (..., 4) unit quaternions.
at::Tensor quaternion_normalize(const at::Tensor& quaternion);
// Hamilton product, (..., 4) x (..., 4) -> (..., 4).
at::Tensor quaternion_multiply(const at::Tensor& a, const at::Tensor& b);
// QuaterNet sign continuity: flips q_t to -q_t where q_t . q_{t-1} < 0, along `time_dim`
// of a (..., 4) tensor, so consecutive quaternions are on the same hemisphere.
at::Tensor quaternion_continuity(const at::Tensor& quaternion, int64_t time_dim);
// Nearest rotation matrix (SVD, determinant +1): (..., 3, 3) -> (..., 3, 3).
at::Tensor matrix_project_to_rotation(const at::Tensor& matrix);
// Angle of R_a^T R_b in radians, (..., 3, 3) x (..., 3, 3) -> (...).
at::Tensor matrix_angle_between(const at::Tensor& a, const at::Tensor& b);

namespace detail {
// Throws std::invalid_argument unless x is float32/float64 with trailing shape `trailing`.
void check_rotation_input(const at::Tensor& x, at::IntArrayRef trailing, const char* function);
std::string shape_string(at::IntArrayRef shape);
}  // namespace detail

}  // namespace vmdm
