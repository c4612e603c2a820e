// Computed torque (inverse dynamics) in joint space. Mirrors kuka_core/controllers/computed_torque.py.
//
//   q̈_ref = q̈d + Kp(qd − q) + Kd(q̇d − q̇)                                 [rad/s²]
//   τ = M(q) q̈_ref + C(q, q̇) q̇ + g(q) = RNEA(q, q̇, q̈_ref)                  [N·m]
//
// Kp [1/s²] and Kd [1/s] per joint set the error dynamics ë + Kd ė + Kp e = 0 (exact when the
// controller's model is the plant's). M, C, g are the controller's model, so the simulator
// adds no gravity compensation.
#pragma once

#include <pinocchio/algorithm/rnea.hpp>

#include <array>

#include "../model.hpp"
#include "params.hpp"

namespace kuka {

struct ComputedTorque {
  static constexpr const char *name = "computed_torque";
  static constexpr bool joint_space = true;
  static constexpr std::array<const char *, 2> params = {"Kp", "Kd"};

  Vec Kp;  // error stiffness [1/s²]
  Vec Kd;  // error damping [1/s]

  static ComputedTorque from_params(const Params &p) { return {p.joint("Kp"), p.joint("Kd")}; }

  Vec torque(const ControllerModel &m, const Vec &q, const Vec &dq, const Reference &ref) const {
    const Eigen::Index n = q.size();
    Eigen::Map<const Vec> qd(ref.p, n), dqd(ref.v, n), ddqd(ref.a, n);
    const Vec ddq_ref = ddqd + Kp.cwiseProduct(qd - q) + Kd.cwiseProduct(dqd - dq);
    // RNEA(q, q̇, a) = M a + C q̇ + g in one pass.
    return pin::rnea(m.model, m.data, q, dq, ddq_ref);
  }
};

}  // namespace kuka
