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
#pragma once

#include <pybind11/pybind11.h>

#include <string>
#include <utility>
#include <variant>

#include "computed_torque.hpp"
#include "impedance.hpp"
#include "osc.hpp"
#include "params.hpp"
#include "pd.hpp"
#include "rrc.hpp"

namespace kuka {

using BuiltinLaw = std::variant<PD, ResolvedRate, Impedance, ComputedTorque, OperationalSpace>;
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

// Whether the law's plan rows are joint rows (n wide) rather than task rows (3 wide).
inline bool is_joint_space(const BuiltinLaw &law) {
  return std::visit([](const auto &l) { return std::decay_t<decltype(l)>::joint_space; }, law);
}

// {name: kind} and {name: {"kind", "space", "params"}} for the module (the Python side's registry view).
template <std::size_t... I>
std::pair<py::dict, py::dict> describe_builtin_laws(std::index_sequence<I...>) {
  py::dict kinds, laws;
  auto add = [&](auto index) {
    using Law = std::variant_alternative_t<decltype(index)::value, BuiltinLaw>;
    py::tuple params(Law::params.size());
    for (size_t j = 0; j < Law::params.size(); ++j) params[j] = py::str(Law::params[j]);
    kinds[Law::name] = static_cast<int>(decltype(index)::value);
    laws[Law::name] = py::dict(py::arg("kind") = static_cast<int>(decltype(index)::value),
                               py::arg("space") = Law::joint_space ? "joint" : "task", py::arg("params") = params);
  };
  (add(std::integral_constant<std::size_t, I>{}), ...);
  return {kinds, laws};
}
inline std::pair<py::dict, py::dict> describe_builtin_laws() {
  return describe_builtin_laws(std::make_index_sequence<std::variant_size_v<BuiltinLaw>>{});
}

}  // namespace kuka
