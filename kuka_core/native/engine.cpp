// kuka_core.native._engine: the control loop compiled (controller + simulator + logging per tick).
//
// Why: the Python loop spends ~25 µs per tick on interpreter overhead around 7-vectors
// (ABA itself is ~3 µs), which caps headless runs at 12–40× real time. This file runs the
// *same* tick as kuka_core/experiment.py + sim.py + controllers/*.py, formula for formula,
// on Pinocchio's C++ templates (header-only: nothing is linked against the pin wheel, the
// Python model is rebuilt here from its arrays), and the Python side keeps everything that
// is not per tick (events, planning, the stability margin's eigenvalues, metrics).
//
// The Python engine stays the reference: tests/test_native.py checks torques, ABA and whole
// runs of every controller against it. Formulas are documented in the Python modules; the
// comments here only say where the C++ must mirror a Python detail.

#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace py = pybind11;
namespace pin = pinocchio;

// Only the joint types the engine accepts. Every algorithm is instantiated over this
// variant, so 4 types (+ mimic, which Pinocchio's model code names) instead of the default
// collection's ~25: the build takes ~1 min instead of ~3½ on 2 cores, and ticks are ~4 %
// faster.
template <typename _Scalar, int _Options>
struct JointCollectionRevoluteTpl {
  typedef _Scalar Scalar;
  static constexpr int Options = _Options;
  typedef pin::JointModelRevoluteTpl<Scalar, Options, 0> JointModelRX;
  typedef pin::JointModelRevoluteTpl<Scalar, Options, 1> JointModelRY;
  typedef pin::JointModelRevoluteTpl<Scalar, Options, 2> JointModelRZ;
  typedef pin::JointModelRevoluteUnalignedTpl<Scalar, Options> JointModelRevoluteUnaligned;
  typedef pin::JointModelMimicTpl<Scalar, Options, JointCollectionRevoluteTpl> JointModelMimic;
  typedef boost::variant<JointModelRX, JointModelRY, JointModelRZ, JointModelRevoluteUnaligned,
                         boost::recursive_wrapper<JointModelMimic>>
      JointModelVariant;
  typedef pin::JointDataRevoluteTpl<Scalar, Options, 0> JointDataRX;
  typedef pin::JointDataRevoluteTpl<Scalar, Options, 1> JointDataRY;
  typedef pin::JointDataRevoluteTpl<Scalar, Options, 2> JointDataRZ;
  typedef pin::JointDataRevoluteUnalignedTpl<Scalar, Options> JointDataRevoluteUnaligned;
  typedef pin::JointDataMimicTpl<Scalar, Options, JointCollectionRevoluteTpl> JointDataMimic;
  typedef boost::variant<JointDataRX, JointDataRY, JointDataRZ, JointDataRevoluteUnaligned,
                         boost::recursive_wrapper<JointDataMimic>>
      JointDataVariant;
};
using Model = pin::ModelTpl<double, 0, JointCollectionRevoluteTpl>;
using Data = pin::DataTpl<double, 0, JointCollectionRevoluteTpl>;

using Vec = Eigen::VectorXd;
using Mat = Eigen::MatrixXd;
using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using Mat3X = Eigen::Matrix<double, 3, Eigen::Dynamic>;
using RowArray = py::array_t<double, py::array::c_style | py::array::forcecast>;

// A fresh read-only numpy copy of x[0..n): what a user's code receives (it can keep it, never
// write it, and it never aliases the engine's state or a reference block that is freed).
static py::array_t<double> frozen_copy(const double *x, Eigen::Index n) {
  py::array_t<double> a(static_cast<py::ssize_t>(n), x);
  py::detail::array_proxy(a.ptr())->flags &= ~py::detail::npy_api::NPY_ARRAY_WRITEABLE_;
  return a;
}

// USER: a Python callable per tick (a user's controller), called with the GIL held for the
// call only; it must return n finite torques (the Python wrapper checks and reports).
enum Kind { PD = 0, RRC = 1, IMPEDANCE = 2, COMPUTED_TORQUE = 3, OSC = 4, USER = 5 };
enum Status { OK = 0, GUARD = 1, NONFINITE_TORQUE = 2, CHATTER = 3 };
enum Guard { NONE = 0, NONFINITE = 1, VELOCITY = 2, ACCELERATION = 3 };

// (A + shift·I)⁻¹ for symmetric PSD 3×3 A by the adjugate (ik._inv_sym3, same expression).
static Mat3 inv_sym3(const Mat3 &A, double shift) {
  const double a = A(0, 0) + shift, b = A(0, 1), c = A(0, 2);
  const double d = A(1, 1) + shift, e = A(1, 2);
  const double f = A(2, 2) + shift;
  const double c00 = d * f - e * e, c01 = c * e - b * f, c02 = b * e - c * d;
  const double det = a * c00 + b * c01 + c * c02;
  if (!(det > 1e-300)) return (A + shift * Mat3::Identity()).inverse();
  Mat3 out;
  out << c00, c01, c02, c01, a * f - c * c, b * c - a * e, c02, b * c - a * e, a * d - b * b;
  return out / det;
}

