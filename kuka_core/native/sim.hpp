// The simulated plant: forward dynamics (Pinocchio's ABA), integration, joint limits and the
// guard. Mirrors kuka_core/sim.py (Simulator), formula for formula.
//
// One control tick holds the motor torque for dt seconds (zero-order hold), split into
// `substeps` physics steps of h = dt/substeps. Per physics step:
//
//   τ_motor = sat(τ_ctrl + g(q)·[gravity_comp])                  (command_torque, once per tick)
//   τ_total = τ_motor + Jᵀf_ext                                  (a push f [N] at the ee point)
//   q̈ = ABA(q, q̇, τ_total − D_model·q̇·[joint_damping])          [rad/s²]
//   semi-implicit Euler: q̇ += h·q̈; q += h·q̇   (or classical RK4 on (q, q̇) with τ held)
//
// Joint limits ("clamp"): a joint past a limit is put back on it and its outward velocity
// zeroed (an inelastic stop); the tick is flagged at_limit either way. Guard: a non-finite
// state, |q̇| > max_velocity [rad/s] or |q̈| > max_acceleration [rad/s²] rejects the step and
// leaves the state at its last finite values (the Python raises Diverged; here a code).
#pragma once

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea-derivatives.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "chain.hpp"
#include "kinematics.hpp"
#include "model.hpp"

namespace kuka {

// Why the guard stopped a step (Simulator._guard's three sentences, made in engines.py).
enum Guard { NONE = 0, NONFINITE = 1, VELOCITY = 2, ACCELERATION = 3 };

// sim.SimOptions, with the joint-limit mode as a flag and the integrator checked.
struct SimOptions {
  double dt = 1e-3;  // control period [s]
  int substeps = 1;
  bool rk4 = false;  // else semi-implicit Euler
  bool gravity_comp = true;
  bool joint_damping = false;
  bool saturate = true;
  bool clamp_joint_limits = true;
  double max_velocity = 100.0;      // guard [rad/s]
  double max_acceleration = 1e6;    // guard [rad/s²]
  double v2_max = 1e4, a2_max = 1e12;  // their squares (the cheap check on every step)
};

class Simulator {
 public:
  // The plant `model` with its end-effector frame `ee`; limits per joint: effort tau_max
  // [N·m], position q_lower/q_upper [rad], viscous damping [N·m·s/rad].
  Simulator(Model model, pin::FrameIndex ee, const Vec &tau_max, const Vec &q_lower, const Vec &q_upper,
            const Vec &damping)
      : model(std::move(model)), ee(ee), tau_max_(tau_max), q_lower_(q_lower), q_upper_(q_upper), damping_(damping) {
    const Eigen::Index n = this->model.nv;
    if (tau_max.size() != n || q_lower.size() != n || q_upper.size() != n || damping.size() != n)
      throw std::invalid_argument("tau_max, q_lower, q_upper and damping need one value per joint (" +
                                  std::to_string(n) + ")");
    data = Data(this->model);
    inv_tau_max_ = tau_max.cwiseInverse();
    q_mid_ = 0.5 * (q_upper + q_lower);
    q_half_ = 0.5 * (q_upper - q_lower);
    q = Vec::Zero(n);
    dq = Vec::Zero(n);
    ddq = Vec::Zero(n);
    tau_applied = Vec::Zero(n);
    g_ = Vec::Zero(n);
    q_next_ = Vec::Zero(n);
    dq_next_ = Vec::Zero(n);
    fg_.assign(static_cast<size_t>(this->model.njoints), pin::Force::Zero());
    chain_ok_ = ChainDynamics::accepts(this->model);
    if (chain_ok_) chain_.init(this->model);
  }

