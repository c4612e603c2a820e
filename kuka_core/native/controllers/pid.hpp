// Joint PID with an anti-windup clamp: the worked example of a law with state. Mirrors
// kuka_core/controllers/pid.py.
//
//   τ  = P(θd − θ) + D(θ̇d − θ̇) + clamp(I·s, ±τ_I,max)                      [N·m]
//   s' = clamp(s + dt(θd − θ), ±τ_I,max / I)   (joints with I = 0: unclamped) [rad·s]
//
// P [N·m/rad], I [N·m/(rad·s)], D [N·m·s/rad], τ_I,max [N·m] per joint; s = ∫(θd − θ)dt, the
// state, zero at the start, kept across gain changes (registry.hpp). Gravity is the
// simulator's, as for pd.
#pragma once

#include <algorithm>
#include <array>
#include <limits>

#include "../model.hpp"
#include "params.hpp"

namespace kuka {

struct PID {
  static constexpr const char *name = "pid";
  static constexpr bool joint_space = true;
  static constexpr std::array<const char *, 4> params = {"P", "I", "D", "tau_i_max"};

  Vec P;          // joint stiffness [N·m/rad]
  Vec I;          // integral gain [N·m/(rad·s)]
  Vec D;          // joint velocity gain [N·m·s/rad]
  Vec tau_i_max;  // the integral torque's clamp [N·m]
  Vec state;      // s = ∫(θd − θ)dt [rad·s]

  static PID from_params(const Params &p) {
    PID law{p.joint("P"), p.joint("I"), p.joint("D"), p.joint("tau_i_max"), Vec()};
    law.state = Vec::Zero(law.P.size());
    return law;
  }

  Vec torque(const ControllerModel &, const Vec &q, const Vec &dq, const Reference &ref) const {
    const Eigen::Index n = q.size();
    Eigen::Map<const Vec> qd(ref.p, n), dqd(ref.v, n);
    const Vec tau_i = I.cwiseProduct(state).cwiseMax(-tau_i_max).cwiseMin(tau_i_max);
    return P.cwiseProduct(qd - q) + D.cwiseProduct(dqd - dq) + tau_i;
  }

  Vec next_state(const ControllerModel &, const Vec &q, const Vec &, const Reference &ref, double dt) const {
    const Eigen::Index n = q.size();
    Eigen::Map<const Vec> qd(ref.p, n);
    Vec s = state + dt * (qd - q);
    for (Eigen::Index j = 0; j < n; ++j) {
      const double bound = I[j] > 0 ? tau_i_max[j] / I[j] : std::numeric_limits<double>::infinity();
      s[j] = std::min(std::max(s[j], -bound), bound);
    }
    return s;
  }
};

}  // namespace kuka
