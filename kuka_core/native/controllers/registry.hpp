// The compiled laws, one list: `BuiltinLaw`. A law's kind (the int the Python wrapper passes
// to Engine.set_controller) is its index in this variant, its name and parameter names are
// its own (`name`, `params`), and the module exposes them as _engine.KINDS and _engine.LAWS,
// from which kuka_core/native/__init__.py builds the parameter dict and tests/test_native.py
// generates the parity tests: a law added here and to kuka_core.controllers.BUILTINS is
// checked against its Python twin without further edits (and one added to only one of the
// two fails test_every_builtin_is_compiled_and_every_compiled_law_is_a_builtin).
//
// Each law is a struct with
//   static constexpr const char *name;          the registry name (controllers/<name>.py)
//   static constexpr bool joint_space;          its plan rows are n wide (joint) or 3 (task)
//   static constexpr std::array params;         the parameter names from_params reads
//   static Law from_params(const Params &);     its gains, checked
//   Vec torque(const ControllerModel &, q, dq, const Reference &) const;   τ [N·m]
// and, for a law with state (Controller.state / next_state in Python), also
//   Vec state;                                  sized by from_params (zeros), read by torque()
//   Vec next_state(const ControllerModel &, q, dq, const Reference &, double dt) const;
//                                               the state after the tick [t, t + dt)
// The engine sets `state = next_state(...)` after each accepted tick, takes the state from
// Python with set_law_state (after every set_controller: a gain change keeps it) and gives it
// back as `law_state` after each block. Adding a law: its header, one entry in BuiltinLaw.
#pragma once

#include <pybind11/pybind11.h>

#include <string>
#include <type_traits>
#include <utility>
#include <variant>

#include "computed_torque.hpp"
#include "impedance.hpp"
#include "osc.hpp"
#include "params.hpp"
#include "pd.hpp"
#include "pid.hpp"
#include "rrc.hpp"

namespace kuka {

using BuiltinLaw = std::variant<PD, ResolvedRate, Impedance, ComputedTorque, OperationalSpace, PID>;
constexpr int kBuiltinCount = static_cast<int>(std::variant_size_v<BuiltinLaw>);

// The law of kind `kind` with its parameters read from `values` (n joints).
template <std::size_t I = 0>
BuiltinLaw make_builtin_law(int kind, const py::dict &values, Eigen::Index n) {
  if constexpr (I < std::variant_size_v<BuiltinLaw>) {
    using Law = std::variant_alternative_t<I, BuiltinLaw>;
    if (kind == static_cast<int>(I)) return BuiltinLaw(std::in_place_index<I>, Law::from_params(Params(values, Law::name, n)));
    return make_builtin_law<I + 1>(kind, values, n);
  } else {
    throw std::invalid_argument("unknown controller kind " + std::to_string(kind) + "; the compiled kinds are 0 to " +
                                std::to_string(kBuiltinCount - 1) + " (see _engine.KINDS)");
  }
}

// Whether a law type declares a state (a `state` member; then it has next_state too).
template <typename Law, typename = void>
struct has_state : std::false_type {};
template <typename Law>
struct has_state<Law, std::void_t<decltype(std::declval<Law &>().state)>> : std::true_type {};

// The law's state (empty for a pure law).
inline Vec law_state(const BuiltinLaw &law) {
  return std::visit(
      [](const auto &l) -> Vec {
        if constexpr (has_state<std::decay_t<decltype(l)>>::value) return l.state;
        else return Vec();
      },
      law);
}

// Replace the law's state (one sentence if the size is not the law's).
inline void set_law_state(BuiltinLaw &law, const Vec &state) {
  std::visit(
      [&](auto &l) {
        using Law = std::decay_t<decltype(l)>;
        Eigen::Index size = 0;
        if constexpr (has_state<Law>::value) size = l.state.size();
        if (state.size() != size)
          throw std::invalid_argument(std::string("controller ") + Law::name + " has " + std::to_string(size) +
                                      " state values, got " + std::to_string(state.size()));
        if constexpr (has_state<Law>::value) l.state = state;
      },
      law);
}

// Advance a law with state over one tick from (q, q̇) at its start; a pure law: nothing.
inline void advance_law_state(BuiltinLaw &law, const ControllerModel &m, const Vec &q, const Vec &dq,
                              const Reference &ref, double dt) {
  std::visit(
      [&](auto &l) {
        if constexpr (has_state<std::decay_t<decltype(l)>>::value) l.state = l.next_state(m, q, dq, ref, dt);
      },
      law);
}

// Whether the law's plan rows are joint rows (n wide) rather than task rows (3 wide).
inline bool is_joint_space(const BuiltinLaw &law) {
  return std::visit([](const auto &l) { return std::decay_t<decltype(l)>::joint_space; }, law);
}

// {name: kind} and {name: {"kind", "space", "params", "stateful"}} for the module (the Python side's registry view).
template <std::size_t... I>
std::pair<py::dict, py::dict> describe_builtin_laws(std::index_sequence<I...>) {
  py::dict kinds, laws;
  auto add = [&](auto index) {
    using Law = std::variant_alternative_t<decltype(index)::value, BuiltinLaw>;
    py::tuple params(Law::params.size());
    for (size_t j = 0; j < Law::params.size(); ++j) params[j] = py::str(Law::params[j]);
    kinds[Law::name] = static_cast<int>(decltype(index)::value);
    laws[Law::name] = py::dict(py::arg("kind") = static_cast<int>(decltype(index)::value),
                               py::arg("space") = Law::joint_space ? "joint" : "task", py::arg("params") = params,
                               py::arg("stateful") = has_state<Law>::value);
  };
  (add(std::integral_constant<std::size_t, I>{}), ...);
  return {kinds, laws};
}
inline std::pair<py::dict, py::dict> describe_builtin_laws() {
  return describe_builtin_laws(std::make_index_sequence<std::variant_size_v<BuiltinLaw>>{});
}

}  // namespace kuka
