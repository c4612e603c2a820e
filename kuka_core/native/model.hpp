// The model types of the compiled engine, and the arm rebuilt from the Python Robot's arrays.
//
// Mirrors kuka_core/robot.py (the Robot's Pinocchio model) and kuka_core/native/__init__.py
// (make_engine, which hands the arrays over). Header-only against Pinocchio: nothing links
// against the pin wheel, so the Python model is rebuilt here joint by joint.
#pragma once

#include <pinocchio/multibody.hpp>

#include <Eigen/Core>

#include <stdexcept>
#include <string>
#include <vector>

namespace kuka {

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
using Mat3X = Eigen::Matrix<double, 3, Eigen::Dynamic>;  // a position Jacobian (3 × n)
using MatX3 = Eigen::Matrix<double, Eigen::Dynamic, 3>;  // its (pseudo-)inverse (n × 3)

// What a control law may read: the controller's model (its own M, h, g: a model mismatch
// experiment gives it other inertias than the plant's; the kinematics are always the plant's),
// a workspace for Pinocchio's algorithms, and the end-effector frame.
struct ControllerModel {
  const Model &model;
  Data &data;
  pin::FrameIndex ee;
};

// One row of the plan the controller tracks, at the tick's t: position p, velocity v and
// acceleration a, each n wide for a joint-space law ([rad], [rad/s], [rad/s²]) and 3 wide
// for a task-space law ([m], [m/s], [m/s²]). The pointers are into the Python wrapper's
// reference arrays (C order, one row per tick).
struct Reference {
  const double *p;
  const double *v;
  const double *a;
};

// The link inertias (mass [kg], CoM lever [m], rotational inertia about the CoM [kg·m²]) of
// joints 1..n set in place. Assigned, not appended: appendBodyToJoint would re-express them
// through an SE3 action (and so differ from the Python model by rounding).
inline void set_link_inertias(Model &model, const Vec &masses, const Mat &levers, const std::vector<Mat> &inertias) {
  for (size_t i = 0; i < inertias.size(); ++i)
    model.inertias[i + 1] =
        Model::Inertia(masses[static_cast<Eigen::Index>(i)], Vec3(levers.row(static_cast<Eigen::Index>(i)).transpose()),
                       Mat3(inertias[i]));
}

// The arm from the Python Robot's arrays (native.make_engine): joint i (1-based in
// Pinocchio) hangs from parents[i] at (rotations[i], translations row i), of type
// joint_types[i] (Pinocchio's shortname; axes row i for an unaligned axis), with its link's
// inertia; then the armature [kg·m²] and gravity [m/s²]. Throws std::invalid_argument (one
// sentence) for a joint type the engine does not compile.
inline Model build_model(const std::vector<int> &parents, const std::vector<std::string> &joint_types, const Mat &axes,
                         const std::vector<Mat> &rotations, const Mat &translations, const Vec &masses,
                         const Mat &levers, const std::vector<Mat> &inertias, const Vec &armature,
                         const Vec &gravity) {
  const size_t n = parents.size();
  if (joint_types.size() != n || rotations.size() != n || inertias.size() != n)
    throw std::invalid_argument("model arrays disagree on the joint count");
  Model model;
  for (size_t i = 0; i < n; ++i) {
    const auto row = static_cast<Eigen::Index>(i);
    const pin::SE3 placement(Mat3(rotations[i]), Vec3(translations.row(row).transpose()));
    const std::string name = "j" + std::to_string(i + 1);
    const std::string &type = joint_types[i];
    if (type == "JointModelRX")
      model.addJoint(parents[i], pin::JointModelRX(), placement, name);
    else if (type == "JointModelRY")
      model.addJoint(parents[i], pin::JointModelRY(), placement, name);
    else if (type == "JointModelRZ")
      model.addJoint(parents[i], pin::JointModelRZ(), placement, name);
    else if (type == "JointModelRevoluteUnaligned")
      model.addJoint(parents[i], pin::JointModelRevoluteUnaligned(Vec3(axes.row(row).transpose())), placement, name);
    else
      throw std::invalid_argument("joint type " + type + " is not supported by the native engine");
  }
  set_link_inertias(model, masses, levers, inertias);
  if (model.nq != static_cast<int>(n) || model.nv != static_cast<int>(n))
    throw std::invalid_argument("the native engine needs one revolute DOF per joint");
  model.armature = armature;
  model.gravity.linear(Vec3(gravity));
  return model;
}

// The end-effector frame "ee" on joint `parent` at (rotation, translation) from it; its index.
inline pin::FrameIndex add_ee_frame(Model &model, int parent, const Mat &rotation, const Vec &translation) {
  return model.addFrame(Model::Frame("ee", parent, pin::SE3(Mat3(rotation), Vec3(translation)), pin::OP_FRAME));
}

// Armature values [kg·m²]: one finite value ≥ 0 per joint, or one sentence why not.
inline void check_armature(const Vec &armature, Eigen::Index n) {
  if (armature.size() != n || !armature.allFinite() || (armature.array() < 0).any())
    throw std::invalid_argument("armature must be one finite value >= 0 per joint (" + std::to_string(n) +
                                " values), got " + std::to_string(armature.size()));
}

}  // namespace kuka
