// Forward dynamics of a serial chain of axis-aligned revolute joints, written out for it:
// the fused tick's ABA (sim.hpp) when the plant is such a chain (every bundled arm is).
//
// The algorithm is Pinocchio's world-convention ABA (Featherstone's articulated-body
// algorithm with every spatial quantity expressed at the world origin, so the backward pass
// adds articulated inertias without transforming them), with what a chain of RX/RY/RZ joints
// allows spelled out in fixed-size Eigen types:
//
//   pass 1 (base → tip), body i on joint j = i − 1, parent λ = i − 1, axis k ∈ {x, y, z}:
//     ᵒRᵢ = ᵒR_λ·R_placement·Rot_k(q_j),  ᵒpᵢ = ᵒR_λ·p_placement + ᵒp_λ
//     Sᵢ = (ᵒpᵢ × zᵢ, zᵢ),  zᵢ = ᵒRᵢ·e_k                    (the joint's world motion axis)
//     vᵢ = v_λ + Sᵢ·q̇_j,  cᵢ = v_λ × Sᵢ·q̇_j                (spatial velocity, bias accel.)
//     Yᵢ = ᵒIᵢ (6×6, world),  fᵢ = vᵢ ×* (Yᵢ·vᵢ)            (articulated inertia, bias force)
//     and, if asked, the RNEA gravity torque g = Sᵢᵀ·Σ_{k ⪰ i} Y_k·(−g₀) (one backward sum);
//   pass 2 (tip → base):
//     u_j = τ_j − Sᵢᵀ·fᵢ,  Uᵢ = Yᵢ·Sᵢ,  Dᵢ = Sᵢᵀ·Uᵢ + armature_j
//     Y_λ += Yᵢ − Uᵢ·Uᵢᵀ/Dᵢ,  f_λ += fᵢ + (Yᵢ − Uᵢ·Uᵢᵀ/Dᵢ)·cᵢ + Uᵢ·u_j/Dᵢ
//   pass 3 (base → tip), a₀ = −g₀:
//     a'ᵢ = a_λ + cᵢ,  q̈_j = (u_j − Uᵢᵀ·a'ᵢ)/Dᵢ,  aᵢ = a'ᵢ + Sᵢ·q̈_j.
//
// Units: q [rad], q̇ [rad/s], τ [N·m], q̈ [rad/s²]; spatial vectors are (linear, angular) as in
// Pinocchio. The inertias, placements and armature are read from the Model at every call (the
// armature can change mid-run), so nothing here goes stale. The numbers agree with
// pinocchio::aba to rounding (the sums run in another order), not bit for bit:
// tests/test_native.py checks ≤ 1e-12 relative on random states of every bundled arm.
#pragma once

#include <Eigen/Core>

#include <array>
#include <cmath>

#include "model.hpp"

namespace kuka {

class ChainDynamics {
 public:
  static constexpr int kMaxJoints = 12;
  using Vec6 = Eigen::Matrix<double, 6, 1>;
  using Mat6 = Eigen::Matrix<double, 6, 6>;

  // Whether `model` is such a chain: joint i's parent is joint i − 1, every joint an RX, RY or
  // RZ (one q and one q̇ each), at most kMaxJoints of them.
  static bool accepts(const Model &model) {
    const int nj = model.njoints - 1;
    if (nj < 1 || nj > kMaxJoints || model.nq != nj || model.nv != nj) return false;
    for (int i = 1; i <= nj; ++i) {
      if (model.parents[static_cast<size_t>(i)] != static_cast<pin::JointIndex>(i - 1)) return false;
      if (axis_of(model.joints[static_cast<size_t>(i)].shortname()) < 0) return false;
    }
    return true;
  }

  // Set up for `model` (accepts(model) must hold).
  void init(const Model &model) {
    n_ = model.njoints - 1;
    for (int i = 1; i <= n_; ++i) axis_[i] = axis_of(model.joints[static_cast<size_t>(i)].shortname());
    R_[0].setIdentity();
    p_[0].setZero();
    v_[0].setZero();
  }

