// The desired generalized acceleration qdd_d of the controller (base acceleration, swing-foot impedance, stance
// feet held, each leg's 3x3 foot Jacobian solved): the compiled twin of
// anymal_lqr.control.controller.WholeBodyController.desired_acceleration (the Python path is its oracle).
#pragma once

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "robot.hpp"

namespace anymal_native {

using IndexMatrix = Eigen::Matrix<std::int64_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

struct SwingReferences {
  std::vector<bool> swing;                  ///< per leg: a swing reference is given
  Eigen::Ref<const RowMatrix> position;     ///< legs x 3, world [m]
  Eigen::Ref<const RowMatrix> velocity;     ///< legs x 3 [m/s]
  Eigen::Ref<const RowMatrix> acceleration; ///< legs x 3 [m/s^2]
};

struct FootTerms {
  Eigen::Ref<const RowMatrix> jacobians;  ///< (legs * 3) x nv, world-aligned
  Eigen::Ref<const RowMatrix> positions;  ///< legs x 3
  Eigen::Ref<const RowMatrix> drifts;     ///< legs x 3 (Jdot v)
};

/// Writes qdd_d (nv) and returns how many legs were solved by damped least squares (smallest singular value
/// of the leg's foot Jacobian not >= min_singular_value; damping min_singular_value).
/// leg_columns: legs x 3 velocity indices of each leg's joints.
int desired_acceleration(const Eigen::Ref<const Eigen::VectorXd>& v, const Eigen::Ref<const Eigen::VectorXd>& base_acc_world,
                         const Eigen::Ref<const RowMatrix>& rotation, const FootTerms& feet,
                         const SwingReferences& swing, double kp, double kd,
                         const Eigen::Ref<const IndexMatrix>& leg_columns,
                         double min_singular_value, Eigen::Ref<Eigen::VectorXd> qdd);

}  // namespace anymal_native
