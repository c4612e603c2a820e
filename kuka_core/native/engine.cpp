// kuka_core.native._engine: the control loop compiled (controller + simulator + logging per tick).
//
// Why: the Python loop spends ~25 µs per tick on interpreter overhead around 7-vectors
// (ABA itself is ~3 µs), which caps headless runs at 12–40× real time. This module runs the
// *same* tick as kuka_core/engines.py (PythonEngine.run) + sim.py + controllers/*.py, formula
// for formula, on Pinocchio's C++ templates (header-only: nothing is linked against the pin
// wheel; the Python model is rebuilt here from its arrays), and the Python side keeps
// everything that is not per tick (events, planning, the stability margin's eigenvalues,
// metrics). The Python engine stays the reference: tests/test_native.py checks torques, ABA
// and whole runs of every compiled law against it.
//
// Laid out like the Python:
//   model.hpp              the model types, the arm rebuilt from arrays      (robot.py)
//   kinematics.hpp         x, J, damped J⁺, the 3×3 inverse                  (base.py, ik.py)
//   sim.hpp                the plant: command torque, ABA, integrators, guard (sim.py)
//   chain.hpp              the fused tick's ABA and g(q), written out for a chain of
//                          RX/RY/RZ joints (sim.hpp uses it; Pinocchio's passes otherwise)
//   controllers/*.hpp      one law per header, its formula in the comment   (controllers/*.py)
//   controllers/registry.hpp  the list of compiled laws (kinds, names, parameters)
//   user.hpp               a user's Python controller called per tick       (user_controller.py)
//   stability.hpp          K_eff, D_eff by central differences              (stability.py)
//   log.hpp                the rows written into the Python Log's arrays    (log.py)
//   engine.cpp (this file) the Engine: state, log and dispatch per tick      (engines.py), and
//                          the bindings. The thin checked wrapper is kuka_core/engines.py
//                          (NativeEngine) over kuka_core/native/__init__.py.

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <variant>
#include <vector>

#include <pinocchio/algorithm/crba.hpp>

#include "controllers/registry.hpp"
#include "kinematics.hpp"
#include "log.hpp"
#include "model.hpp"
#include "sim.hpp"
#include "stability.hpp"
#include "user.hpp"

namespace py = pybind11;

namespace kuka {

using RowArray = py::array_t<double, py::array::c_style | py::array::forcecast>;

// How a block of ticks ended (engines.py turns it into a TickResult and its sentence).
enum Status { OK = 0, GUARD = 1, NONFINITE_TORQUE = 2, CHATTER = 3 };

// The type of Engine.run's result: a named tuple (collections.namedtuple, made at import).
py::handle &run_result_type() {
  static py::handle type;  // leaked on purpose: a Python type must not be freed after the interpreter
  return type;
}

class Engine {
 public:
  Engine(const std::vector<int> &parents, const std::vector<std::string> &joint_types, const Mat &axes,
         const std::vector<Mat> &rotations, const Mat &translations, const Vec &masses, const Mat &levers,
         const std::vector<Mat> &inertias, const Vec &armature, int ee_parent, const Mat &ee_rotation,
         const Vec &ee_translation, const Vec &gravity, const Vec &tau_max, const Vec &q_lower,
         const Vec &q_upper, const Vec &damping)
      : sim_(make_plant(parents, joint_types, axes, rotations, translations, masses, levers, inertias, armature,
                        ee_parent, ee_rotation, ee_translation, gravity, tau_max, q_lower, q_upper, damping)),
        n_(static_cast<int>(sim_.model.nv)),
        cmodel_(sim_.model),  // the controller's model: the plant's until set_controller_model
        dc_(cmodel_),
        dd_(sim_.model) {}

  // -- configuration -----------------------------------------------------------------
  void set_plant_armature(const Vec &armature) {
    check_armature(armature, n_);
    sim_.model.armature = armature;  // ABA reads it at the next step; Data holds nothing that depends on it
  }

  void set_controller_model(const Vec &masses, const Mat &levers, const std::vector<Mat> &inertias,
                            const Vec &armature) {
    if (masses.size() != n_ || levers.rows() != n_ || levers.cols() != 3 || static_cast<int>(inertias.size()) != n_ ||
        armature.size() != n_)
      throw std::invalid_argument("controller model arrays must have one entry per joint (" + std::to_string(n_) +
                                  "; levers " + std::to_string(n_) + " x 3)");
    check_armature(armature, n_);
    set_link_inertias(cmodel_, masses, levers, inertias);
    cmodel_.armature = armature;
    des_cache_valid_ = false;
  }

  void set_options(double dt, int substeps, const std::string &integrator, bool gravity_comp, bool joint_damping,
                   bool saturate, bool clamp_joint_limits, double max_velocity, double max_acceleration) {
    sim_.set_options(dt, substeps, integrator, gravity_comp, joint_damping, saturate, clamp_joint_limits, max_velocity,
                     max_acceleration);
  }

  void set_controller(int kind, const py::dict &params) {
    law_ = make_builtin_law(kind, params, n_);  // (built first: a bad parameter leaves the old law)
    user_.reset();
    use_plan_rows(is_joint_space(*law_));
  }

