// The compiled loop's view of a Python Log (kuka_core/log.py): raw pointers into its numpy
// arrays, so a tick writes its row in place (no per-tick Python object). The arrays are kept
// alive by `owners`; the Python wrapper re-attaches after the Log grows (new arrays).
//
// A row is the state at t and the torque held over [t, t + dt): t [s]; q [rad], dq [rad/s],
// q_des, dq_des, tau [N·m] (n wide); x, x_des [m], dx, dx_des [m/s] (3 wide); the
// saturated and at_limit flags; the law's state (n_state wide, may be 0). A ring log (the dashboard's) wraps at its capacity.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include "model.hpp"

namespace kuka {

namespace py = pybind11;

struct LogView {
  std::vector<py::array> owners;
  double *t = nullptr, *q = nullptr, *dq = nullptr, *q_des = nullptr, *dq_des = nullptr, *tau = nullptr;
  double *x = nullptr, *x_des = nullptr, *dx = nullptr, *dx_des = nullptr;
  bool *saturated = nullptr, *at_limit = nullptr;
  double *state = nullptr;  // the law's state, n_state wide (0: not logged)
  long n_state = 0;
  long capacity = 0;
  bool ring = false;

  bool attached() const { return t != nullptr; }
  // The array row of the i-th row logged since the Log was empty.
  long row(long i) const { return ring ? i % capacity : i; }
};

// A LogView of the Log's arrays (one capacity, C order, writeable; n joints), or one sentence why not.
inline LogView attach_log_view(py::array_t<double> t, py::array_t<double> q, py::array_t<double> dq,
                               py::array_t<double> q_des, py::array_t<double> dq_des, py::array_t<double> tau,
                               py::array_t<double> x, py::array_t<double> x_des, py::array_t<double> dx,
                               py::array_t<double> dx_des, py::array_t<bool> saturated, py::array_t<bool> at_limit,
                               py::array_t<double> state, bool ring, long n) {
  const long cap = static_cast<long>(t.shape(0));
  const char *names[] = {"t", "q", "dq", "q_des", "dq_des", "tau", "x", "x_des", "dx", "dx_des", "saturated",
                         "at_limit"};
  const long cols[] = {0, n, n, n, n, n, 3, 3, 3, 3, 0, 0};  // 0: one value per row
  LogView v;
  v.owners = {t, q, dq, q_des, dq_des, tau, x, x_des, dx, dx_des, saturated, at_limit};
  for (size_t i = 0; i < v.owners.size(); ++i) {
    const py::array &a = v.owners[i];
    const bool ok = a.ndim() == (cols[i] == 0 ? 1 : 2) && a.shape(0) == cap && (cols[i] == 0 || a.shape(1) == cols[i]) &&
                    (a.flags() & py::array::c_style) && a.writeable();
    if (!ok)
      throw std::invalid_argument(std::string("log array ") + names[i] + " must be C-contiguous, writeable, with " +
                                  std::to_string(cap) + " rows" +
                                  (cols[i] ? " of " + std::to_string(cols[i]) + " values" : std::string()));
  }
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
  // The state array: (capacity, w) for any w ≥ 0 (w = 0: the law's state is not logged).
  if (state.ndim() != 2 || state.shape(0) != cap || !(state.flags() & py::array::c_style) || !state.writeable())
    throw std::invalid_argument("log array state must be C-contiguous, writeable, with " + std::to_string(cap) +
                                " rows");
  v.owners.push_back(state);
  v.n_state = static_cast<long>(state.shape(1));
  v.state = v.n_state > 0 ? state.mutable_data() : nullptr;
  v.capacity = cap;
  v.ring = ring;
  return v;
}

}  // namespace kuka
