// A, B of Eq. (18) from Pinocchio's analytic derivatives of the rigid-contact dynamics: the compiled
// twin of anymal_lqr.control.base_linearization.AnalyticBaseLinearizer (the Python path is its oracle).
#pragma once

#include <array>
#include <memory>
#include <vector>

#include <Eigen/Core>

namespace anymal_native {

/// One joint of the kinematic tree, as Pinocchio's Python model holds it (joint i >= 1).
struct JointSpec {
  int type;                   ///< 0 free flyer, 1 revolute x, 2 revolute y, 3 revolute z
  int parent;                 ///< parent joint index (0: universe)
  Eigen::Matrix4d placement;  ///< jointPlacements[i], homogeneous
  double mass;
  Eigen::Vector3d lever;      ///< centre of mass in the joint frame
  Eigen::Matrix3d inertia;    ///< rotational inertia about the centre of mass
};

/// A stance foot's contact point: the parent joint and the frame's placement in it.
struct FootSpec {
  int joint;
  Eigen::Matrix4d placement;
};

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

class BaseLinearizer {
 public:
  BaseLinearizer(const std::vector<JointSpec>& joints, const std::vector<FootSpec>& feet);
  ~BaseLinearizer();
  BaseLinearizer(const BaseLinearizer&) = delete;
  BaseLinearizer& operator=(const BaseLinearizer&) = delete;

  int nq() const;
  int nv() const;

  /// A (12x12) and B (12xnv) of Eq. (18) at (q, v, tau0); tau0's base part is ignored (S of Eq. (13)).
  void linearize(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& v,
                 const Eigen::Ref<const Eigen::VectorXd>& tau0, const std::vector<bool>& stance,
                 Eigen::Ref<RowMatrix> a, Eigen::Ref<RowMatrix> b);

  /// The rigid-contact forward dynamics qdd (Eq. (14)) of the rebuilt model: to check it against Python's.
  Eigen::VectorXd forward_dynamics(const Eigen::Ref<const Eigen::VectorXd>& q,
                                   const Eigen::Ref<const Eigen::VectorXd>& v,
                                   const Eigen::Ref<const Eigen::VectorXd>& tau, const std::vector<bool>& stance);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace anymal_native