  // The compiled law's state (Controller.state): set after set_controller (which starts it at
  // zero) so a gain change keeps it; read back after each block.
  void set_law_state(const Vec &state) {
    if (!law_) throw std::logic_error("set_controller() first");
    kuka::set_law_state(*law_, state);
  }
  Vec get_law_state() const { return law_ ? kuka::law_state(*law_) : Vec(); }
  // A gains event: new parameter values for the compiled law in use, read into it in place.
  // Its kind, plan rows and the engine's state are untouched (no set_options / set_state
  // round trip), and a law that keeps state between ticks (a member named `state`) keeps it:
  // gains change the law's coefficients, not what it has accumulated.
  void set_controller_params(const py::dict &params) {
    if (!law_) throw std::logic_error("set_controller_params() changes a compiled law's parameters: set_controller() first");
    std::visit(
        [&](auto &law) {
          using Law = std::decay_t<decltype(law)>;
          Law updated = Law::from_params(Params(params, Law::name, n_));  // (first: a bad value leaves the law as it was)
          if constexpr (kuka::has_state<Law>::value) updated.state = std::move(law.state);
          law = std::move(updated);
        },
        *law_);
  }

  void set_user_controller(py::function fn, py::function check, bool joint_space, bool columns, bool plan_rows) {
    user_ = UserLaw{std::move(fn), std::move(check), joint_space, columns, plan_rows};
    law_.reset();
    use_plan_rows(joint_space);
  }

  void set_state(const Vec &q, const Vec &dq, double t0, long steps) {
    if (q.size() != n_ || dq.size() != n_)
      throw std::invalid_argument("q and dq need " + std::to_string(n_) + " values each, got " +
                                  std::to_string(q.size()) + " and " + std::to_string(dq.size()));
    sim_.q = q;
    sim_.dq = dq;
    sim_.t0 = t0;
    sim_.steps = steps;
  }

  void set_flags(bool at_limit, bool saturated, long saturated_ticks) {
    sim_.at_limit = at_limit;
    sim_.saturated = saturated;
    saturated_ticks_ = saturated_ticks;
  }

  void attach_log(py::array_t<double> t, py::array_t<double> q, py::array_t<double> dq, py::array_t<double> q_des,
                  py::array_t<double> dq_des, py::array_t<double> tau, py::array_t<double> x,
                  py::array_t<double> x_des, py::array_t<double> dx, py::array_t<double> dx_des,
                  py::array_t<bool> saturated, py::array_t<bool> at_limit, py::array_t<double> state, bool ring) {
    log_ = attach_log_view(t, q, dq, q_des, dq_des, tau, x, x_des, dx, dx_des, saturated, at_limit, state, ring, n_);
  }

