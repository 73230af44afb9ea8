#include "leg_acceleration.hpp"

#include <limits>
#include <stdexcept>

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <Eigen/SVD>

namespace anymal_native {

int desired_acceleration(const Eigen::Ref<const Eigen::VectorXd>& v, const Eigen::Ref<const Eigen::VectorXd>& base_acc_world,
                         const Eigen::Ref<const RowMatrix>& rotation, const FootTerms& feet,
                         const SwingReferences& swing, double kp, double kd,
                         const Eigen::Ref<const IndexMatrix>& leg_columns,
                         double min_singular_value, Eigen::Ref<Eigen::VectorXd> qdd) {
  const Eigen::Index nv = v.size();
  const Eigen::Index legs = leg_columns.rows();
  if (base_acc_world.size() != 6 || rotation.rows() != 3 || rotation.cols() != 3 || qdd.size() != nv ||
      feet.jacobians.rows() != 3 * legs || feet.jacobians.cols() != nv || feet.positions.rows() != legs ||
      feet.drifts.rows() != legs || leg_columns.cols() != 3 || static_cast<Eigen::Index>(swing.swing.size()) != legs ||
      swing.position.rows() != legs || swing.velocity.rows() != legs || swing.acceleration.rows() != legs) {
    throw std::invalid_argument("desired_acceleration: inconsistent array shapes");
  }
  qdd.setZero();
  // World linear acceleration of the base -> Pinocchio's body-frame vdot.
  const Eigen::Vector3d v_lin = v.segment<3>(0), omega = v.segment<3>(3);
  qdd.segment<3>(0) = rotation.transpose() * base_acc_world.segment<3>(0) - omega.cross(v_lin);
  qdd.segment<3>(3) = base_acc_world.segment<3>(3);
  int damped = 0;
  for (Eigen::Index leg = 0; leg < legs; ++leg) {
    const auto jacobian = feet.jacobians.middleRows(3 * leg, 3);
    Eigen::Vector3d foot_acc = Eigen::Vector3d::Zero();
    if (swing.swing[static_cast<std::size_t>(leg)]) {
      foot_acc = swing.acceleration.row(leg).transpose() +
                 kp * (swing.position.row(leg) - feet.positions.row(leg)).transpose() +
                 kd * (swing.velocity.row(leg).transpose() - jacobian * v);
    }
    const Eigen::Vector3d rhs = foot_acc - feet.drifts.row(leg).transpose() - jacobian.leftCols<6>() * qdd.head<6>();
    Eigen::Matrix3d leg_jacobian;
    for (int c = 0; c < 3; ++c) leg_jacobian.col(c) = jacobian.col(leg_columns(leg, c));
    double sigma_min = std::numeric_limits<double>::quiet_NaN();
    if (leg_jacobian.allFinite()) sigma_min = Eigen::JacobiSVD<Eigen::Matrix3d>(leg_jacobian).singularValues()(2);
    Eigen::Vector3d x;
    if (sigma_min >= min_singular_value) {
      x = leg_jacobian.partialPivLu().solve(rhs);
    } else {
      // Damped least squares (knee near full stretch): x = J^T (J J^T + lambda^2 I)^-1 rhs.
      ++damped;
      const Eigen::Matrix3d gram = leg_jacobian * leg_jacobian.transpose() +
                                   min_singular_value * min_singular_value * Eigen::Matrix3d::Identity();
      x = leg_jacobian.transpose() * gram.partialPivLu().solve(rhs);
    }
    for (int c = 0; c < 3; ++c) qdd(leg_columns(leg, c)) = x(c);
  }
  return damped;
}

}  // namespace anymal_native