  // The control period and switches (sim.SimOptions); the integrator by name.
  void set_options(double dt, int substeps, const std::string &integrator, bool gravity_comp, bool joint_damping,
                   bool saturate, bool clamp_joint_limits, double max_velocity, double max_acceleration) {
    if (!(dt > 0)) throw std::invalid_argument("dt must be > 0 s, got " + std::to_string(dt));
    if (substeps < 1) throw std::invalid_argument("substeps must be >= 1, got " + std::to_string(substeps));
    if (integrator != "semi_implicit_euler" && integrator != "rk4")
      throw std::invalid_argument("unknown integrator " + integrator + "; choose semi_implicit_euler or rk4");
    options.dt = dt;
    options.substeps = substeps;
    options.rk4 = integrator == "rk4";
    options.gravity_comp = gravity_comp;
    options.joint_damping = joint_damping;
    options.saturate = saturate;
    options.clamp_joint_limits = clamp_joint_limits;
    options.max_velocity = max_velocity;
    options.v2_max = max_velocity * max_velocity;
    options.max_acceleration = max_acceleration;
    options.a2_max = max_acceleration * max_acceleration;
  }

  // Simulator.t: from the step count, not by accumulation (identical runs, identical t) [s].
  double time() const { return t0 + static_cast<double>(steps) * options.dt; }

  // g(q) of the plant [N·m] (what gravity compensation adds).
  Vec gravity(const Vec &at) { return pin::computeGeneralizedGravity(model, data, at); }

  // ∂g/∂q of the plant at `at` [N·m/rad] (n×n): Pinocchio's analytic derivative.
  Mat gravity_jacobian(const Vec &at) {
    Mat dg = Mat::Zero(model.nv, model.nv);
    pin::computeGeneralizedGravityDerivatives(model, data, at, dg);
    return dg;
  }

  // Simulator.command_torque: sat(τ_ctrl + g(q)·[gravity_comp]) at the current q [N·m];
  // sets `saturated`. After begin_tick() g(q) is the one that pass computed (no new pass).
  Vec command_torque(Vec tau) {
    if (options.gravity_comp) tau += tick_begun_ ? g_ : pin::computeGeneralizedGravity(model, data, q);
    bool sat = false;
    if (options.saturate && (tau.cwiseAbs().cwiseProduct(inv_tau_max_)).maxCoeff() > 1.0) {
      sat = true;
      tau = tau.cwiseMax(-tau_max_).cwiseMin(tau_max_);
    }
    saturated = sat;
    return tau;
  }

  // Simulator.acceleration: q̈ = ABA(q, q̇, τ − D·q̇·[joint_damping]) [rad/s²].
  Vec acceleration(const Vec &at_q, const Vec &at_dq, const Vec &tau) {
    if (options.joint_damping) return pin::aba(model, data, at_q, at_dq, Vec(tau - damping_.cwiseProduct(at_dq)));
    return pin::aba(model, data, at_q, at_dq, tau);
  }

  // Simulator.ee_state: x [m] and ẋ [m/s] of the ee point at the current state (world frame).
  void ee_state(Vec3 &x, Vec3 &dx) {
    if (tick_begun_) {  // begin_tick's pass: oMf = oMi·placement as updateFramePlacement forms it;
      // ẋ of the frame's origin from the world-frame spatial velocity: v_O + ω × x.
      const auto &frame = model.frames[ee];
      if (chain_ok_) {
        const int b = static_cast<int>(frame.parentJoint);
        x = chain_.rotation(b) * frame.placement.translation() + chain_.translation(b);
        dx = chain_.velocity(b).head<3>() + chain_.velocity(b).tail<3>().cross(x);
        return;
      }
      const pin::Motion &v = data.ov[frame.parentJoint];
      x = (data.oMi[frame.parentJoint] * frame.placement).translation();
      dx = v.linear() + v.angular().cross(x);
      return;
    }
    pin::forwardKinematics(model, data, q, dq);
    x = pin::updateFramePlacement(model, data, ee).translation();
    dx = pin::getFrameVelocity(model, data, ee, pin::LOCAL_WORLD_ALIGNED).linear();
  }

