// A user's controller: a Python callable called once per tick from the compiled loop.
// Mirrors kuka_core/user_controller.py (UserController.native_callbacks), and the Python
// Controller classes that run natively through native.configure_controller.
//
//   τ = fn(t, q, dq, p, v, a)                                             [N·m]
//
// t [s]; q [rad], dq [rad/s] (n); p, v, a the tracked plan's row (n wide for a joint-space
// law, 3 for a task-space one). Each argument is a fresh read-only float64 array
// (frozen_copy): the user's code may keep it, cannot write it, and it never aliases the
// engine's state or a reference block that is freed after the run.
//
// A float64 (n,) array of finite values is taken as it is (the common case, checked here in
// ns); anything else goes to check(t, out), the Python wrapper that converts a list or an
// (n, 1) column, or keeps the sentence for a bad value and returns NaN torques, which stop
// the run as a non-finite torque. Neither callable raises here; if one does anyway (the
// wrapper's own bug), the torque is NaN too, so the loop stops instead of unwinding C++.
#pragma once

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <limits>
#include <utility>

#include "model.hpp"

namespace kuka {

namespace py = pybind11;

// A fresh read-only numpy copy of x[0..n): shape (n,), or (n, 1) when `column`.
inline py::array_t<double> frozen_copy(const double *x, Eigen::Index n, bool column = false) {
  const auto rows = static_cast<py::ssize_t>(n);
  py::array_t<double> a = column ? py::array_t<double>({rows, py::ssize_t{1}}, x) : py::array_t<double>(rows, x);
  py::detail::array_proxy(a.ptr())->flags &= ~py::detail::npy_api::NPY_ARRAY_WRITEABLE_;
  return a;
}

struct UserLaw {
  py::object fn;     // fn(t, q, dq, p, v, a) -> torques
  py::object check;  // check(t, out) -> n float64 torques (NaN to stop the run)
  bool joint_space;  // the plan rows are n wide (joint) or 3 wide (task)
  // The course's notebook function (user_function.py): q and dq as (n, 1) columns, its (n, 1)
  // column result taken on the fast path, and no plan row (it reads none: p, v, a are None).
  // Per tick that is three array copies and three reshapes fewer (~1.5 µs of 7).
  bool columns = false;
  bool plan_rows = true;

  // τ at t. Called without the GIL (the loop releases it for user laws): it is taken for
  // the Python calls only. `ref_dim`: the width of the plan row.
  Vec torque(double t, const Vec &q, const Vec &dq, const Reference &ref, Eigen::Index ref_dim) const {
    const Eigen::Index n = q.size();
    py::gil_scoped_acquire gil;
    try {
      py::object out = plan_rows ? fn(t, frozen_copy(q.data(), n, columns), frozen_copy(dq.data(), n, columns),
                                      frozen_copy(ref.p, ref_dim), frozen_copy(ref.v, ref_dim),
                                      frozen_copy(ref.a, ref_dim))
                                 : fn(t, frozen_copy(q.data(), n, columns), frozen_copy(dq.data(), n, columns),
                                      py::none(), py::none(), py::none());
      if (py::isinstance<py::array_t<double>>(out)) {
        auto arr = py::reinterpret_borrow<py::array>(out);
        // (n,) values, or an (n, 1) column where the function is given columns: read with
        // the first axis's stride (any layout; a (1, n) row or a list goes to check).
        if (arr.shape(0) == n && (arr.ndim() == 1 || (columns && arr.ndim() == 2 && arr.shape(1) == 1))) {
          const char *base = static_cast<const char *>(arr.data());
          const py::ssize_t stride = arr.strides(0);
          Vec tau(n);
          for (Eigen::Index i = 0; i < n; ++i) tau[i] = *reinterpret_cast<const double *>(base + i * stride);
          if (tau.allFinite()) return tau;
        }
      }
      Vec tau = py::cast<Vec>(check(t, out));  // converted, or NaN with the reason kept
      if (tau.size() == n) return tau;
    } catch (py::error_already_set &) {  // the wrapper's own bug: NaN stops the run
    } catch (py::cast_error &) {
    }
    return Vec::Constant(n, std::numeric_limits<double>::quiet_NaN());
  }
};

}  // namespace kuka
