// Joint-space PD (the course's question 2). Mirrors kuka_core/controllers/pd.py (pd_torque).
//
//   τ = P(θd − θ) + D(θ̇d − θ̇)                                            [N·m]
//
// P [N·m/rad] and D [N·m·s/rad] per joint; (θd, θ̇d) is the plan's joint row. Gravity is the
// simulator's (sim.hpp adds g(θ) when gravity_comp is on), so the law has no model term.
#pragma once

#include <array>

#include "../model.hpp"
#include "params.hpp"

namespace kuka {

struct PD {
  static constexpr const char *name = "pd";
  static constexpr bool joint_space = true;
  static constexpr std::array<const char *, 2> params = {"P", "D"};

  Vec P;  // joint stiffness [N·m/rad]
  Vec D;  // joint velocity gain [N·m·s/rad]

  static PD from_params(const Params &p) { return {p.joint("P"), p.joint("D")}; }

  Vec torque(const ControllerModel &, const Vec &q, const Vec &dq, const Reference &ref) const {
    const Eigen::Index n = q.size();
    Eigen::Map<const Vec> qd(ref.p, n), dqd(ref.v, n);
    return P.cwiseProduct(qd - q) + D.cwiseProduct(dqd - dq);
  }
};

}  // namespace kuka
