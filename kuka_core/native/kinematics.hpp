// Task kinematics and the small linear algebra the laws share.
//
// Mirrors Controller.kinematics / Robot.position_and_jacobian (kuka_core/controllers/base.py,
// kuka_core/robot.py), ik.damped_pinv and ik._inv_sym3 (kuka_core/ik.py), and
// robot.symmetrize_upper: the same expressions, so both engines round alike.
#pragma once

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>

#include "model.hpp"

namespace kuka {

// x [m] (world frame) and the 3 × n world-aligned position Jacobian J [m/rad] of frame `ee`
// at q. Kinematics only: the plant's and the controller's models share joints and frames,
// so either model (with its own Data) gives the same numbers.
inline void ee_kinematics(const Model &model, Data &data, pin::FrameIndex ee, const Vec &q, Vec3 &x, Mat3X &J) {
  Mat J6 = Mat::Zero(6, model.nv);
  pin::computeFrameJacobian(model, data, q, ee, pin::LOCAL_WORLD_ALIGNED, J6);
  x = pin::updateFramePlacement(model, data, ee).translation();
  J = J6.topRows<3>();
}

// (A + shift·I)⁻¹ for a symmetric PSD 3×3 A, by the adjugate (ik._inv_sym3, same expression);
// a general inverse only when the determinant is not safely positive.
inline Mat3 inv_sym3(const Mat3 &A, double shift) {
  const double a = A(0, 0) + shift, b = A(0, 1), c = A(0, 2);
  const double d = A(1, 1) + shift, e = A(1, 2);
  const double f = A(2, 2) + shift;
  const double c00 = d * f - e * e, c01 = c * e - b * f, c02 = b * e - c * d;
  const double det = a * c00 + b * c01 + c * c02;
  if (!(det > 1e-300)) return (A + shift * Mat3::Identity()).inverse();
  Mat3 out;
  out << c00, c01, c02, c01, a * f - c * c, b * c - a * e, c02, b * c - a * e, a * d - b * b;
  return out / det;
}

// Damped least squares J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹ (ik.damped_pinv), λ = `damping` [m]: bounded
// near singularities (the iiwa's home pose is one).
inline MatX3 damped_pinv(const Mat3X &J, double damping) {
  const Mat3 A = J * J.transpose();
  return J.transpose() * inv_sym3(A, damping * damping);
}

// The upper triangle copied onto the lower (robot.symmetrize_upper): Pinocchio's crba and
// computeMinverse fill only the upper one.
inline void symmetrize_upper(Mat &A) {
  A.triangularView<Eigen::StrictlyLower>() = A.transpose().triangularView<Eigen::StrictlyLower>();
}

}  // namespace kuka