// J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹ (ik.damped_pinv).
static Eigen::Matrix<double, Eigen::Dynamic, 3> damped_pinv(const Mat3X &J, double damping) {
  const Mat3 A = J * J.transpose();
  return J.transpose() * inv_sym3(A, damping * damping);
}

// Upper triangle copied onto the lower (robot.symmetrize_upper).
static void symmetrize_upper(Mat &A) {
  A.triangularView<Eigen::StrictlyLower>() = A.transpose().triangularView<Eigen::StrictlyLower>();
}

static Vec get_vec(const py::dict &d, const char *key, Eigen::Index n) {
  if (!d.contains(key)) throw std::invalid_argument(std::string("missing controller parameter ") + key);
  Vec v = py::cast<Vec>(d[key]);
  if (v.size() != n)
    throw std::invalid_argument(std::string("controller parameter ") + key + " has the wrong length");
  return v;
}
static double get_num(const py::dict &d, const char *key) {
  if (!d.contains(key)) throw std::invalid_argument(std::string("missing controller parameter ") + key);
  return py::cast<double>(d[key]);
}

struct LogView {
  // Raw pointers into the Python Log's arrays (kept alive by `owners`).
  std::vector<py::array> owners;
  double *t = nullptr, *q = nullptr, *dq = nullptr, *q_des = nullptr, *dq_des = nullptr, *tau = nullptr;
  double *x = nullptr, *x_des = nullptr, *dx = nullptr, *dx_des = nullptr;
  bool *saturated = nullptr, *at_limit = nullptr;
  long capacity = 0;
  bool ring = false;
};

class Engine {
 public:
  Engine(const std::vector<int> &parents, const std::vector<std::string> &joint_types, const Mat &axes,
         const std::vector<Mat> &rotations, const Mat &translations, const Vec &masses, const Mat &levers,
         const std::vector<Mat> &inertias, const Vec &armature, int ee_parent, const Mat &ee_rotation,
         const Vec &ee_translation, const Vec &gravity, const Vec &tau_max, const Vec &q_lower,
         const Vec &q_upper, const Vec &damping) {
    const size_t n = parents.size();
    if (joint_types.size() != n || rotations.size() != n || inertias.size() != n)
      throw std::invalid_argument("model arrays disagree on the joint count");
    for (size_t i = 0; i < n; ++i) {
      const pin::SE3 placement(Mat3(rotations[i]), Vec3(translations.row(i).transpose()));
      pin::JointIndex id;
      const std::string name = "j" + std::to_string(i + 1);
      const std::string &type = joint_types[i];
      if (type == "JointModelRX")
        id = model_.addJoint(parents[i], pin::JointModelRX(), placement, name);
      else if (type == "JointModelRY")
        id = model_.addJoint(parents[i], pin::JointModelRY(), placement, name);
      else if (type == "JointModelRZ")
        id = model_.addJoint(parents[i], pin::JointModelRZ(), placement, name);
      else if (type == "JointModelRevoluteUnaligned")
        id = model_.addJoint(parents[i], pin::JointModelRevoluteUnaligned(Vec3(axes.row(i).transpose())),
                             placement, name);
      else
        throw std::invalid_argument("joint type " + type + " is not supported by the native engine");
      // Assigned, not appended: appendBodyToJoint would re-express it through an SE3 action.
      model_.inertias[id] = Model::Inertia(masses[i], Vec3(levers.row(i).transpose()), Mat3(inertias[i]));
    }
    if (model_.nq != static_cast<int>(n) || model_.nv != static_cast<int>(n))
      throw std::invalid_argument("the native engine needs one revolute DOF per joint");
    model_.armature = armature;
    model_.gravity.linear(Vec3(gravity));
    ee_ = model_.addFrame(Model::Frame("ee", ee_parent, pin::SE3(Mat3(ee_rotation), Vec3(ee_translation)), pin::OP_FRAME));
    n_ = static_cast<int>(n);
    ds_ = Data(model_);
    cmodel_ = model_;  // the controller's model: the plant's until set_controller_model
    dc_ = Data(cmodel_);
    dd_ = Data(model_);
    tau_max_ = tau_max;
    inv_tau_max_ = tau_max.cwiseInverse();
    q_lower_ = q_lower;
    q_upper_ = q_upper;
    q_mid_ = 0.5 * (q_upper + q_lower);
    q_half_ = 0.5 * (q_upper - q_lower);
    damping_ = damping;
    q_ = Vec::Zero(n);
    dq_ = Vec::Zero(n);
    ddq_ = Vec::Zero(n);
    tau_applied_ = Vec::Zero(n);
  }

  // -- configuration -----------------------------------------------------------------
  // The plant's joint armature (reflected rotor inertia, kg·m²): ABA adds it to M's diagonal.
  // Takes effect at the next step; Data holds nothing that depends on it.
  void set_plant_armature(const Vec &armature) {
    if (armature.size() != n_ || !armature.allFinite() || (armature.array() < 0).any())
      throw std::invalid_argument("armature must be one finite value >= 0 per joint");
    model_.armature = armature;
  }