  // -- the tick loop (PythonEngine.run) ----------------------------------------------------
  // Up to n ticks with plan rows p/v/a (n × d, C order). Returns RunResult(status, ticks
  // advanced, rows logged, t of the stop, guard code, guard joint (1-based), guard value).
  // With margin_every > 0 (a compiled law without state) the block also takes the stability
  // margin itself, at block ticks next_margin, next_margin + margin_every, … (before the tick,
  // as Runner._update_margin does between blocks): the block need not end there, so a headless
  // run is one call. Each is returned as (log row, margin, t) in `margins`, and a margin ≥ 2
  // arms the chatter stop from that tick on.
  py::object run(const RowArray &p, const RowArray &v, const RowArray &a, long n, long log_count,
                 const py::object &force, bool margin_unstable, long chatter_ticks, long margin_every,
                 long next_margin, double margin_dt, double eps_q, double eps_dq, const py::object &x_des_rows) {
    if (!log_.attached()) throw std::logic_error("attach_log() first");
    if (margin_every > 0 && (user_ || next_margin < 1))
      throw std::invalid_argument("margins inside a block need a compiled law and next_margin >= 1");
    const long d = ref_dim_;
    for (const RowArray *r : {&p, &v, &a})
      if (r->ndim() != 2 || r->shape(0) < n || r->shape(1) != d)
        throw std::invalid_argument("plan rows p, v, a must be arrays of at least " + std::to_string(n) + " rows of " +
                                    std::to_string(d) + " values");
    // The desired ee point of each plan row, (x_des, ẋ_des) as 6 values a row (desired_ee's
    // table, shared by the runs of one motion), or None: computed here, tick by tick.
    RowArray xd_rows;
    const double *XD = nullptr;
    if (!x_des_rows.is_none()) {
      if (!joint_space_) throw std::invalid_argument("x_des_rows are for a joint-space law");
      xd_rows = py::cast<RowArray>(x_des_rows);
      if (xd_rows.ndim() != 2 || xd_rows.shape(0) < n || xd_rows.shape(1) != 6)
        throw std::invalid_argument("x_des_rows must be an array of at least " + std::to_string(n) +
                                    " rows of 6 values (x_des, dx_des)");
      XD = xd_rows.data();
    }
    if (!log_.ring && log_count + n > log_.capacity)
      throw std::invalid_argument("the log holds " + std::to_string(log_.capacity) + " rows, too few for " +
                                  std::to_string(log_count) + " + " + std::to_string(n));
    Vec3 force_vec;
    const Vec3 *push = nullptr;
    if (!force.is_none()) {
      force_vec = py::cast<Vec3>(force);
      push = &force_vec;
    }
    const double *P = p.data(), *V = v.data(), *A = a.data();
    int status = OK;
    Guard guard_code = NONE;
    long done = 0, rows = 0;
    double t_stop = sim_.time();
    const bool stateful = law_ && kuka::law_state(*law_).size() > 0;
    if (margin_every > 0 && stateful)
      throw std::invalid_argument("margins inside a block are for laws without state (Runner takes theirs)");
    Vec q_start, dq_start;
    struct Mark {
      long row;
      double margin, t;
    };
    std::vector<Mark> marks;
    {
      // Long blocks (headless runs) let other Python threads run meanwhile. A single tick
      // (the dashboard, 1000 calls/s) keeps the GIL: releasing it per call hands it to the
      // GUI threads and the sim thread then waits up to a switch interval to get it back.
      std::optional<py::gil_scoped_release> release;
      if (n >= 64 || user_) release.emplace();  // a user law re-takes it for each call only
      // One kinematics pass per tick (Simulator::begin_tick) unless a push, RK4 or substeps
      // need the general step.
      const bool fused = push == nullptr && sim_.fused();
      for (long i = 0; i < n; ++i) {
        const double t = sim_.time();
        const Reference ref{P + i * d, V + i * d, A + i * d};
        if (margin_every > 0 && i == next_margin) {  // (before begin_tick: it shares sim_.data)
          const double m = margin_at(sim_.q, sim_.dq, ref, margin_dt, eps_q, eps_dq);
          marks.push_back({log_count + rows, m, t});
          margin_unstable = m >= 2.0;
          next_margin += margin_every;
        }
        if (fused) sim_.begin_tick();
        Vec tau = control_torque(t, sim_.q, sim_.dq, ref);
        // Checked before saturation, which would clip an inf to the limit unnoticed.
        // Element by element: tau.dot(tau) overflows for finite |tau| > 1.3e154 (saturated, not "non-finite").
        if (!tau.allFinite()) {
          sim_.cancel_tick();
          status = NONFINITE_TORQUE;
          t_stop = t;
          break;
        }
        tau = sim_.command_torque(std::move(tau));
        const bool sat = sim_.saturated;
        log_row(log_.row(log_count + rows), t, tau, ref, sat, XD != nullptr ? XD + 6 * i : nullptr);
        rows += 1;
        if (stateful) {  // (advance overwrites the state the law's update starts from)
          q_start = sim_.q;
          dq_start = sim_.dq;
        }
        guard_code = fused ? sim_.finish_tick(tau) : sim_.advance(tau, push);
        if (guard_code != NONE) {
          status = GUARD;
          t_stop = sim_.time() + sim_.options.dt;  // Simulator._guard: self.t + dt
          break;
        }
        // Only an accepted step advances the law's state (engines.py: PythonEngine.run).
        if (stateful) advance_law_state(*law_, ControllerModel{cmodel_, dc_, sim_.ee}, q_start, dq_start, ref,
                                        sim_.options.dt);
        done += 1;
        // With saturation on, a sampled-control instability does not blow up: it chatters
        // between the torque limits. Stop it rather than show a buzzing arm.
        saturated_ticks_ = sat ? saturated_ticks_ + 1 : 0;
        if (saturated_ticks_ >= chatter_ticks && margin_unstable) {
          status = CHATTER;
          t_stop = sim_.time();
          break;
        }
      }
    }
    py::list margins;
    for (const Mark &m : marks) margins.append(py::make_tuple(m.row, m.margin, m.t));
    return run_result_type()(status, done, rows, t_stop, static_cast<int>(guard_code), sim_.guard_joint + 1,
                             sim_.guard_value, margins);
  }

  // -- the stability margin's matrices (stability.py) ----------------------------------------
  Mat damping_matrix(const Vec &q, const Vec &dq, const RowArray &p, const RowArray &v, const RowArray &a,
                     double eps) {
    return damping_at(q, dq, checked_reference(p, v, a), eps);
  }

  Mat stiffness_matrix(const Vec &q, const Vec &dq, const RowArray &p, const RowArray &v, const RowArray &a,
                       double eps) {
    return stiffness_at(q, dq, checked_reference(p, v, a), eps);
  }

  Mat damping_at(const Vec &q, const Vec &dq, const Reference &ref, double eps) {
    return kuka::damping_matrix([&](const Vec &qq, const Vec &dqq) { return control_torque(0.0, qq, dqq, ref); }, q,
                                dq, eps);
  }

