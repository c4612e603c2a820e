// Operational-space control of the ee position (Khatib), with a null-space posture task.
// Mirrors kuka_core/controllers/osc.py.
//
//   Λ = (JM⁻¹Jᵀ + reg·I)⁻¹                       task-space inertia [kg] (regularised: home is singular)
//   a = ẍd + Kp(xd − x) + Kd(ẋd − ẋ) − J̇θ̇           task acceleration [m/s²], ẋ = Jθ̇
//   τ = JᵀΛa + h(θ, θ̇)                             h = Cθ̇ + g  [N·m]
//     + (I − JᵀJ̄ᵀ) M (k_null·clip(θ0 − θ, ±max_posture_error) − d_null·θ̇)   with `nullspace`
//   J̄ = M⁻¹JᵀΛ                                     the dynamically consistent inverse (n × 3)
//
// Kp [1/s²] and Kd [1/s] per task axis, k_null [1/s²], d_null [1/s], θ0 [rad], reg [m²/kg],
// max_posture_error [rad]. M, h are the controller's model, so the simulator adds no gravity.
#pragma once

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <array>

#include "../kinematics.hpp"
#include "../model.hpp"
#include "params.hpp"

namespace kuka {

struct OperationalSpace {
  static constexpr const char *name = "osc";
  static constexpr bool joint_space = false;
  static constexpr std::array<const char *, 8> params = {"Kp", "Kd", "k_null", "d_null", "nullspace", "theta0",
                                                         "reg", "max_posture_error"};

  Vec3 Kp;                        // task error stiffness [1/s²]
  Vec3 Kd;                        // task error damping [1/s]
  double k_null = 0.0;            // posture stiffness [1/s²]
  double d_null = 0.0;            // posture damping [1/s]
  bool nullspace = false;
  Vec theta0;                     // posture θ0 [rad]
  double reg = 1e-3;              // Λ⁻¹ regularisation [m²/kg]
  double max_posture_error = 0.2; // the posture pull saturates beyond this [rad]

  static OperationalSpace from_params(const Params &p) {
    return {p.task("Kp"), p.task("Kd"), p.number("k_null"), p.number("d_null"), p.flag("nullspace"),
            p.joint("theta0"), p.number("reg"), p.number("max_posture_error")};
  }

  Vec torque(const ControllerModel &m, const Vec &q, const Vec &dq, const Reference &ref) const {
    const Model &model = m.model;
    Data &data = m.data;
    const Eigen::Index n = q.size();
    Eigen::Map<const Vec3> xd(ref.p), dxd(ref.v), ddxd(ref.a);
    // One kinematics pass with zero acceleration gives x, J and J̇θ̇ (classical).
    pin::forwardKinematics(model, data, q, dq, Vec::Zero(n));
    pin::computeJointJacobians(model, data, q);
    pin::updateFramePlacements(model, data);
    Mat J6 = Mat::Zero(6, n);
    pin::getFrameJacobian(model, data, m.ee, pin::LOCAL_WORLD_ALIGNED, J6);
    const Mat3X J = J6.topRows<3>();
    const Vec3 dJdq = pin::getFrameClassicalAcceleration(model, data, m.ee, pin::LOCAL_WORLD_ALIGNED).linear();
    const Vec3 x = data.oMf[m.ee].translation();
    // M⁻¹ directly (Pinocchio's O(n²) algorithm fills the upper triangle).
    Mat Minv = pin::computeMinverse(model, data, q);
    symmetrize_upper(Minv);
    const MatX3 Minv_JT = Minv * J.transpose();
    const Mat3 Lambda = inv_sym3(J * Minv_JT, reg);
    const Vec3 accel = ddxd + Kp.cwiseProduct(xd - x) + Kd.cwiseProduct(dxd - J * dq) - dJdq;
    Vec tau = J.transpose() * (Lambda * accel) + pin::nonLinearEffects(model, data, q, dq);
    if (nullspace) {
      const MatX3 J_bar = Minv_JT * Lambda;
      Mat M = pin::crba(model, data, q);
      symmetrize_upper(M);
      // Saturated posture error: from home the posture is ~1 rad away on every joint, and a
      // full-strength pull there (a singular pose) whips the light wrist joints.
      const Vec err = (theta0 - q).cwiseMax(-max_posture_error).cwiseMin(max_posture_error);
      const Vec tau0 = M * (k_null * err - d_null * dq);
      tau += tau0 - J.transpose() * (J_bar.transpose() * tau0);
    }
    return tau;
  }
};

}  // namespace kuka