  // The controller's model (computed torque's M and h, osc's M⁻¹ and h, impedance's g): the
  // same kinematics as the plant with other link inertias and armature (a model mismatch).
  void set_controller_model(const Vec &masses, const Mat &levers, const std::vector<Mat> &inertias,
                            const Vec &armature) {
    if (masses.size() != n_ || levers.rows() != n_ || levers.cols() != 3 || static_cast<int>(inertias.size()) != n_ ||
        armature.size() != n_)
      throw std::invalid_argument("controller model arrays must have one entry per joint");
    if (!armature.allFinite() || (armature.array() < 0).any())
      throw std::invalid_argument("armature must be one finite value >= 0 per joint");
    for (int i = 0; i < n_; ++i)
      cmodel_.inertias[i + 1] = Model::Inertia(masses[i], Vec3(levers.row(i).transpose()), Mat3(inertias[i]));
    cmodel_.armature = armature;
    des_cache_valid_ = false;
  }

  void set_options(double dt, int substeps, const std::string &integrator, bool gravity_comp, bool joint_damping,
                   bool saturate, bool clamp, double max_velocity, double max_acceleration) {
    if (!(dt > 0) || substeps < 1) throw std::invalid_argument("dt must be > 0 and substeps ≥ 1");
    if (integrator != "semi_implicit_euler" && integrator != "rk4")
      throw std::invalid_argument("unknown integrator " + integrator);
    dt_ = dt;
    substeps_ = substeps;
    rk4_ = integrator == "rk4";
    gravity_comp_ = gravity_comp;
    joint_damping_ = joint_damping;
    saturate_ = saturate;
    clamp_ = clamp;
    max_velocity_ = max_velocity;
    v2_max_ = max_velocity * max_velocity;
    max_acceleration_ = max_acceleration;
    a2_max_ = max_acceleration * max_acceleration;
  }

  void set_controller(int kind, const py::dict &p) {
    const Eigen::Index n = n_;
    switch (kind) {
      case PD:
        a_ = get_vec(p, "P", n);
        b_ = get_vec(p, "D", n);
        break;
      case RRC:
        a3_ = get_vec(p, "P", 3);
        b_ = get_vec(p, "D", n);
        k_null_ = get_num(p, "k_null");
        nullspace_ = py::cast<bool>(p["nullspace"]);
        theta0_ = get_vec(p, "theta0", n);
        pinv_damping_ = get_num(p, "damping");
        break;
      case IMPEDANCE:
        a3_ = get_vec(p, "K", 3);
        b3_ = get_vec(p, "d", 3);
        b_ = get_vec(p, "D", n);
        joint_damping_term_ = py::cast<bool>(p["joint_damping"]);
        break;
      case COMPUTED_TORQUE:
        a_ = get_vec(p, "Kp", n);
        b_ = get_vec(p, "Kd", n);
        break;
      case OSC:
        a3_ = get_vec(p, "Kp", 3);
        b3_ = get_vec(p, "Kd", 3);
        k_null_ = get_num(p, "k_null");
        d_null_ = get_num(p, "d_null");
        nullspace_ = py::cast<bool>(p["nullspace"]);
        theta0_ = get_vec(p, "theta0", n);
        reg_ = get_num(p, "reg");
        max_posture_error_ = get_num(p, "max_posture_error");
        break;
      default:
        throw std::invalid_argument("unknown controller kind " + std::to_string(kind));
    }
    kind_ = kind;
    ref_dim_ = (kind == PD || kind == COMPUTED_TORQUE) ? n_ : 3;
    joint_space_ = ref_dim_ == n_;
    user_fn_ = py::none();
    user_check_ = py::none();
    des_cache_valid_ = false;
  }

  // A user's controller: fn(t, q, dq, p, v, a) -> n torques, with the reference rows of the
  // plan it tracks ("joint": n wide, "task": 3 wide). A float64 (n,) array of finite values is
  // taken as it is (the common case, checked here in ns); anything else goes to check(t, out),
  // the Python wrapper (kuka_core/user_controller.py) that converts a list or an (n, 1) column
  // or makes the sentence for a bad value and returns NaN torques, which stop the run as
  // NONFINITE_TORQUE. Neither callable raises here.
  void set_user_controller(py::function fn, py::function check, bool joint_space) {
    kind_ = USER;
    joint_space_ = joint_space;
    ref_dim_ = joint_space ? n_ : 3;
    user_fn_ = std::move(fn);
    user_check_ = std::move(check);
    des_cache_valid_ = false;
  }

  void set_state(const Vec &q, const Vec &dq, double t0, long steps) {
    if (q.size() != n_ || dq.size() != n_) throw std::invalid_argument("state has the wrong length");
    q_ = q;
    dq_ = dq;
    t0_ = t0;
    steps_ = steps;
  }
  void set_flags(bool at_limit, bool saturated, long saturated_ticks) {
    at_limit_ = at_limit;
    saturated_ = saturated;
    saturated_ticks_ = saturated_ticks;
  }