  // K_eff = −∂τ_law/∂q by central differences, minus the simulator's held gravity compensation's
  // ∂g/∂q when it is on: Pinocchio's analytic derivative (one pass, ~1.5 µs, where the 14
  // g(q) calls of its central differences took ~10 µs of each margin update); the Python's
  // stability.stiffness_matrix takes the same derivative.
  Mat stiffness_at(const Vec &q, const Vec &dq, const Reference &ref, double eps) {
    Mat K = kuka::stiffness_matrix([&](const Vec &qq, const Vec &dqq) { return control_torque(0.0, qq, dqq, ref); },
                                   q, dq, eps);
    if (sim_.options.gravity_comp) K -= sim_.gravity_jacobian(q);
    return K;
  }

  // Runner._update_margin for a compiled law, in one call: the plant's M(q) (CRBA), K_eff and
  // D_eff as above, and stability.feedback_margin. What took ~100 µs of numpy calls per
  // update (every 0.1 s: ~1 µs per tick at 1 kHz) takes a few µs.
  double margin(const Vec &q, const Vec &dq, const RowArray &p, const RowArray &v, const RowArray &a, double dt,
                double eps_q, double eps_dq) {
    return margin_at(q, dq, checked_reference(p, v, a), dt, eps_q, eps_dq);
  }

  double margin_at(const Vec &q, const Vec &dq, const Reference &ref, double dt, double eps_q, double eps_dq) {
    const Mat K = stiffness_at(q, dq, ref, eps_q);
    const Mat D = damping_at(q, dq, ref, eps_dq);
    Mat M = pin::crba(sim_.model, sim_.data, q);
    symmetrize_upper(M);
    return kuka::feedback_margin(K, D, M, dt);
  }

  Vec torque(const Vec &q, const Vec &dq, const RowArray &p, const RowArray &v, const RowArray &a) {
    return control_torque(0.0, q, dq, checked_reference(p, v, a));
  }
  Vec aba(const Vec &q, const Vec &dq, const Vec &tau) { return pin::aba(sim_.model, sim_.data, q, dq, tau); }

  // Simulator::tick_dynamics (for tests): (g(q), q̈) as the fused tick computes them.
  py::tuple tick_dynamics(const Vec &q, const Vec &dq, const Vec &u, bool chain) {
    Vec g, qdd;
    sim_.tick_dynamics(q, dq, u, chain, g, qdd);
    return py::make_tuple(g, qdd);
  }
  bool chain() const { return sim_.chain(); }

  Vec q() const { return sim_.q; }
  Vec dq() const { return sim_.dq; }
  Vec ddq() const { return sim_.ddq; }
  Vec tau_applied() const { return sim_.tau_applied; }
  long steps() const { return sim_.steps; }
  bool at_limit() const { return sim_.at_limit; }
  bool saturated() const { return sim_.saturated; }
  long saturated_ticks() const { return saturated_ticks_; }
  int nq() const { return n_; }

 private:
  // The plant: the arm rebuilt from the arrays, with its ee frame, and its limits.
  static Simulator make_plant(const std::vector<int> &parents, const std::vector<std::string> &joint_types,
                              const Mat &axes, const std::vector<Mat> &rotations, const Mat &translations,
                              const Vec &masses, const Mat &levers, const std::vector<Mat> &inertias,
                              const Vec &armature, int ee_parent, const Mat &ee_rotation, const Vec &ee_translation,
                              const Vec &gravity, const Vec &tau_max, const Vec &q_lower, const Vec &q_upper,
                              const Vec &damping) {
    Model model = build_model(parents, joint_types, axes, rotations, translations, masses, levers, inertias, armature,
                              gravity);
    const pin::FrameIndex ee = add_ee_frame(model, ee_parent, ee_rotation, ee_translation);
    return Simulator(std::move(model), ee, tau_max, q_lower, q_upper, damping);
  }

  void use_plan_rows(bool joint_space) {
    joint_space_ = joint_space;
    ref_dim_ = joint_space ? n_ : 3;
    des_cache_valid_ = false;
  }

  // τ of the controller at (t, q, q̇) on plan row `ref` [N·m] (Controller.compute).
  Vec control_torque(double t, const Vec &q, const Vec &dq, const Reference &ref) {
    if (user_) return user_->torque(t, q, dq, ref, ref_dim_);
    if (!law_) throw std::logic_error("set_controller() or set_user_controller() first");
    const ControllerModel m{cmodel_, dc_, sim_.ee};
    return std::visit([&](const auto &law) { return law.torque(m, q, dq, ref); }, *law_);
  }

  Reference checked_reference(const RowArray &p, const RowArray &v, const RowArray &a) const {
    if (p.size() != ref_dim_ || v.size() != ref_dim_ || a.size() != ref_dim_)
      throw std::invalid_argument("the plan row p, v, a needs " + std::to_string(ref_dim_) + " values each (" +
                                  (joint_space_ ? "joint" : "task") + " space), got " + std::to_string(p.size()) +
                                  ", " + std::to_string(v.size()) + ", " + std::to_string(a.size()));
    return {p.data(), v.data(), a.data()};
  }

