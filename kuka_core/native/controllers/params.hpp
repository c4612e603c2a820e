// A compiled law's parameters, read from the dict the Python wrapper builds
// (kuka_core/native/__init__.py, controller_params): by name, with the length checked and one
// sentence naming the law, the parameter and what is allowed when it is wrong.
#pragma once

#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>

#include <stdexcept>
#include <string>

#include "../model.hpp"

namespace kuka {

namespace py = pybind11;

class Params {
 public:
  // `law`: the registry name (for the sentences); n: the joint count.
  Params(const py::dict &values, const char *law, Eigen::Index n) : values_(values), law_(law), n_(n) {}

  // One value per joint (the Python side has expanded a scalar gain already).
  Vec joint(const char *key) const { return vector(key, n_); }
  // One value per task axis x, y, z.
  Vec3 task(const char *key) const { return Vec3(vector(key, 3)); }
  double number(const char *key) const { return cast<double>(key, "a number"); }
  bool flag(const char *key) const { return cast<bool>(key, "true or false"); }

 private:
  py::object get(const char *key) const {
    if (!values_.contains(key))
      throw std::invalid_argument(std::string("controller ") + law_ + " needs the parameter " + key);
    return values_[key];
  }
  template <typename T>
  T cast(const char *key, const char *allowed) const {
    try {
      return py::cast<T>(get(key));
    } catch (py::cast_error &) {
      throw std::invalid_argument(std::string("controller ") + law_ + " parameter " + key + " must be " + allowed);
    }
  }
  Vec vector(const char *key, Eigen::Index size) const {
    const Vec v = cast<Vec>(key, "an array of numbers");
    if (v.size() != size)
      throw std::invalid_argument(std::string("controller ") + law_ + " parameter " + key + " has " +
                                  std::to_string(v.size()) + " values, expected " + std::to_string(size));
    return v;
  }

  const py::dict &values_;
  const char *law_;
  Eigen::Index n_;
};

}  // namespace kuka
