// The trajectory generator's per-cycle work (anymal_lqr.planning.planner.ReferenceGenerator.update): the swing
// splines of Sec. II.B that keep following the foothold (anymal_lqr.planning.swing.SwingTrajectory), the CoM state,
// the integrated yaw and the base reference X_d and feed-forward acceleration of Eq. (2) over one control period.
// The Python path is its oracle; the Euler angles of X_d are left to it (they must round-trip through the
// quaternion the graph transmits with Python's Pinocchio).
#pragma once

#include <memory>
#include <vector>

#include <Eigen/Core>

#include "robot.hpp"

namespace anymal_native {

struct ReferenceSettings {
  // SwingConfig
  double apex_height_m;
  double freeze_before_touchdown_s;
  double touchdown_depth_m;
  double max_descent_s;
  double late_retarget_speed_mps;
  double late_retarget_until_s;
  // PlannerConfig
  double control_period_s;
  double base_height_m;
  double max_yaw_error_rad;
  double omega;  ///< LIPM natural frequency [1/s]
  Eigen::Matrix2d transition_a;  ///< Eq. (2) over one control period: A
  Eigen::Vector2d transition_b;  ///< and B
};

struct ReferenceOut {
  Eigen::Ref<Eigen::VectorXd> base_state;  ///< X_d (12); its Euler angles (3:6) are left zero
  Eigen::Ref<Eigen::VectorXd> base_acceleration;  ///< (6)
  Eigen::Ref<RowMatrix> swing_position;     ///< legs x 3, rows of the swing legs written
  Eigen::Ref<RowMatrix> swing_velocity;
  Eigen::Ref<RowMatrix> swing_acceleration;
};

class ReferenceCore {
 public:
  ReferenceCore(const Robot& robot, const ReferenceSettings& settings);
  ~ReferenceCore();
  ReferenceCore(const ReferenceCore&) = delete;
  ReferenceCore& operator=(const ReferenceCore&) = delete;

  /// One update; returns the desired yaw [rad]. yaw_dt_s: time since the previous update (the yaw integration).
  double update(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& v,
                const std::vector<bool>& stance, double swing_elapsed_s, double swing_duration_s, double yaw_rate,
                double yaw_dt_s, const Eigen::Ref<const RowMatrix>& footholds, const Eigen::Vector2d& zmp_now,
                double ground_height_m, const Eigen::Ref<const RowMatrix>& foot_positions, ReferenceOut& out);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace anymal_native