  // One log row: the state at t, the motor torque held over [t, t + dt), the reference
  // (Controller.desired) and the ee state (Simulator.ee_state).
  // `xd_row`: this row's (x_des, ẋ_des) from desired_ee's table, or nullptr (computed now).
  void log_row(long row, double t, const Vec &tau, const Reference &ref, bool saturated,
               const double *xd_row = nullptr) {
    log_.t[row] = t;
    std::memcpy(log_.q + row * n_, sim_.q.data(), sizeof(double) * n_);
    std::memcpy(log_.dq + row * n_, sim_.dq.data(), sizeof(double) * n_);
    std::memcpy(log_.tau + row * n_, tau.data(), sizeof(double) * n_);
    if (xd_row != nullptr) {  // (a joint-space law: its row and the ee point of the table)
      std::memcpy(log_.q_des + row * n_, ref.p, sizeof(double) * n_);
      std::memcpy(log_.dq_des + row * n_, ref.v, sizeof(double) * n_);
      std::memcpy(log_.x_des + row * 3, xd_row, sizeof(double) * 3);
      std::memcpy(log_.dx_des + row * 3, xd_row + 3, sizeof(double) * 3);
    } else {
      desired(sim_.q, ref, log_.q_des + row * n_, log_.dq_des + row * n_, log_.x_des + row * 3,
              log_.dx_des + row * 3);
    }
    Vec3 x, dx;
    sim_.ee_state(x, dx);
    std::memcpy(log_.x + row * 3, x.data(), sizeof(double) * 3);
    std::memcpy(log_.dx + row * 3, dx.data(), sizeof(double) * 3);
    log_.saturated[row] = saturated;
    log_.at_limit[row] = sim_.at_limit;  // from the previous tick's advance, as in Python
    if (log_.n_state > 0) {  // the law's state at t, zero-padded (Log.append)
      double *out = log_.state + row * log_.n_state;
      std::fill(out, out + log_.n_state, 0.0);
      if (law_) {
        const Vec s = kuka::law_state(*law_);
        std::memcpy(out, s.data(), sizeof(double) * std::min<long>(s.size(), log_.n_state));
      }
    }
  }

  // Controller.desired: the reference row to log. A joint-space law logs its row and the ee
  // point it implies; a task-space one its row, q_des = q and q̇_des = J⁺ẋd (resolved rate:
  // its own θ̇d, ResolvedRate.desired).
  void desired(const Vec &q, const Reference &ref, double *q_des, double *dq_des, double *x_des, double *dx_des) {
    const Eigen::Index n = n_;
    Eigen::Map<Vec> qd_out(q_des, n), dqd_out(dq_des, n);
    Eigen::Map<Vec3> xd_out(x_des), dxd_out(dx_des);
    if (joint_space_) {
      qd_out = Eigen::Map<const Vec>(ref.p, n);
      dqd_out = Eigen::Map<const Vec>(ref.v, n);
      desired_point(ref.p, ref.v, x_des, dx_des);
      return;
    }
    Eigen::Map<const Vec3> xd(ref.p), dxd(ref.v);
    qd_out = q;
    const ResolvedRate *rrc = law_ ? std::get_if<ResolvedRate>(&*law_) : nullptr;
    if (rrc != nullptr) {
      dqd_out = rrc->joint_velocity_command(ControllerModel{cmodel_, dc_, sim_.ee}, q, ref);
    } else {
      Vec3 x;
      Mat3X J;
      ee_kinematics(sim_.model, dd_, sim_.ee, q, x, J);
      dqd_out = damped_pinv(J, 0.02) * dxd;
    }
    xd_out = xd;
    dxd_out = dxd;
  }

  // The ee point a joint-space plan row implies: x_des = fk(q_des), ẋ_des = J(q_des)·q̇_des
  // [m, m/s], written to x_out[0..3), dx_out[0..3). One function for the tick and the table
  // (desired_ee), so both give the same bits. A hold repeats the same q_des: FK only when it
  // changes.
  void desired_point(const double *qd, const double *dqd, double *x_out, double *dx_out) {
    const Eigen::Index n = n_;
    if (!des_cache_valid_ || std::memcmp(des_q_.data(), qd, sizeof(double) * n) != 0) {
      des_q_ = Eigen::Map<const Vec>(qd, n);
      ee_kinematics(sim_.model, dd_, sim_.ee, des_q_, des_x_, des_J_);
      des_cache_valid_ = true;
    }
    Eigen::Map<Vec3> x(x_out), dx(dx_out);
    x = des_x_;
    dx = des_J_ * Eigen::Map<const Vec>(dqd, n);
  }

 public:
  // The table of desired_point over plan rows p, v (m × n, C order): m × 6 (x_des, ẋ_des),
  // for run's x_des_rows. A sweep's runs share one motion: its ee points are computed once
  // per process (engines.desired_ee_table), not at every moving tick of every run.
  py::array_t<double> desired_ee(const RowArray &p, const RowArray &v) {
    if (!joint_space_) throw std::invalid_argument("desired_ee is for a joint-space law");
    if (p.ndim() != 2 || v.ndim() != 2 || p.shape(1) != n_ || v.shape(1) != n_ || p.shape(0) != v.shape(0))
      throw std::invalid_argument("p and v must be arrays of the same rows of " + std::to_string(n_) + " values");
    const long m = static_cast<long>(p.shape(0));
    py::array_t<double> out({m, 6L});
    double *o = out.mutable_data();
    const double *P = p.data(), *V = v.data();
    for (long i = 0; i < m; ++i) desired_point(P + i * n_, V + i * n_, o + 6 * i, o + 6 * i + 3);
    return out;
  }

