// Cartesian impedance with the controller's gravity compensation (the course's question 4).
// Mirrors kuka_core/controllers/impedance.py.
//
//   F = K(xd − x) + d(ẋd − ẋ),  ẋ = Jθ̇                                     [N]
//   τ = JᵀF + g(θ) − Dθ̇·[joint_damping]                                    [N·m]
//
// K [N/m] and d [N·s/m] per task axis, D [N·m·s/rad] per joint (the law's own −Dθ̇ term, on
// with `joint_damping`: the seed's two cases). g is the controller's model, so the simulator
// adds none.
#pragma once

#include <pinocchio/algorithm/rnea.hpp>

#include <array>

#include "../kinematics.hpp"
#include "../model.hpp"
#include "params.hpp"

namespace kuka {

struct Impedance {
  static constexpr const char *name = "impedance";
  static constexpr bool joint_space = false;
  static constexpr std::array<const char *, 4> params = {"K", "d", "D", "joint_damping"};

  Vec3 K;  // task stiffness [N/m]
  Vec3 d;  // task damping [N·s/m]
  Vec D;   // joint damping [N·m·s/rad]
  bool joint_damping = true;

  static Impedance from_params(const Params &p) {
    return {p.task("K"), p.task("d"), p.joint("D"), p.flag("joint_damping")};
  }

  Vec torque(const ControllerModel &m, const Vec &q, const Vec &dq, const Reference &ref) const {
    Eigen::Map<const Vec3> xd(ref.p), dxd(ref.v);
    Vec3 x;
    Mat3X J;
    ee_kinematics(m.model, m.data, m.ee, q, x, J);
    const Vec3 force = K.cwiseProduct(xd - x) + d.cwiseProduct(dxd - J * dq);
    Vec tau = J.transpose() * force + pin::computeGeneralizedGravity(m.model, m.data, q);
    if (joint_damping) tau -= D.cwiseProduct(dq);
    return tau;
  }
};

}  // namespace kuka
