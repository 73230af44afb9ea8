// One cycle of the contact-aided Kalman filter after its input checks: the compiled twin of the numerics of
// anymal_lqr.estimation.state_estimator.StateEstimator.update (the Python path is its oracle).
#pragma once

#include <memory>
#include <vector>

#include "robot.hpp"

namespace anymal_native {

/// The filter's constant model (see the Python module's docstring): dt, |g|, the FOOT frame's height on the
/// ground, the measurement variances of a kinematic foot position, a stance leg's base velocity and a stance
/// foot's height, and the chi-squared gate of the velocity innovations.
/// Every field is set from EstimatorConfig by StateEstimator (no defaults of its own).
struct EstimatorModel {
  double dt = 0.0;
  double gravity = 0.0;
  double foot_height = 0.0;
  double foot_position_variance = 0.0;
  double velocity_variance = 0.0;
  double height_variance = 0.0;
  double gate_chi2 = 0.0;
};

class KalmanCycle {
 public:
  KalmanCycle(const Robot& robot, const EstimatorModel& model);
  ~KalmanCycle();
  KalmanCycle(const KalmanCycle&) = delete;
  KalmanCycle& operator=(const KalmanCycle&) = delete;

  /// Predict with the IMU (orientation x y z w, specific force and angular velocity in the base frame) and the
  /// process-noise diagonal, then update with every foot's kinematic position and the candidate stance feet's
  /// velocity and height rows that pass the gate. q: the joints in a configuration whose base is at the origin
  /// (nq), v: the joint velocities with a zero base twist (nv). x (18) and p (18 x 18) are updated in place.
  /// ``candidates``: the feet whose velocity and height rows are offered to the gate; returns those it trusted.
  std::vector<bool> step(const Eigen::Ref<const Eigen::Vector4d>& quaternion_xyzw,
                const Eigen::Ref<const Eigen::Vector3d>& linear_acceleration_body,
                const Eigen::Ref<const Eigen::Vector3d>& angular_velocity_body,
                const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& v,
                const std::vector<bool>& candidates,
                const Eigen::Ref<const Eigen::VectorXd>& process_noise_diagonal, Eigen::Ref<Eigen::VectorXd> x,
                Eigen::Ref<RowMatrix> p);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace anymal_native