  // Simulator.advance: one control tick with `tau_motor` held and an optional push `force`
  // [N]. Returns the guard code; on a trip the state is left untouched (the last finite one).
  Guard advance(const Vec &tau_motor, const Vec3 *force) {
    tau_applied = tau_motor;
    const double h = options.dt / options.substeps;
    Vec qs = q, dqs = dq, ddqs = ddq;
    bool hit_limit = false;
    for (int s = 0; s < options.substeps; ++s) {
      Vec tau_total = tau_motor;
      if (force != nullptr) {
        Vec3 x;
        Mat3X J;
        ee_kinematics(model, data, ee, qs, x, J);
        tau_total = tau_motor + J.transpose() * (*force);
      }
      if (options.rk4) {
        const Vec a1 = acceleration(qs, dqs, tau_total);
        const Vec v2 = dqs + 0.5 * h * a1;
        const Vec a2 = acceleration(qs + 0.5 * h * dqs, v2, tau_total);
        const Vec v3 = dqs + 0.5 * h * a2;
        const Vec a3 = acceleration(qs + 0.5 * h * v2, v3, tau_total);
        const Vec v4 = dqs + h * a3;
        const Vec a4 = acceleration(qs + h * v3, v4, tau_total);
        const Vec q_new = qs + (h / 6.0) * (dqs + 2 * v2 + 2 * v3 + v4);
        const Vec dq_new = dqs + (h / 6.0) * (a1 + 2 * a2 + 2 * a3 + a4);
        qs = q_new;
        dqs = dq_new;
        ddqs = a1;
      } else {
        ddqs = acceleration(qs, dqs, tau_total);
        dqs = dqs + h * ddqs;
        qs = qs + h * dqs;
      }
      // Cheap check first (NaN fails every comparison); the details only when it trips.
      if (!(dqs.squaredNorm() <= options.v2_max && ddqs.squaredNorm() <= options.a2_max)) {
        const Guard g = guard(qs, dqs, ddqs);
        if (g != NONE) return g;
      }
      if (((qs - q_mid_).cwiseAbs() - q_half_).maxCoeff() > 0.0) {
        if (options.clamp_joint_limits) {
          for (Eigen::Index j = 0; j < qs.size(); ++j) {
            if (qs[j] < q_lower_[j] && dqs[j] < 0) dqs[j] = 0.0;
            if (qs[j] > q_upper_[j] && dqs[j] > 0) dqs[j] = 0.0;
          }
          qs = qs.cwiseMax(q_lower_).cwiseMin(q_upper_);
        }
        hit_limit = true;
      }
    }
    q = qs;
    dq = dqs;
    ddq = ddqs;
    steps += 1;
    at_limit = hit_limit;
    return NONE;
  }

  // -- the fused tick: one kinematics pass for the whole tick -------------------------------
  // With semi-implicit Euler, one physics step per tick and no push (the common case), a
  // tick needs, at the same (q, q̇): g(q) for the command, the ee point's x and ẋ for the log,
  // and q̈ = ABA(q, q̇, τ). Each of computeGeneralizedGravity, forwardKinematics and ABA
  // starts with the same joint pass (sin/cos, placements, world poses): three passes where
  // one does. So the tick runs a world-convention ABA (every quantity at the world origin),
  // split after its first pass, which reads q and q̇ but not τ:
  //   begin_tick():  pass 1 at (q, q̇)  → world poses, velocities and inertias oI_i, axes Sᵢ;
  //                  g(q) = Sᵢᵀ Σ_{k ⪰ i} oI_k·(−g)   (RNEA's gravity term, one backward sum);
  //                  x = (oMi·placement).translation, ẋ = v_O + ω × x  (the ee frame's).
  //   finish_tick(τ): passes 2 and 3 with u = τ − D·q̇·[joint_damping] → q̈, then the step.
  // For a chain of RX/RY/RZ joints (every bundled arm) the passes are chain.hpp's, written out
  // in fixed-size types (0.8 µs for ABA and g(q) on iiwa14, against 1.9 + 0.6 µs for
  // pinocchio::aba and computeGeneralizedGravity); for any other arm they are Pinocchio's
  // (pinocchio_pass1/pinocchio_pass23: the pinocchio::impl steps of the pinned headers).
  // Either agrees with the separate calls to rounding (≤ 1e-15 relative on iiwa14; the sums
  // run in another order than the local convention's), not bit for bit.
  bool fused() const { return !options.rk4 && options.substeps == 1; }

