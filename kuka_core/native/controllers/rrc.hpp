// Resolved-rate control (the course's question 3). Mirrors kuka_core/controllers/rrc.py.
//
//   θ̇d = J⁺(P(xd − x) + ẋd) + k(I − J⁺J)(θ0 − θ)                          [rad/s]
//   τ  = D(θ̇d − θ̇)                                                        [N·m]
//
// J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹ (damped least squares, λ = `damping` [m]: home is singular); P [1/s]
// per task axis, k = k_null [1/s] (the posture term only when `nullspace`), θ0 the posture
// [rad], D [N·m·s/rad] per joint. Gravity is the simulator's. The logged θ̇d is this θ̇d
// (ResolvedRate.desired), which engine.cpp takes from joint_velocity_command.
#pragma once

#include <array>

#include "../kinematics.hpp"
#include "../model.hpp"
#include "params.hpp"

namespace kuka {

struct ResolvedRate {
  static constexpr const char *name = "rrc";
  static constexpr bool joint_space = false;
  static constexpr std::array<const char *, 6> params = {"P", "D", "k_null", "nullspace", "theta0", "damping"};

  Vec3 P;                // task position gain [1/s]
  Vec D;                 // joint velocity gain [N·m·s/rad]
  double k_null = 0.0;   // null-space posture gain [1/s]
  bool nullspace = false;
  Vec theta0;            // posture θ0 [rad]
  double damping = 0.02; // DLS damping λ [m]

  static ResolvedRate from_params(const Params &p) {
    return {p.task("P"), p.joint("D"), p.number("k_null"), p.flag("nullspace"), p.joint("theta0"),
            p.number("damping")};
  }

  // θ̇d = J⁺(P(xd − x) + ẋd) + k(I − J⁺J)(θ0 − θ) [rad/s] (ResolvedRate.joint_velocity_command).
  Vec joint_velocity_command(const ControllerModel &m, const Vec &q, const Reference &ref) const {
    Eigen::Map<const Vec3> xd(ref.p), dxd(ref.v);
    const Eigen::Index n = q.size();
    Vec3 x;
    Mat3X J;
    ee_kinematics(m.model, m.data, m.ee, q, x, J);
    const MatX3 Jp = damped_pinv(J, damping);
    Vec dq_des = Jp * (P.cwiseProduct(xd - x) + dxd);
    if (nullspace) dq_des += k_null * ((Mat::Identity(n, n) - Jp * J) * (theta0 - q));
    return dq_des;
  }

  Vec torque(const ControllerModel &m, const Vec &q, const Vec &dq, const Reference &ref) const {
    return D.cwiseProduct(joint_velocity_command(m, q, ref) - dq);
  }
};

}  // namespace kuka
