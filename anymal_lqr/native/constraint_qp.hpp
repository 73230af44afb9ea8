// The constraint-space QP (anymal_lqr.control.constraint_qp.ConstraintQp.solve), Sec. III, Eq. (12): the
// rigid-contact force map tau -> lambda, the 8-sided friction pyramids, the normal-force bounds and the torque
// limits, the check that the motion torques already satisfy them, the warm-started ProxQP solve (proxsuite's
// C++ API, the solver the Python path calls), the polish on its active set, and the relaxed QP with slack when
// the constraints cannot all be met. The Python path is its oracle.
#pragma once

#include <Eigen/Dense>
#include <memory>

#include "robot.hpp"

namespace anymal_native {

struct ConstraintQpSettings {
  double friction_coefficient;
  double min_normal_force_n;
  bool acceleration_objective;  ///< true: Gauss's least constraint (H = F^T M^-1 F + eps I); false: H = I
  double torque_regularization;
  double cone_margin;
  double active_tolerance;
  double polish_agreement;
  double slack_weight;
  double eps_abs;
  int max_iter;
  int max_iter_in;
  /// ConstraintQp.envelope_rows: the torque-speed envelope at the joint speeds envelope_lookahead_s ahead
  /// (tau_p = envelope_peak_torque_nm, w_max = envelope_max_speed_radps); no rows unless both w_max and the
  /// lookahead are > 0.
  double envelope_peak_torque_nm = 0.0;
  double envelope_max_speed_radps = 0.0;
  double envelope_lookahead_s = 0.0;
};

struct ConstraintQpOutcome {
  bool ok;
  bool active;
  bool relaxed;
  double max_friction_ratio;
};

class ConstraintQpSolver {
 public:
  explicit ConstraintQpSolver(const ConstraintQpSettings& settings);
  ~ConstraintQpSolver();
  ConstraintQpSolver(const ConstraintQpSolver&) = delete;
  ConstraintQpSolver& operator=(const ConstraintQpSolver&) = delete;

  /// mass (nv x nv), nonlinear (nv), contact_jacobian (3k x nv, world-aligned), contact_drift (3k), the motion
  /// torques, this cycle's torque bounds and the joint speeds (nv - 6 each, Pinocchio joint order). Writes the
  /// command into torque and the planned stance forces (k x 3) into forces.
  ConstraintQpOutcome solve(const Eigen::Ref<const RowMatrix>& mass, const Eigen::Ref<const Eigen::VectorXd>& nonlinear,
                            const Eigen::Ref<const RowMatrix>& contact_jacobian,
                            const Eigen::Ref<const Eigen::VectorXd>& contact_drift,
                            const Eigen::Ref<const Eigen::VectorXd>& motion_torque,
                            const Eigen::Ref<const Eigen::VectorXd>& torque_lower,
                            const Eigen::Ref<const Eigen::VectorXd>& torque_upper,
                            const Eigen::Ref<const Eigen::VectorXd>& joint_velocity, Eigen::Ref<Eigen::VectorXd> torque,
                            Eigen::Ref<RowMatrix> forces);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace anymal_native