  void begin_tick() {
    tick_begun_ = true;
    if (chain_ok_) {  // (chain.hpp: the same passes, written out for a chain of RX/RY/RZ joints)
      chain_.begin(model, q.data(), dq.data(), options.gravity_comp ? g_.data() : nullptr);
      return;
    }
    pinocchio_pass1(q, dq, options.gravity_comp);
  }

  // A begun tick that will not be finished (the controller's torque was not finite).
  void cancel_tick() { tick_begun_ = false; }

  // The rest of the fused tick with `tau_motor` held (advance's semi-implicit Euler step,
  // guard and limits). Returns the guard code; on a trip the state is left untouched.
  Guard finish_tick(const Vec &tau_motor) {
    tick_begun_ = false;
    tau_applied = tau_motor;
    if (options.joint_damping) data.u = tau_motor - damping_.cwiseProduct(dq);
    else data.u = tau_motor;
    if (chain_ok_) chain_.finish(model, data.u.data(), data.ddq.data());
    else pinocchio_pass23();
    const double h = options.dt;
    dq_next_ = dq + h * data.ddq;
    q_next_ = q + h * dq_next_;
    if (!(dq_next_.squaredNorm() <= options.v2_max && data.ddq.squaredNorm() <= options.a2_max)) {
      const Guard g = guard(q_next_, dq_next_, data.ddq);
      if (g != NONE) return g;
    }
    bool hit_limit = false;
    if (((q_next_ - q_mid_).cwiseAbs() - q_half_).maxCoeff() > 0.0) {
      if (options.clamp_joint_limits) {
        for (Eigen::Index j = 0; j < q_next_.size(); ++j) {
          if (q_next_[j] < q_lower_[j] && dq_next_[j] < 0) dq_next_[j] = 0.0;
          if (q_next_[j] > q_upper_[j] && dq_next_[j] > 0) dq_next_[j] = 0.0;
        }
        q_next_ = q_next_.cwiseMax(q_lower_).cwiseMin(q_upper_);
      }
      hit_limit = true;
    }
    q.swap(q_next_);  // (swaps buffers: no allocation per tick)
    dq.swap(dq_next_);
    ddq = data.ddq;
    steps += 1;
    at_limit = hit_limit;
    return NONE;
  }

  // The fused tick's dynamics at (at_q, at_dq) with joint torques u, for tests: g(q) [N·m]
  // and q̈ [rad/s²] from chain.hpp (`chain`, which needs a chain: chain()) or from Pinocchio's
  // world-convention passes (the tick's path for any other arm). Leaves the state alone.
  void tick_dynamics(const Vec &at_q, const Vec &at_dq, const Vec &u, bool chain, Vec &g, Vec &qdd) {
    if (chain && !chain_ok_) throw std::invalid_argument("this arm is not a chain of RX/RY/RZ joints");
    g = Vec::Zero(model.nv);
    qdd = Vec::Zero(model.nv);
    if (chain) {
      chain_.begin(model, at_q.data(), at_dq.data(), g.data());
      chain_.finish(model, u.data(), qdd.data());
      return;
    }
    const Vec keep = g_;
    pinocchio_pass1(at_q, at_dq, true);
    g = g_;
    g_ = keep;
    data.u = u;
    pinocchio_pass23();
    qdd = data.ddq;
  }

  // Whether the fused tick runs chain.hpp's dynamics (every bundled arm) or Pinocchio's passes.
  bool chain() const { return chain_ok_; }

