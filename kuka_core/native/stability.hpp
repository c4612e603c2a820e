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

#include "model.hpp"

namespace kuka {

template <typename Torque>
Mat damping_matrix(Torque &&torque, const Vec &q, const Vec &dq, double eps) {
  const Eigen::Index n = q.size();
  Mat D(n, n);
  for (Eigen::Index i = 0; i < n; ++i) {
    Vec dp = dq, dm = dq;
    dp[i] += eps;
    dm[i] -= eps;
    D.col(i) = -(torque(q, dp) - torque(q, dm)) / (2 * eps);
  }
  return D;
}

template <typename Torque>
Mat stiffness_matrix(Torque &&torque, const Vec &q, const Vec &dq, double eps) {
  const Eigen::Index n = q.size();
  Mat K(n, n);
  for (Eigen::Index i = 0; i < n; ++i) {
    Vec qp = q, qm = q;
    qp[i] += eps;
    qm[i] -= eps;
    const Vec tp = torque(qp, dq);
    const Vec tm = torque(qm, dq);
    K.col(i) = -(tp - tm) / (2 * eps);
  }
  return K;
}

}  // namespace kuka