  void attach_log(py::array_t<double> t, py::array_t<double> q, py::array_t<double> dq, py::array_t<double> q_des,
                  py::array_t<double> dq_des, py::array_t<double> tau, py::array_t<double> x,
                  py::array_t<double> x_des, py::array_t<double> dx, py::array_t<double> dx_des,
                  py::array_t<bool> saturated, py::array_t<bool> at_limit, bool ring) {
    const long cap = static_cast<long>(t.shape(0));
    auto check = [&](py::array &a, long cols) {
      const bool ok = a.ndim() == (cols == 0 ? 1 : 2) && a.shape(0) == cap && (cols == 0 || a.shape(1) == cols) &&
                      (a.flags() & py::array::c_style) && a.writeable();
      if (!ok) throw std::invalid_argument("log arrays must be C-contiguous, writeable and of one capacity");
    };
    LogView v;
    v.owners = {t, q, dq, q_des, dq_des, tau, x, x_des, dx, dx_des, saturated, at_limit};
    const long cols[] = {0, n_, n_, n_, n_, n_, 3, 3, 3, 3, 0, 0};
    for (size_t i = 0; i < v.owners.size(); ++i) check(v.owners[i], cols[i]);
    v.t = t.mutable_data();
    v.q = q.mutable_data();
    v.dq = dq.mutable_data();
    v.q_des = q_des.mutable_data();
    v.dq_des = dq_des.mutable_data();
    v.tau = tau.mutable_data();
    v.x = x.mutable_data();
    v.x_des = x_des.mutable_data();
    v.dx = dx.mutable_data();
    v.dx_des = dx_des.mutable_data();
    v.saturated = saturated.mutable_data();
    v.at_limit = at_limit.mutable_data();
    v.capacity = cap;
    v.ring = ring;
    log_ = std::move(v);
  }

  // -- the controllers (controllers/*.py `compute`) ------------------------------------
  // Task kinematics at q in data d: x and the 3×n world-aligned Jacobian.
  // (Kinematics only: model_ and cmodel_ share joints and frames, so either Data works.)
  void kinematics(Data &d, const Vec &q, Vec3 &x, Mat3X &J) {
    Mat J6 = Mat::Zero(6, n_);
    pin::computeFrameJacobian(model_, d, q, ee_, pin::LOCAL_WORLD_ALIGNED, J6);
    x = pin::updateFramePlacement(model_, d, ee_).translation();
    J = J6.topRows<3>();
  }

  Vec compute(double t, const Vec &q, const Vec &dq, const double *p, const double *v, const double *acc) {
    const Eigen::Index n = n_;
    switch (kind_) {
      case USER: {
        py::gil_scoped_acquire gil;
        const long d = ref_dim_;
        try {
          py::object out = user_fn_(t, frozen_copy(q.data(), n), frozen_copy(dq.data(), n), frozen_copy(p, d),
                                    frozen_copy(v, d), frozen_copy(acc, d));
          if (py::isinstance<py::array_t<double>>(out)) {
            auto arr = py::reinterpret_borrow<py::array>(out);
            if (arr.ndim() == 1 && arr.shape(0) == n) {
              Vec tau(n);
              for (Eigen::Index i = 0; i < n; ++i) tau[i] = *static_cast<const double *>(arr.data(i));
              if (tau.allFinite()) return tau;
            }
          }
          Vec tau = py::cast<Vec>(user_check_(t, out));  // converted, or NaN with the reason kept
          if (tau.size() == n) return tau;
        } catch (py::error_already_set &) {  // the wrapper's own bug: NaN stops the run
        } catch (py::cast_error &) {
        }
        return Vec::Constant(n, std::numeric_limits<double>::quiet_NaN());
      }
      case PD: {
        Eigen::Map<const Vec> qd(p, n), dqd(v, n);
        return a_.cwiseProduct(qd - q) + b_.cwiseProduct(dqd - dq);
      }
      case COMPUTED_TORQUE: {
        Eigen::Map<const Vec> qd(p, n), dqd(v, n), ddqd(acc, n);
        const Vec ddq_ref = ddqd + a_.cwiseProduct(qd - q) + b_.cwiseProduct(dqd - dq);
        return pin::rnea(cmodel_, dc_, q, dq, ddq_ref);
      }
      case RRC: {
        return b_.cwiseProduct(rrc_command(q, p, v) - dq);
      }
      case IMPEDANCE: {
        Eigen::Map<const Vec3> xd(p), dxd(v);
        Vec3 x;
        Mat3X J;
        kinematics(dc_, q, x, J);
        const Vec3 force = a3_.cwiseProduct(xd - x) + b3_.cwiseProduct(dxd - J * dq);
        Vec tau = J.transpose() * force + pin::computeGeneralizedGravity(cmodel_, dc_, q);
        if (joint_damping_term_) tau -= b_.cwiseProduct(dq);
        return tau;
      }
      case OSC: {
        Eigen::Map<const Vec3> xd(p), dxd(v), ddxd(acc);
        pin::forwardKinematics(cmodel_, dc_, q, dq, Vec::Zero(n));
        pin::computeJointJacobians(cmodel_, dc_, q);
        pin::updateFramePlacements(cmodel_, dc_);
        Mat J6 = Mat::Zero(6, n);
        pin::getFrameJacobian(cmodel_, dc_, ee_, pin::LOCAL_WORLD_ALIGNED, J6);
        const Mat3X J = J6.topRows<3>();
        const Vec3 dJdq = pin::getFrameClassicalAcceleration(cmodel_, dc_, ee_, pin::LOCAL_WORLD_ALIGNED).linear();
        const Vec3 x = dc_.oMf[ee_].translation();
        Mat Minv = pin::computeMinverse(cmodel_, dc_, q);
        symmetrize_upper(Minv);
        const Eigen::Matrix<double, Eigen::Dynamic, 3> Minv_JT = Minv * J.transpose();
        const Mat3 Lambda = inv_sym3(J * Minv_JT, reg_);
        const Vec3 accel = ddxd + a3_.cwiseProduct(xd - x) + b3_.cwiseProduct(dxd - J * dq) - dJdq;
        Vec tau = J.transpose() * (Lambda * accel) + pin::nonLinearEffects(cmodel_, dc_, q, dq);
        if (nullspace_) {
          const Eigen::Matrix<double, Eigen::Dynamic, 3> J_bar = Minv_JT * Lambda;
          Mat M = pin::crba(cmodel_, dc_, q);
          symmetrize_upper(M);
          const Vec err = (theta0_ - q).cwiseMax(-max_posture_error_).cwiseMin(max_posture_error_);
          const Vec tau0 = M * (k_null_ * err - d_null_ * dq);
          tau += tau0 - J.transpose() * (J_bar.transpose() * tau0);
        }
        return tau;
      }
    }
    throw std::logic_error("no controller set");
  }