  // Simulator._guard: which check a rejected step failed, with the joint (0-based) and value.
  Guard guard(const Vec &at_q, const Vec &at_dq, const Vec &at_ddq) {
    if (!(at_q.allFinite() && at_dq.allFinite() && at_ddq.allFinite())) {
      guard_joint = -1;
      guard_value = std::numeric_limits<double>::quiet_NaN();
      return NONFINITE;
    }
    Eigen::Index j;
    const double vmax = at_dq.cwiseAbs().maxCoeff(&j);
    if (vmax > options.max_velocity) {
      guard_joint = static_cast<int>(j);
      guard_value = vmax;
      return VELOCITY;
    }
    const double amax = at_ddq.cwiseAbs().maxCoeff(&j);
    if (amax > options.max_acceleration) {
      guard_joint = static_cast<int>(j);
      guard_value = amax;
      return ACCELERATION;
    }
    return NONE;
  }

  Model model;  // the plant (its armature may change mid-run: set_plant_armature)
  Data data;
  pin::FrameIndex ee;
  SimOptions options;
  // state (sim.Simulator's): q [rad], q̇ [rad/s], q̈ of the last step [rad/s²], the motor
  // torque held over the last tick [N·m], t0 [s] and the step count since it
  Vec q, dq, ddq, tau_applied;
  double t0 = 0.0;
  long steps = 0;
  bool at_limit = false, saturated = false;  // sim.StepFlags of the last tick
  int guard_joint = -1;  // the last guard trip: joint (0-based, -1: non-finite) and value
  double guard_value = 0.0;

 private:
  // Pinocchio's world-convention ABA, the driver of abaWorldConvention split after its first
  // pass (which reads q and q̇ but not τ) with g(q) from that pass's world inertias:
  //   pass 1 at (q, q̇) → oMi, ov, oI_i, J (world columns); g(q) = Jᵢᵀ Σ_{k ⪰ i} oI_k·(−g₀);
  //   passes 2 and 3 with data.u → data.ddq.
  void pinocchio_pass1(const Vec &at_q, const Vec &at_dq, bool with_gravity) {
    using Pass1 = pin::impl::AbaWorldConventionForwardStep1<double, 0, JointCollectionRevoluteTpl, Vec, Vec>;
    data.oa_gf[0] = -model.gravity;
    data.of[0].setZero();
    const auto njoints = static_cast<pin::JointIndex>(model.njoints);
    for (pin::JointIndex i = 1; i < njoints; ++i)
      Pass1::run(model.joints[i], data.joints[i], typename Pass1::ArgsType(model, data, at_q, at_dq));
    if (with_gravity) {
      const pin::Motion a0 = -model.gravity;  // the base's acceleration that stands for gravity
      for (pin::JointIndex i = 1; i < njoints; ++i) fg_[i] = data.oinertias[i] * a0;
      for (pin::JointIndex i = njoints - 1; i > 0; --i) {
        const auto &jm = model.joints[i];
        g_[jm.idx_v()] = data.J.col(jm.idx_v()).dot(fg_[i].toVector());  // (one DOF per joint)
        if (model.parents[i] > 0) fg_[model.parents[i]] += fg_[i];
      }
    }
  }
  void pinocchio_pass23() {
    using Pass2 = pin::impl::AbaWorldConventionBackwardStep<double, 0, JointCollectionRevoluteTpl>;
    using Pass3 = pin::impl::AbaWorldConventionForwardStep2<double, 0, JointCollectionRevoluteTpl>;
    const auto njoints = static_cast<pin::JointIndex>(model.njoints);
    for (pin::JointIndex i = njoints - 1; i > 0; --i)
      Pass2::run(model.joints[i], data.joints[i], typename Pass2::ArgsType(model, data));
    for (pin::JointIndex i = 1; i < njoints; ++i)
      Pass3::run(model.joints[i], data.joints[i], typename Pass3::ArgsType(model, data));
  }

  Vec tau_max_, inv_tau_max_, q_lower_, q_upper_, q_mid_, q_half_, damping_;
  // the fused tick's: g(q) and the subtree gravity forces of begin_tick, the next state
  bool tick_begun_ = false;
  Vec g_, q_next_, dq_next_;
  std::vector<pin::Force> fg_;
  // the fused tick's dynamics for a chain of RX/RY/RZ joints (chain.hpp), else Pinocchio's passes
  bool chain_ok_ = false;
  ChainDynamics chain_;
};

}  // namespace kuka
