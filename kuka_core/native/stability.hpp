// The feedback matrices of the stability margin, by central differences of a torque law.
// Mirrors kuka_core/stability.py (damping_matrix, stiffness_matrix).
//
//   D_eff = −∂τ/∂q̇ ≈ −(τ(q, q̇ + εeᵢ) − τ(q, q̇ − εeᵢ)) / 2ε   column i     [N·m·s/rad]
//   K_eff = −∂τ/∂q ≈ −(τ(q + εeᵢ, q̇) − τ(q − εeᵢ, q̇)) / 2ε   column i     [N·m/rad]
//
// `torque(q, dq)` is the law at fixed t and plan row; for K_eff the caller includes the
// simulator's gravity compensation g(q) when it is on (it is held over the tick too).
// ε: q̇ step [rad/s] or q step [rad] (stability.DAMPING_FD_EPS, STIFFNESS_FD_EPS).
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <limits>

#include "model.hpp"

namespace kuka {

// −∂f/∂x at x [f's unit / x's unit] by central differences with step eps, column by column.
template <typename F>
Mat negative_central_jacobian(F &&f, const Vec &x, double eps) {
  const Eigen::Index n = x.size();
  Mat out(n, n);
  for (Eigen::Index i = 0; i < n; ++i) {
    Vec xp = x, xm = x;
    xp[i] += eps;
    xm[i] -= eps;
    const Vec fp = f(xp);
    const Vec fm = f(xm);
    out.col(i) = -(fp - fm) / (2 * eps);
  }
  return out;
}

template <typename Torque>
Mat damping_matrix(Torque &&torque, const Vec &q, const Vec &dq, double eps) {
  return negative_central_jacobian([&](const Vec &v) { return torque(q, v); }, dq, eps);
}

template <typename Torque>
Mat stiffness_matrix(Torque &&torque, const Vec &q, const Vec &dq, double eps) {
  return negative_central_jacobian([&](const Vec &p) { return torque(p, dq); }, q, eps);
}

// stability.feedback_margin: dt·λmax(M⁻¹(D + (dt/2)·K)) (dimensionless) for K [N·m/rad],
// D [N·m·s/rad] (their symmetric part), M [kg·m²], dt [s], as L⁻¹ D_s L⁻ᵀ with M = LLᵀ
// (a symmetric eigenproblem with M⁻¹D_s's eigenvalues). Non-finite K or D, or an M that is
// not positive definite: inf (the Python's inf for both). Eigen's eigensolver rounds
// otherwise than LAPACK's: the margins agree to ~1e-15 relative, not bit for bit.
inline double feedback_margin(const Mat &K, const Mat &D, const Mat &M, double dt) {
  if (!(K.allFinite() && D.allFinite())) return std::numeric_limits<double>::infinity();
  Mat Ds = D + 0.5 * dt * K;
  Ds = 0.5 * (Ds + Ds.transpose()).eval();
  const Eigen::LLT<Mat> llt(M);
  if (llt.info() != Eigen::Success) return std::numeric_limits<double>::infinity();
  Mat A = llt.matrixL().solve(Ds);                           // L⁻¹ D_s
  A = llt.matrixL().solve(A.transpose()).transpose().eval();  // L⁻¹ D_s L⁻ᵀ
  const Eigen::SelfAdjointEigenSolver<Mat> eig(A, Eigen::EigenvaluesOnly);
  if (eig.info() != Eigen::Success) return std::numeric_limits<double>::infinity();
  return dt * std::max(eig.eigenvalues().maxCoeff(), 0.0);
}

}  // namespace kuka