  // θ̇d = J⁺(P(xd − x) + ẋd) + k(I − J⁺J)(θ0 − θ) (rrc.joint_velocity_command).
  Vec rrc_command(const Vec &q, const double *p, const double *v) {
    Eigen::Map<const Vec3> xd(p), dxd(v);
    Vec3 x;
    Mat3X J;
    kinematics(dc_, q, x, J);
    const Eigen::Matrix<double, Eigen::Dynamic, 3> Jp = damped_pinv(J, pinv_damping_);
    Vec dq_des = Jp * (a3_.cwiseProduct(xd - x) + dxd);
    if (nullspace_) dq_des += k_null_ * ((Mat::Identity(n_, n_) - Jp * J) * (theta0_ - q));
    return dq_des;
  }

  // Controller.desired: the reference row to log.
  void desired(const Vec &q, const double *p, const double *v, double *q_des, double *dq_des, double *x_des,
               double *dx_des) {
    const Eigen::Index n = n_;
    Eigen::Map<Vec> qd_out(q_des, n), dqd_out(dq_des, n);
    Eigen::Map<Vec3> xd_out(x_des), dxd_out(dx_des);
    if (joint_space_) {
      Eigen::Map<const Vec> qd(p, n), dqd(v, n);
      // A hold repeats the same q_des every tick: FK only when it changes.
      if (!des_cache_valid_ || std::memcmp(des_q_.data(), p, sizeof(double) * n) != 0) {
        des_q_ = qd;
        kinematics(dd_, des_q_, des_x_, des_J_);
        des_cache_valid_ = true;
      }
      qd_out = qd;
      dqd_out = dqd;
      xd_out = des_x_;
      dxd_out = des_J_ * dqd;
      return;
    }
    Eigen::Map<const Vec3> xd(p), dxd(v);
    qd_out = q;
    if (kind_ == RRC) {
      dqd_out = rrc_command(q, p, v);
    } else {
      Vec3 x;
      Mat3X J;
      kinematics(dd_, q, x, J);
      dqd_out = damped_pinv(J, 0.02) * dxd;
    }
    xd_out = xd;
    dxd_out = dxd;
  }

  // -- the simulator (sim.py) ------------------------------------------------------------
  Vec acceleration(const Vec &q, const Vec &dq, const Vec &tau) {
    if (joint_damping_) return pin::aba(model_, ds_, q, dq, Vec(tau - damping_.cwiseProduct(dq)));
    return pin::aba(model_, ds_, q, dq, tau);
  }

