// A C++ copy of the robot's Pinocchio model, rebuilt from its joints, inertias and feet (anymal_lqr.model
// RobotModel.native_model), shared by the compiled stages. Pinocchio stays out of this header (pimpl).
#pragma once

#include <memory>
#include <vector>

#include <Eigen/Core>

namespace anymal_native {

/// One joint of the kinematic tree, as Pinocchio's Python model holds it (joint i >= 1).
struct JointSpec {
  int type = 0;               ///< 0 free flyer, 1 revolute x, 2 revolute y, 3 revolute z
  int parent = 0;             ///< parent joint index (0: universe)
  Eigen::Matrix4d placement = Eigen::Matrix4d::Identity();  ///< jointPlacements[i], homogeneous
  double mass = 0.0;
  Eigen::Vector3d lever = Eigen::Vector3d::Zero();          ///< centre of mass in the joint frame
  Eigen::Matrix3d inertia = Eigen::Matrix3d::Zero();        ///< rotational inertia about the centre of mass
};

/// A foot's contact point: the parent joint and the frame's placement in it.
struct FootSpec {
  int joint = 0;
  Eigen::Matrix4d placement = Eigen::Matrix4d::Identity();
};

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

class Robot {
 public:
  Robot(const std::vector<JointSpec>& joints, const std::vector<FootSpec>& feet);
  int nq() const;
  int nv() const;
  int num_feet() const;

  struct Impl;
  std::shared_ptr<const Impl> impl;
};

/// The stance mask (bit l: leg l in stance) of a per-leg flag list, checked against the robot's feet.
unsigned stance_key(const Robot& robot, const std::vector<bool>& stance);

/// Raises std::invalid_argument unless q, v, tau have the model's sizes.
void check_sizes(const Robot& robot, Eigen::Index q, Eigen::Index v, Eigen::Index tau);

}  // namespace anymal_native