  // Pass 1 at (q, q̇); with `g` non-null, also g(q) [N·m] into it (n values).
  void begin(const Model &model, const double *q, const double *dq, double *g) {
    const Eigen::Vector3d a0 = -model.gravity.linear();  // the base's acceleration that stands for gravity
    for (int i = 1; i <= n_; ++i) {
      const auto &pl = model.jointPlacements[static_cast<size_t>(i)];
      const int k = axis_[i], a = (k + 1) % 3, b = (k + 2) % 3;
      const double c = std::cos(q[i - 1]), s = std::sin(q[i - 1]);
      const Mat3 A = R_[i - 1] * pl.rotation();
      // Rot_k(θ) maps e_a → c·e_a + s·e_b and e_b → −s·e_a + c·e_b, keeps e_k.
      R_[i].col(a) = c * A.col(a) + s * A.col(b);
      R_[i].col(b) = c * A.col(b) - s * A.col(a);
      R_[i].col(k) = A.col(k);
      p_[i] = R_[i - 1] * pl.translation() + p_[i - 1];
      const Vec3 z = R_[i].col(k);
      S_[i].head<3>() = p_[i].cross(z);
      S_[i].tail<3>() = z;
      const Vec6 vj = S_[i] * dq[i - 1];
      v_[i] = v_[i - 1] + vj;
      c_[i] = cross_motion(v_[i - 1], vj);
      // the body's inertia at the world origin: m, c_w = ᵒR·c + ᵒp, I_w = ᵒR·Ī·ᵒRᵀ (about the CoM)
      const auto &I = model.inertias[static_cast<size_t>(i)];
      const double m = I.mass();
      const Vec3 cw = R_[i] * I.lever() + p_[i];
      const Mat3 Iw = R_[i] * I.inertia().matrix() * R_[i].transpose();
      const Mat3 C = skew(cw);
      Mat6 &Y = Y_[i];
      Y.topLeftCorner<3, 3>() = m * Mat3::Identity();
      Y.topRightCorner<3, 3>() = -m * C;
      Y.bottomLeftCorner<3, 3>() = m * C;
      Y.bottomRightCorner<3, 3>() = Iw - m * C * C;
      const Vec6 h = Y * v_[i];
      f_[i] = cross_force(v_[i], h);
      if (g != nullptr) {  // Y·(a0, 0) = (m·a0, m·c_w × a0)
        fg_[i].head<3>() = m * a0;
        fg_[i].tail<3>() = m * cw.cross(a0);
      }
    }
    if (g != nullptr) {
      for (int i = n_; i >= 1; --i) {
        g[i - 1] = S_[i].dot(fg_[i]);
        if (i > 1) fg_[i - 1] += fg_[i];
      }
    }
  }

  // Passes 2 and 3 with joint torques u [N·m] (n values): q̈ into ddq [rad/s²].
  void finish(const Model &model, const double *u, double *ddq) {
    for (int i = n_; i >= 1; --i) {
      const Vec6 U = Y_[i] * S_[i];
      const double Dinv = 1.0 / (S_[i].dot(U) + model.armature[i - 1]);
      u_[i] = u[i - 1] - S_[i].dot(f_[i]);
      UDinv_[i] = U * Dinv;
      Dinv_[i] = Dinv;
      if (i > 1) {
        Y_[i].noalias() -= UDinv_[i] * U.transpose();
        f_[i - 1] += f_[i] + Y_[i] * c_[i] + UDinv_[i] * u_[i];
        Y_[i - 1] += Y_[i];
      }
    }
    Vec6 acc;
    acc.head<3>() = -model.gravity.linear();
    acc.tail<3>().setZero();
    for (int i = 1; i <= n_; ++i) {
      acc += c_[i];
      const double qdd = Dinv_[i] * u_[i] - UDinv_[i].dot(acc);
      acc += S_[i] * qdd;
      ddq[i - 1] = qdd;
    }
  }

  // World placement and spatial velocity (at the world origin) of body i (1-based) after begin.
  const Mat3 &rotation(int i) const { return R_[i]; }
  const Vec3 &translation(int i) const { return p_[i]; }
  const Vec6 &velocity(int i) const { return v_[i]; }

 private:
  static int axis_of(const std::string &shortname) {
    if (shortname == "JointModelRX") return 0;
    if (shortname == "JointModelRY") return 1;
    if (shortname == "JointModelRZ") return 2;
    return -1;
  }
  static Mat3 skew(const Vec3 &w) {
    Mat3 C;
    C << 0, -w.z(), w.y(), w.z(), 0, -w.x(), -w.y(), w.x(), 0;
    return C;
  }
  // (v₁, ω₁) × (v₂, ω₂) = (ω₁ × v₂ + v₁ × ω₂, ω₁ × ω₂)
  static Vec6 cross_motion(const Vec6 &m1, const Vec6 &m2) {
    Vec6 r;
    r.head<3>() = m1.tail<3>().cross(m2.head<3>()) + m1.head<3>().cross(m2.tail<3>());
    r.tail<3>() = m1.tail<3>().cross(m2.tail<3>());
    return r;
  }
  // (v, ω) ×* (f, n) = (ω × f, ω × n + v × f)
  static Vec6 cross_force(const Vec6 &m, const Vec6 &f) {
    Vec6 r;
    r.head<3>() = m.tail<3>().cross(f.head<3>());
    r.tail<3>() = m.tail<3>().cross(f.tail<3>()) + m.head<3>().cross(f.head<3>());
    return r;
  }

  int n_ = 0;
  std::array<int, kMaxJoints + 1> axis_{};
  std::array<Mat3, kMaxJoints + 1> R_;
  std::array<Vec3, kMaxJoints + 1> p_;
  std::array<Vec6, kMaxJoints + 1> v_, S_, c_, f_, fg_, UDinv_;
  std::array<Mat6, kMaxJoints + 1> Y_;
  std::array<double, kMaxJoints + 1> u_{}, Dinv_{};
};

}  // namespace kuka