  // One control tick of Simulator.advance; returns the guard code (state untouched on a trip).
  int advance(const Vec &tau_motor, const Vec3 *force) {
    tau_applied_ = tau_motor;
    const double h = dt_ / substeps_;
    Vec q = q_, dq = dq_, ddq = ddq_;
    bool at_limit = false;
    for (int s = 0; s < substeps_; ++s) {
      Vec tau_total = tau_motor;
      if (force != nullptr) {
        Vec3 x;
        Mat3X J;
        kinematics(ds_, q, x, J);
        tau_total = tau_motor + J.transpose() * (*force);
      }
      if (rk4_) {
        const Vec a1 = acceleration(q, dq, tau_total);
        const Vec v2 = dq + 0.5 * h * a1;
        const Vec a2 = acceleration(q + 0.5 * h * dq, v2, tau_total);
        const Vec v3 = dq + 0.5 * h * a2;
        const Vec a3 = acceleration(q + 0.5 * h * v2, v3, tau_total);
        const Vec v4 = dq + h * a3;
        const Vec a4 = acceleration(q + h * v3, v4, tau_total);
        const Vec q_new = q + (h / 6.0) * (dq + 2 * v2 + 2 * v3 + v4);
        const Vec dq_new = dq + (h / 6.0) * (a1 + 2 * a2 + 2 * a3 + a4);
        q = q_new;
        dq = dq_new;
        ddq = a1;
      } else {
        ddq = acceleration(q, dq, tau_total);
        dq = dq + h * ddq;
        q = q + h * dq;
      }
      if (!(dq.squaredNorm() <= v2_max_ && ddq.squaredNorm() <= a2_max_)) {
        const int g = guard(q, dq, ddq);
        if (g != NONE) return g;
      }
      if (((q - q_mid_).cwiseAbs() - q_half_).maxCoeff() > 0.0) {
        if (clamp_) {
          for (int j = 0; j < n_; ++j) {
            if (q[j] < q_lower_[j] && dq[j] < 0) dq[j] = 0.0;
            if (q[j] > q_upper_[j] && dq[j] > 0) dq[j] = 0.0;
          }
          q = q.cwiseMax(q_lower_).cwiseMin(q_upper_);
        }
        at_limit = true;
      }
    }
    q_ = q;
    dq_ = dq;
    ddq_ = ddq;
    steps_ += 1;
    at_limit_ = at_limit;
    return NONE;
  }

  int guard(const Vec &q, const Vec &dq, const Vec &ddq) {
    if (!(q.allFinite() && dq.allFinite() && ddq.allFinite())) {
      guard_joint_ = -1;
      guard_value_ = std::numeric_limits<double>::quiet_NaN();
      return NONFINITE;
    }
    Eigen::Index j;
    const double vmax = dq.cwiseAbs().maxCoeff(&j);
    if (vmax > max_velocity_) {
      guard_joint_ = static_cast<int>(j);
      guard_value_ = vmax;
      return VELOCITY;
    }
    const double amax = ddq.cwiseAbs().maxCoeff(&j);
    if (amax > max_acceleration_) {
      guard_joint_ = static_cast<int>(j);
      guard_value_ = amax;
      return ACCELERATION;
    }
    return NONE;
  }

  // -- the tick loop (Runner.tick) -------------------------------------------------------
  // Runs up to n ticks with reference rows ref_p/ref_v/ref_a (n × d, C order). Returns
  // (status, ticks advanced, rows logged, t of the stop, guard code, guard joint, guard value).
  py::tuple run(const RowArray &ref_p, const RowArray &ref_v, const RowArray &ref_a, long n, long log_count,
                const py::object &force_obj, bool margin_unstable, long chatter_ticks) {
    if (log_.t == nullptr) throw std::logic_error("attach_log() first");
    const long d = ref_dim_;
    for (const RowArray *r : {&ref_p, &ref_v, &ref_a})
      if (r->ndim() != 2 || r->shape(0) < n || r->shape(1) != d)
        throw std::invalid_argument("reference rows have the wrong shape");
    if (!log_.ring && log_count + n > log_.capacity) throw std::invalid_argument("log too small for this block");
    Vec3 force_vec;
    const Vec3 *force = nullptr;
    if (!force_obj.is_none()) {
      force_vec = py::cast<Vec3>(force_obj);
      force = &force_vec;
    }
    const double *P = ref_p.data(), *V = ref_v.data(), *A = ref_a.data();
    int status = OK, guard_code = NONE;
    long done = 0, rows = 0;
    double t_stop = t0_ + steps_ * dt_;
    {
      // Long blocks (headless runs) let other Python threads run meanwhile. A single tick
      // (the dashboard, 1000 calls/s) keeps the GIL: releasing it per call hands it to the
      // GUI threads and the sim thread then waits up to a switch interval to get it back.
      std::optional<py::gil_scoped_release> release;
      if (n >= 64 || kind_ == USER) release.emplace();  // USER re-takes it for each call only
      for (long i = 0; i < n; ++i) {
        const double t = t0_ + steps_ * dt_;  // as Simulator.t: from the step count
        const double *p = P + i * d, *v = V + i * d, *a = A + i * d;
        Vec tau = compute(t, q_, dq_, p, v, a);
        if (!(tau.dot(tau) < std::numeric_limits<double>::infinity())) {
          status = NONFINITE_TORQUE;
          t_stop = t;
          break;
        }
        // Simulator.command_torque
        if (gravity_comp_) tau += pin::computeGeneralizedGravity(model_, ds_, q_);
        bool sat = false;
        if (saturate_ && (tau.cwiseAbs().cwiseProduct(inv_tau_max_)).maxCoeff() > 1.0) {
          sat = true;
          tau = tau.cwiseMax(-tau_max_).cwiseMin(tau_max_);
        }
        saturated_ = sat;
        // Log row: the state at t and the torque held over [t, t + dt).
        const long row = log_.ring ? (log_count + rows) % log_.capacity : log_count + rows;
        log_.t[row] = t;
        std::memcpy(log_.q + row * n_, q_.data(), sizeof(double) * n_);
        std::memcpy(log_.dq + row * n_, dq_.data(), sizeof(double) * n_);
        std::memcpy(log_.tau + row * n_, tau.data(), sizeof(double) * n_);
        desired(q_, p, v, log_.q_des + row * n_, log_.dq_des + row * n_, log_.x_des + row * 3,
                log_.dx_des + row * 3);
        // Simulator.ee_state
        pin::forwardKinematics(model_, ds_, q_, dq_);
        const Vec3 x = pin::updateFramePlacement(model_, ds_, ee_).translation();
        const Vec3 dx = pin::getFrameVelocity(model_, ds_, ee_, pin::LOCAL_WORLD_ALIGNED).linear();
        std::memcpy(log_.x + row * 3, x.data(), sizeof(double) * 3);
        std::memcpy(log_.dx + row * 3, dx.data(), sizeof(double) * 3);
        log_.saturated[row] = sat;
        log_.at_limit[row] = at_limit_;  // from the previous tick's advance, as in Python
        rows += 1;
        guard_code = advance(tau, force);
        if (guard_code != NONE) {
          status = GUARD;
          t_stop = t0_ + steps_ * dt_ + dt_;  // Simulator._guard: self.t + dt
          break;
        }
        done += 1;
        saturated_ticks_ = sat ? saturated_ticks_ + 1 : 0;
        if (saturated_ticks_ >= chatter_ticks && margin_unstable) {
          status = CHATTER;
          t_stop = t0_ + steps_ * dt_;
          break;
        }
      }
    }
    return py::make_tuple(status, done, rows, t_stop, guard_code, guard_joint_ + 1, guard_value_);
  }

