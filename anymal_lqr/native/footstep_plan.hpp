// The footstep_mpc stage's per-cycle work around the MPC while walking (anymal_lqr.planning.planner
// FootstepPlanner.plan): the CoM state and heading, p0 of Eq. (6), the robust planner's velocity integral and
// step-timing search, the MPC of Eqs. (5)-(9) (FootstepMpcQp) and the footholds of Eq. (10). The gait phase, the
// gait switches and the foothold angle stay in Python, which is this core's oracle (tests/test_compiled.py).
#pragma once

#include <memory>
#include <vector>

#include <Eigen/Core>

#include "footstep_mpc.hpp"
#include "robot.hpp"

namespace anymal_native {

struct FootstepPlanSettings {
  bool robust = true;                   ///< PlannerKind.ROBUST: the velocity integral and step timing act
  double radius_m = 0.41;               ///< r of Eq. (10)
  double mpc_swing_duration_s = 0.3;    ///< T_s of the MPC (t0 is checked against it)
  double remaining_swing_tolerance_s = 1e-6;
  double omega = 0.0;                   ///< LIPM natural frequency [1/s]
  // VelocityIntegralConfig
  double integral_gain_per_s = 0.0;
  double integral_error_window_mps = 0.0;
  double integral_limit_mps = 0.0;
  // StepTimingConfig
  bool timing_enabled = false;
  double candidate_spacing_s = 0.025;
  double min_swing_s = 0.15;
  double min_remaining_s = 0.02;
  double time_weight = 30.0;
  double max_advance_rate = 1.0;
  double min_velocity_error_mps = 0.4;
};

/// The gait phase and command of one walking cycle (GaitPhase, VelocityCommand), and what Python chose for it.
struct FootstepPlanInput {
  std::vector<bool> stance;
  double remaining_swing_s = 0.0;
  double swing_elapsed_s = 0.0;
  double phase_swing_duration_s = 0.0;
  int support_sign = 1;
  long step_index = 0;
  bool transition = false;  ///< a trot step leading into pacing: no step timing
  double command_vx = 0.0, command_vy = 0.0, command_yaw_rate = 0.0;
  double plan_dt_s = 0.0;   ///< time since the previous plan, for the robust levers
  double angle_rad = 0.0;   ///< theta_0 of Eq. (10) this cycle
};

/// VelocityIntegral's state; bias and error integral are the Python object's arrays, written in place.
struct VelocityIntegralRefs {
  Eigen::Ref<Eigen::VectorXd> bias_mps;             ///< (2)
  Eigen::Ref<Eigen::VectorXd> error_time_integral;  ///< (2)
};

struct FootstepPlanOut {
  Eigen::Ref<RowMatrix> footholds;        ///< 4 x 3: the foot positions, the swing legs' rows replaced
  Eigen::Ref<RowMatrix> zmp_plan_world;   ///< N x 2
  Eigen::Ref<RowMatrix> zmp_plan_heading; ///< N x 2, the MPC's plan (CoM at the origin, heading frame)
  Eigen::Ref<RowMatrix> predicted;        ///< N x 2, touchdown velocities
  Eigen::Ref<Eigen::VectorXd> zmp_now_world;      ///< (2) p0
};

struct FootstepPlanResult {
  bool handled = false;  ///< false: an input the Python path must handle (nothing was changed)
  double ground_height_m = 0.0;
  int iterations = 0;
  bool status_ok = false;
  double cost = 0.0;
  double solve_time_us = 0.0;
  double gait_clock_advance_s = 0.0;  ///< to add to the planner's gait clock
  double integral_time_s = 0.0;       ///< VelocityIntegral._time_s after the update
  long integral_step_index = -1;      ///< VelocityIntegral._step_index after the update (-1: none)
};

class FootstepPlanCore {
 public:
  FootstepPlanCore(const Robot& robot, const FootstepPlanSettings& settings);
  ~FootstepPlanCore();
  FootstepPlanCore(const FootstepPlanCore&) = delete;
  FootstepPlanCore& operator=(const FootstepPlanCore&) = delete;

  /// One walking plan with ``mpc`` (the gait's or its transition MPC). integral_time_s and integral_step_index
  /// (-1: none yet) are the velocity integral's scalars before the update.
  FootstepPlanResult plan(FootstepMpcQp& mpc, const Eigen::Ref<const Eigen::VectorXd>& q,
                          const Eigen::Ref<const Eigen::VectorXd>& v, const Eigen::Ref<const RowMatrix>& foot_positions,
                          const FootstepPlanInput& input, VelocityIntegralRefs& integral, double integral_time_s,
                          long integral_step_index, FootstepPlanOut& out);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace anymal_native
