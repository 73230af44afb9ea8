// The projected-dynamics terms of Eqs. (11)-(14) at (q, v): the compiled twin of
// anymal_lqr.projected_dynamics.ProjectedDynamics.compute (the Python path is its oracle).
#pragma once

#include <memory>
#include <vector>

#include "robot.hpp"

namespace anymal_native {

/// Output buffers (C-ordered, float64), written in place; k = number of stance feet, whose rows of J_c and
/// Jdot_c v come first in their (feet * 3)-row buffers (the rest is left as it was).
struct ContactTermsOut {
  Eigen::Ref<RowMatrix> mass_matrix;         ///< M (nv x nv)
  Eigen::Ref<Eigen::VectorXd> nonlinear;     ///< h (nv)
  Eigen::Ref<RowMatrix> contact_jacobian;    ///< J_c (3k x nv) in (feet*3) x nv, world-aligned
  Eigen::Ref<Eigen::VectorXd> contact_drift; ///< Jdot_c v (3k) in feet*3
  Eigen::Ref<RowMatrix> projector;           ///< P = I - J_c^+ J_c (nv x nv)
  Eigen::Ref<RowMatrix> constraint_inertia;  ///< M_c = P M + I - P
  Eigen::Ref<Eigen::VectorXd> projector_dot_v;  ///< Pdot v = -J_c^+ Jdot_c v
  Eigen::Ref<RowMatrix> foot_jacobians;      ///< (feet * 3) x nv, every foot
  Eigen::Ref<RowMatrix> foot_drifts;         ///< feet x 3
  Eigen::Ref<RowMatrix> foot_positions;      ///< feet x 3, world
  Eigen::Ref<RowMatrix> torque_map;          ///< W (nv x nv): tau = W (M qdd + h), least norm (Eq. (11))
};

class ContactDynamics {
 public:
  /// null_eigenvalue: eigenvalues of P_jj at or below it span its null space (torque_map).
  ContactDynamics(const Robot& robot, double null_eigenvalue);
  ~ContactDynamics();
  ContactDynamics(const ContactDynamics&) = delete;
  ContactDynamics& operator=(const ContactDynamics&) = delete;

  void compute(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& v,
               const std::vector<bool>& stance, ContactTermsOut& out);

  /// The feet's world positions (feet x 3) at q from forward kinematics alone: the same arithmetic, and so
  /// the same bits, as compute's foot_positions (for the planner stages, which need only the feet).
  void foot_positions(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Ref<RowMatrix> out);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace anymal_native