  // D_eff = −∂τ/∂q̇ by central differences of the controller (base.damping_matrix).
  Mat damping_matrix(const Vec &q, const Vec &dq, const RowArray &p, const RowArray &v, const RowArray &a,
                     double eps) {
    check_ref(p, v, a);
    Mat D(n_, n_);
    for (int i = 0; i < n_; ++i) {
      Vec dp = dq, dm = dq;
      dp[i] += eps;
      dm[i] -= eps;
      D.col(i) = -(compute(0.0, q, dp, p.data(), v.data(), a.data()) -
                   compute(0.0, q, dm, p.data(), v.data(), a.data())) / (2 * eps);
    }
    return D;
  }

  // K_eff = −∂τ_motor/∂q by central differences (base.stiffness_matrix): the controller plus
  // the simulator's gravity compensation g(q) when it is on (it is held over the tick too).
  Mat stiffness_matrix(const Vec &q, const Vec &dq, const RowArray &p, const RowArray &v, const RowArray &a,
                       double eps) {
    check_ref(p, v, a);
    Mat K(n_, n_);
    for (int i = 0; i < n_; ++i) {
      Vec qp = q, qm = q;
      qp[i] += eps;
      qm[i] -= eps;
      Vec tp = compute(0.0, qp, dq, p.data(), v.data(), a.data());
      Vec tm = compute(0.0, qm, dq, p.data(), v.data(), a.data());
      if (gravity_comp_) {
        tp += pin::computeGeneralizedGravity(model_, ds_, qp);
        tm += pin::computeGeneralizedGravity(model_, ds_, qm);
      }
      K.col(i) = -(tp - tm) / (2 * eps);
    }
    return K;
  }

  void check_ref(const RowArray &p, const RowArray &v, const RowArray &a) const {
    if (p.size() != ref_dim_ || v.size() != ref_dim_ || a.size() != ref_dim_)
      throw std::invalid_argument("reference has the wrong length");
  }

  Vec torque(const Vec &q, const Vec &dq, const RowArray &p, const RowArray &v, const RowArray &a) {
    check_ref(p, v, a);
    return compute(0.0, q, dq, p.data(), v.data(), a.data());
  }
  Vec aba(const Vec &q, const Vec &dq, const Vec &tau) { return pin::aba(model_, ds_, q, dq, tau); }

  Vec q() const { return q_; }
  Vec dq() const { return dq_; }
  Vec ddq() const { return ddq_; }
  Vec tau_applied() const { return tau_applied_; }
  long steps() const { return steps_; }
  bool at_limit() const { return at_limit_; }
  bool saturated() const { return saturated_; }
  long saturated_ticks() const { return saturated_ticks_; }
  int nq() const { return n_; }