 private:
  Simulator sim_;  // the plant and its state
  int n_ = 0;
  Model cmodel_;  // the controller's model (same joints and frames; inertias may differ)
  Data dc_, dd_;  // controller and desired-FK workspaces
  // the controller: one compiled law or a user's Python callable
  std::optional<BuiltinLaw> law_;
  std::optional<UserLaw> user_;
  long ref_dim_ = 0;  // plan row width: n (joint space) or 3 (task space)
  bool joint_space_ = false;
  long saturated_ticks_ = 0;  // consecutive saturated ticks (the chatter stop)
  // desired-FK cache (a joint-space hold)
  bool des_cache_valid_ = false;
  Vec des_q_;
  Vec3 des_x_;
  Mat3X des_J_;
  LogView log_;
};

}  // namespace kuka

PYBIND11_MODULE(_engine, m) {
  using kuka::Engine;
  m.doc() =
      "kuka-lab's compiled control tick (kuka_core/native/engine.cpp): the same controller + simulator + logging "
      "as the Python engine. Use it through kuka_core.engines.NativeEngine (checked arguments); SI units throughout.";

  py::object fields =
      py::make_tuple("status", "ticks", "rows", "t_stop", "guard", "guard_joint", "guard_value", "margins");
  py::object run_result = py::module_::import("collections").attr("namedtuple")("RunResult", fields);
  run_result.attr("__doc__") =
      "How Engine.run's block ended: status (STATUS), ticks advanced, rows logged (one more than ticks when the "
      "guard tripped inside a tick), t_stop [s] of a stop, the guard code (GUARDS), its joint (1-based; 0: none or "
      "non-finite) and value (|dq| [rad/s] or |ddq| [rad/s^2]); margins: the stability margins the block took, "
      "as (log row, margin, t [s]) tuples.";
  run_result.attr("__module__") = "kuka_core.native._engine";
  m.attr("RunResult") = run_result;
  kuka::run_result_type() = run_result.inc_ref();

  py::class_<Engine>(m, "Engine",
                     "One simulated arm with its controller: the plant (Pinocchio ABA), the controller's model, "
                     "the state (q, dq, t0 + steps * dt) and a view of the Python Log it writes rows into.")
      .def(py::init<const std::vector<int> &, const std::vector<std::string> &, const kuka::Mat &,
                    const std::vector<kuka::Mat> &, const kuka::Mat &, const kuka::Vec &, const kuka::Mat &,
                    const std::vector<kuka::Mat> &, const kuka::Vec &, int, const kuka::Mat &, const kuka::Vec &,
                    const kuka::Vec &, const kuka::Vec &, const kuka::Vec &, const kuka::Vec &, const kuka::Vec &>(),
           py::arg("parents"), py::arg("joint_types"), py::arg("axes"), py::arg("rotations"), py::arg("translations"),
           py::arg("masses"), py::arg("levers"), py::arg("inertias"), py::arg("armature"), py::arg("ee_parent"),
           py::arg("ee_rotation"), py::arg("ee_translation"), py::arg("gravity"), py::arg("tau_max"),
           py::arg("q_lower"), py::arg("q_upper"), py::arg("damping"),
           "Build the arm from a Robot's arrays (kuka_core.native.make_engine), n joints: parents (n ints, 0: the "
           "base), joint_types (Pinocchio shortnames: JointModelRX/RY/RZ/RevoluteUnaligned), axes (n x 3, for "
           "unaligned axes), joint placements rotations (n 3x3) and translations (n x 3) [m], link masses [kg], CoM "
           "levers (n x 3) [m], rotational inertias about the CoM (n 3x3) [kg m^2], armature [kg m^2], the ee frame "
           "(parent joint, rotation 3x3, translation [m]), gravity [m/s^2], effort limits tau_max [N m], position "
           "limits q_lower, q_upper [rad], viscous joint damping [N m s/rad].")
      .def("set_plant_armature", &Engine::set_plant_armature, py::arg("armature"),
           "Set the plant's joint armature (reflected rotor inertia) [kg m^2], from the next step on.")
      .def("set_controller_model", &Engine::set_controller_model, py::arg("masses"), py::arg("levers"),
           py::arg("inertias"), py::arg("armature"),
           "Set the controller's model: link masses [kg], CoM levers (n x 3) [m], rotational inertias about "
           "the CoM (n 3x3) [kg m^2] and armature [kg m^2]; kinematics stay the plant's.")
      .def("set_options", &Engine::set_options, py::arg("dt"), py::arg("substeps"), py::arg("integrator"),
           py::arg("gravity_comp"), py::arg("joint_damping"), py::arg("saturate"), py::arg("clamp_joint_limits"),
           py::arg("max_velocity"), py::arg("max_acceleration"),
           "The simulator's options (sim.SimOptions): control period dt [s] split into substeps physics steps, "
           "integrator 'semi_implicit_euler' or 'rk4', gravity compensation g(q) added to the command, the model's "
           "viscous joint damping, torque saturation at tau_max, joint limits clamped (else only flagged), and the "
           "guard: max_velocity [rad/s], max_acceleration [rad/s^2].")
      .def("set_controller", &Engine::set_controller, py::arg("kind"), py::arg("params"),
           "Use the compiled law of `kind` (KINDS[name]) with its parameters, a dict of the names LAWS[name]"
           "['params'] lists (arrays one value per joint or per task axis, SI units of the Python gains).")
      .def("set_law_state", &Engine::set_law_state, py::arg("state"),
           "Set the compiled law's state (Controller.state: as many values as the law has, none for a pure "
           "law); set_controller starts it at zero, so call it after each set_controller to keep it.")
      .def("set_controller_params", &Engine::set_controller_params, py::arg("params"),
           "New parameter values for the compiled law in use (a gains event): same names as set_controller's; "
           "the law's kind, the plan rows and the state are kept.")
      .def("set_user_controller", &Engine::set_user_controller, py::arg("fn"), py::arg("check"),
           py::arg("joint_space"), py::arg("columns") = false, py::arg("plan_rows") = true,
           "Use a Python callable fn(t, q, dq, p, v, a) -> n torques [N m] as the controller (called once per "
           "tick, with the GIL taken for the call only; every argument a fresh read-only float64 array, p, v, a "
           "the plan row, n wide if joint_space else 3). A result that is not n finite float64 values goes "
           "to check(t, out) -> n torques (NaN to stop the run). columns: q and dq as (n, 1) columns, and an "
           "(n, 1) float64 result taken as n values; plan_rows=False: p, v, a are None (fn reads no plan).")
      .def("set_state", &Engine::set_state, py::arg("q"), py::arg("dq"), py::arg("t0"), py::arg("steps"),
           "Set the state: joint positions q [rad] and velocities dq [rad/s] at t = t0 + steps * dt [s].")
      .def("set_flags", &Engine::set_flags, py::arg("at_limit"), py::arg("saturated"), py::arg("saturated_ticks"),
           "Set the last tick's flags (sim.StepFlags) and the count of consecutive saturated ticks (the chatter "
           "stop's).")
      .def("attach_log", &Engine::attach_log, py::arg("t"), py::arg("q"), py::arg("dq"), py::arg("q_des"),
           py::arg("dq_des"), py::arg("tau"), py::arg("x"), py::arg("x_des"), py::arg("dx"), py::arg("dx_des"),
           py::arg("saturated"), py::arg("at_limit"), py::arg("state"), py::arg("ring"),
           "Write rows into these arrays of a kuka_core.log.Log (kept alive here; C order, writeable, one "
           "capacity): t [s]; q [rad], dq [rad/s], q_des, dq_des, tau [N m] (n wide); x, x_des [m], dx, dx_des "
           "[m/s] (3 wide); the saturated and at_limit flags; state: the law's state (any width, 0: none; "
           "zero-padded). ring: wrap at the capacity (the dashboard's log).")
      .def("run", &Engine::run, py::arg("p"), py::arg("v"), py::arg("a"), py::arg("n"), py::arg("log_count"),
           py::arg("force"), py::arg("margin_unstable"), py::arg("chatter_ticks"), py::arg("margin_every") = 0,
           py::arg("next_margin") = 0, py::arg("margin_dt") = 0.0, py::arg("eps_q") = 0.0, py::arg("eps_dq") = 0.0,
           py::arg("x_des_rows") = py::none(),
           "Run up to n control ticks tracking plan rows p, v, a (at least n rows each, n or 3 wide), writing log "
           "rows from log_count on; force: a push at the ee point [N] (3 values) or None; a tick stops the block "
           "as chattering after chatter_ticks consecutive saturated ticks if margin_unstable. margin_every > 0 (a "
           "compiled law without state): also take the stability margin (see margin(), control period margin_dt "
           "[s], steps eps_q, eps_dq) before block ticks next_margin, next_margin + margin_every, ...; a margin "
           ">= 2 sets margin_unstable from there. x_des_rows (a joint-space law): the rows' desired ee points "
           "from desired_ee (n x 6: x_des, dx_des), logged as they are instead of computed per tick; None: "
           "computed. The GIL is released for blocks of 64 ticks or more. Returns a RunResult.")
      .def("desired_ee", &Engine::desired_ee, py::arg("p"), py::arg("v"),
           "The ee point each joint-space plan row implies, (m, 6): x_des = fk(q_des) [m] and dx_des = "
           "J(q_des) dq_des [m/s], as the tick logs them (the same bits), for plan rows p [rad], v [rad/s] (m x n).")
      .def("damping_matrix", &Engine::damping_matrix, py::arg("q"), py::arg("dq"), py::arg("p"), py::arg("v"),
           py::arg("a"), py::arg("eps"),
           "D_eff = -d tau / d dq [N m s/rad] at q [rad], dq [rad/s] on plan row p, v, a, by central differences "
           "with step eps [rad/s].")
      .def("stiffness_matrix", &Engine::stiffness_matrix, py::arg("q"), py::arg("dq"), py::arg("p"),
           py::arg("v"), py::arg("a"), py::arg("eps"),
           "K_eff = -d tau_motor / d q [N m/rad] (with the simulator's g(q) when gravity_comp is on) at q [rad], "
           "dq [rad/s] on plan row p, v, a, by central differences with step eps [rad].")
      .def("margin", &Engine::margin, py::arg("q"), py::arg("dq"), py::arg("p"), py::arg("v"), py::arg("a"),
           py::arg("dt"), py::arg("eps_q"), py::arg("eps_dq"),
           "The stability margin dt * lambda_max(M^-1 (D_eff + dt/2 K_eff)) at q [rad], dq [rad/s] on plan row p, v, "
           "a with control period dt [s]: the plant's M (CRBA), K_eff and D_eff by central differences with steps "
           "eps_q [rad] and eps_dq [rad/s] (stiffness_matrix, damping_matrix); inf when K or D is not finite or M "
           "not positive definite.")
      .def("torque", &Engine::torque, py::arg("q"), py::arg("dq"), py::arg("p"), py::arg("v"), py::arg("a"),
           "The controller's torque [N m] at q [rad], dq [rad/s] on plan row p, v, a (without the simulator's "
           "gravity compensation and saturation).")
      .def("tick_dynamics", &Engine::tick_dynamics, py::arg("q"), py::arg("dq"), py::arg("u"), py::arg("chain"),
           "(g(q) [N m], ddq [rad/s^2]) at q [rad], dq [rad/s] with joint torques u [N m] as the fused tick "
           "computes them: chain=True from the written-out chain dynamics (chain.hpp; raises for an arm that is "
           "not a chain of RX/RY/RZ joints), chain=False from Pinocchio's world-convention passes. For tests.")
      .def_property_readonly("chain", &Engine::chain,
                             "Whether the fused tick runs the written-out chain dynamics (chain.hpp) for this arm.")
      .def("aba", &Engine::aba, py::arg("q"), py::arg("dq"), py::arg("tau"),
           "The plant's forward dynamics ddq = ABA(q, dq, tau) [rad/s^2] (q [rad], dq [rad/s], tau [N m]; "
           "no damping, no saturation).")
      .def_property_readonly("q", &Engine::q, "Joint positions [rad] at the current t.")
      .def_property_readonly("dq", &Engine::dq, "Joint velocities [rad/s] at the current t.")
      .def_property_readonly("ddq", &Engine::ddq, "Joint accelerations of the last physics step [rad/s^2].")
      .def_property_readonly("tau_applied", &Engine::tau_applied, "The motor torque held over the last tick [N m].")
      .def_property_readonly("steps", &Engine::steps, "Control ticks since t0 (t = t0 + steps * dt).")
      .def_property_readonly("at_limit", &Engine::at_limit, "Whether a joint hit a position limit in the last tick.")
      .def_property_readonly("saturated", &Engine::saturated, "Whether the last tick's torque was clipped at tau_max.")
      .def_property_readonly("saturated_ticks", &Engine::saturated_ticks,
                             "Consecutive saturated ticks up to now (the chatter stop's count).")
      .def_property_readonly("law_state", &Engine::get_law_state,
                             "The compiled law's state now (empty for a pure law or a user's callback).")
      .def_property_readonly("nq", &Engine::nq, "The number of joints n.");

  // What kuka_core/native/__init__.py expects of this module (bumped when a binding changes):
  // a stale build from older sources is then reported as "rebuild", not as a TypeError.
  m.attr("API_VERSION") = 8;  // 3: law state (set_law_state/law_state); 4: set_controller_params (gains as data); 5: margin; 6: margins inside run; 7: desired_ee, run's x_des_rows; 8: tick_dynamics, chain
  auto [kinds, laws] = kuka::describe_builtin_laws();
  m.attr("KINDS") = kinds;  // {name: kind} of the compiled laws
  m.attr("LAWS") = laws;    // {name: {"kind", "space", "params", "stateful"}}
  m.attr("STATUS") = py::dict(py::arg("ok") = static_cast<int>(kuka::OK), py::arg("guard") = static_cast<int>(kuka::GUARD),
                              py::arg("nonfinite_torque") = static_cast<int>(kuka::NONFINITE_TORQUE),
                              py::arg("chatter") = static_cast<int>(kuka::CHATTER));
  m.attr("GUARDS") = py::dict(py::arg("none") = static_cast<int>(kuka::NONE),
                              py::arg("nonfinite") = static_cast<int>(kuka::NONFINITE),
                              py::arg("velocity") = static_cast<int>(kuka::VELOCITY),
                              py::arg("acceleration") = static_cast<int>(kuka::ACCELERATION));
}