 private:
  Model model_;   // the simulated plant
  Model cmodel_;  // the controller's model (same joints and frames; inertias may differ)
  Data ds_, dc_, dd_;  // simulator, controller, desired-FK workspaces
  pin::FrameIndex ee_ = 0;
  int n_ = 0;
  Vec tau_max_, inv_tau_max_, q_lower_, q_upper_, q_mid_, q_half_, damping_;
  // options
  double dt_ = 1e-3, max_velocity_ = 100.0, max_acceleration_ = 1e6, v2_max_ = 1e4, a2_max_ = 1e12;
  int substeps_ = 1;
  bool rk4_ = false, gravity_comp_ = true, joint_damping_ = false, saturate_ = true, clamp_ = true;
  // controller
  int kind_ = -1;
  long ref_dim_ = 0;
  Vec a_, b_, theta0_;
  Vec3 a3_ = Vec3::Zero(), b3_ = Vec3::Zero();
  double k_null_ = 0, d_null_ = 0, pinv_damping_ = 0.02, reg_ = 1e-3, max_posture_error_ = 0.2;
  bool nullspace_ = false, joint_damping_term_ = false, joint_space_ = false;
  py::object user_fn_ = py::none();
  py::object user_check_ = py::none();
  // desired-FK cache
  bool des_cache_valid_ = false;
  Vec des_q_;
  Vec3 des_x_;
  Mat3X des_J_;
  // state
  Vec q_, dq_, ddq_, tau_applied_;
  double t0_ = 0.0;
  long steps_ = 0, saturated_ticks_ = 0;
  bool at_limit_ = false, saturated_ = false;
  int guard_joint_ = -1;
  double guard_value_ = 0.0;
  LogView log_;
};

PYBIND11_MODULE(_engine, m) {
  m.doc() = "kuka-lab's compiled control tick (see kuka_core/native/engine.cpp)";
  py::class_<Engine>(m, "Engine")
      .def(py::init<const std::vector<int> &, const std::vector<std::string> &, const Mat &, const std::vector<Mat> &,
                    const Mat &, const Vec &, const Mat &, const std::vector<Mat> &, const Vec &, int, const Mat &,
                    const Vec &, const Vec &, const Vec &, const Vec &, const Vec &, const Vec &>())
      .def("set_plant_armature", &Engine::set_plant_armature, py::arg("armature"),
           "Set the plant's joint armature (reflected rotor inertia) [kg m^2], from the next step on.")
      .def("set_controller_model", &Engine::set_controller_model, py::arg("masses"), py::arg("levers"),
           py::arg("inertias"), py::arg("armature"),
           "Set the controller's model: link masses [kg], CoM levers (n x 3) [m], rotational inertias about "
           "the CoM (n 3x3) [kg m^2] and armature [kg m^2]; kinematics stay the plant's.")
      .def("set_options", &Engine::set_options)
      .def("set_controller", &Engine::set_controller)
      .def("set_state", &Engine::set_state)
      .def("set_flags", &Engine::set_flags)
      .def("attach_log", &Engine::attach_log)
      .def("run", &Engine::run)
      .def("set_user_controller", &Engine::set_user_controller, py::arg("fn"), py::arg("check"),
           py::arg("joint_space"),
           "Use a Python callable fn(t, q, dq, p, v, a) -> n torques as the controller (called once per "
           "tick, with the GIL taken for the call only). A result that is not n finite float64 values goes "
           "to check(t, out) -> n torques (NaN to stop the run).")
      .def("damping_matrix", &Engine::damping_matrix, py::arg("q"), py::arg("dq"), py::arg("p"), py::arg("v"),
           py::arg("a"), py::arg("eps"), "D_eff = -d tau / d dq by central differences [N m s/rad].")
      .def("stiffness_matrix", &Engine::stiffness_matrix, py::arg("q"), py::arg("dq"), py::arg("p"),
           py::arg("v"), py::arg("a"), py::arg("eps"),
           "K_eff = -d tau_motor / d q by central differences (with the simulator's g(q) when on) [N m/rad].")
      .def("torque", &Engine::torque)
      .def("aba", &Engine::aba)
      .def_property_readonly("q", &Engine::q)
      .def_property_readonly("dq", &Engine::dq)
      .def_property_readonly("ddq", &Engine::ddq)
      .def_property_readonly("tau_applied", &Engine::tau_applied)
      .def_property_readonly("steps", &Engine::steps)
      .def_property_readonly("at_limit", &Engine::at_limit)
      .def_property_readonly("saturated", &Engine::saturated)
      .def_property_readonly("saturated_ticks", &Engine::saturated_ticks)
      .def_property_readonly("nq", &Engine::nq);
  m.attr("KINDS") = py::dict(py::arg("pd") = static_cast<int>(PD), py::arg("rrc") = static_cast<int>(RRC),
                             py::arg("impedance") = static_cast<int>(IMPEDANCE),
                             py::arg("computed_torque") = static_cast<int>(COMPUTED_TORQUE),
                             py::arg("osc") = static_cast<int>(OSC));
}
