#include "footstep_plan.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/math.hpp>

#include "robot_impl.hpp"

namespace anymal_native {

namespace {

constexpr int kLF = 0, kRF = 1, kLH = 2, kRH = 3;  // anymal_lqr.model.Leg

bool finite2(const Eigen::Vector2d& x) { return std::isfinite(x[0]) && std::isfinite(x[1]); }

}  // namespace

struct FootstepPlanCore::Impl {
  Impl(const Robot& robot_, const FootstepPlanSettings& settings_)
      : robot(robot_), model(robot_.impl->model), data(model), cfg(settings_) {}
  Robot robot;
  const pinocchio::Model& model;
  pinocchio::Data data;
  FootstepPlanSettings cfg;
  RowMatrix best_plan, best_predicted, candidate_plan, candidate_predicted;
};

FootstepPlanCore::FootstepPlanCore(const Robot& robot, const FootstepPlanSettings& settings)
    : impl_(std::make_unique<Impl>(robot, settings)) {
  if (robot.num_feet() != 4) throw std::invalid_argument("footstep plan: a robot with four feet expected");
  if (!(settings.omega > 0.0)) throw std::invalid_argument("footstep plan: omega must be > 0");
}
FootstepPlanCore::~FootstepPlanCore() = default;

FootstepPlanResult FootstepPlanCore::plan(FootstepMpcQp& mpc, const Eigen::Ref<const Eigen::VectorXd>& q,
                                          const Eigen::Ref<const Eigen::VectorXd>& v,
                                          const Eigen::Ref<const RowMatrix>& foot_positions,
                                          const FootstepPlanInput& in, VelocityIntegralRefs& integral,
                                          double integral_time_s, long integral_step_index, FootstepPlanOut& out) {
  Impl& s = *impl_;
  const FootstepPlanSettings& cfg = s.cfg;
  const int n = mpc.horizon();
  check_sizes(s.robot, q.size(), v.size(), v.size());
  const unsigned stance_mask = stance_key(s.robot, in.stance);
  if (foot_positions.rows() != 4 || foot_positions.cols() != 3 || out.footholds.rows() != 4 ||
      out.footholds.cols() != 3 || out.zmp_plan_world.rows() != n || out.zmp_plan_world.cols() != 2 ||
      out.zmp_plan_heading.rows() != n || out.zmp_plan_heading.cols() != 2 || out.predicted.rows() != n ||
      out.predicted.cols() != 2 || out.zmp_now_world.size() != 2 || integral.bias_mps.size() != 2 ||
      integral.error_time_integral.size() != 2)
    throw std::invalid_argument("footstep plan: foot positions and footholds (4 x 3), plans (N x 2) expected");
  FootstepPlanResult result;
  result.integral_time_s = integral_time_s;
  result.integral_step_index = integral_step_index;
  int stance_count = 0;
  for (int leg = 0; leg < 4; ++leg) stance_count += static_cast<int>((stance_mask >> leg) & 1u);
  const double t_s = cfg.mpc_swing_duration_s, tol = cfg.remaining_swing_tolerance_s;
  const double remaining = in.remaining_swing_s;
  if (stance_count == 0 || stance_count == 4 || !std::isfinite(remaining) || remaining < -tol ||
      remaining > t_s + tol || (in.support_sign != 1 && in.support_sign != -1))
    return result;  // standing, or an input the MPC refuses: the Python path's

  // planner.com_state
  pinocchio::centerOfMass(s.model, s.data, q, v);
  const Eigen::Vector3d com = s.data.com[0], vcom = s.data.vcom[0];
  const Eigen::Matrix3d rotation = Eigen::Quaterniond(q[6], q[3], q[4], q[5]).toRotationMatrix();
  const double yaw = pinocchio::rpy::matrixToRpy(rotation)[2];
  const double c = std::cos(yaw), sn = std::sin(yaw);  // planner.yaw_rotation
  // planner.support_centre: sums in leg order, as NumPy's reduction of the stance rows
  Eigen::Vector2d zmp_now(0.0, 0.0);
  double ground = 0.0;
  for (int leg = 0; leg < 4; ++leg) {
    if (!in.stance[leg]) continue;
    zmp_now[0] += foot_positions(leg, 0);
    zmp_now[1] += foot_positions(leg, 1);
    ground += foot_positions(leg, 2);
  }
  zmp_now /= static_cast<double>(stance_count);
  ground /= static_cast<double>(stance_count);

  const Eigen::Vector2d com_xy = com.head<2>();
  const Eigen::Vector2d velocity_heading(c * vcom[0] + sn * vcom[1], -sn * vcom[0] + c * vcom[1]);
  const Eigen::Vector2d zmp_rel = zmp_now - com_xy;
  const Eigen::Vector2d zmp_heading(c * zmp_rel[0] + sn * zmp_rel[1], -sn * zmp_rel[0] + c * zmp_rel[1]);
  Eigen::Vector2d desired(in.command_vx, in.command_vy);
  if (!finite2(velocity_heading) || !finite2(zmp_heading) || !finite2(desired) || !finite2(com_xy) ||
      !std::isfinite(ground) || !std::isfinite(in.command_yaw_rate))
    return result;  // FootstepMpc.solve refuses it: the Python path's fallback
  result.handled = true;

  // VelocityIntegral.update (robust planner)
  if (cfg.robust && in.plan_dt_s > 0.0) {
    const Eigen::Vector2d error = desired - velocity_heading;
    if (integral_step_index >= 0 && in.step_index != integral_step_index && integral_time_s > 0.0) {
      const Eigen::Vector2d mean_error = Eigen::Vector2d(integral.error_time_integral) / integral_time_s;
      for (int axis = 0; axis < 2; ++axis) {
        const double increment = std::abs(mean_error[axis]) <= cfg.integral_error_window_mps
                                     ? cfg.integral_gain_per_s * integral_time_s * mean_error[axis]
                                     : 0.0;
        integral.bias_mps[axis] =
            std::min(std::max(integral.bias_mps[axis] + increment, -cfg.integral_limit_mps), cfg.integral_limit_mps);
      }
      integral.error_time_integral.setZero();
      integral_time_s = 0.0;
    }
    integral_step_index = in.step_index;
    for (int axis = 0; axis < 2; ++axis)
      integral.error_time_integral[axis] = integral.error_time_integral[axis] + error[axis] * in.plan_dt_s;
    integral_time_s += in.plan_dt_s;
    result.integral_time_s = integral_time_s;
    result.integral_step_index = integral_step_index;
    desired = desired + Eigen::Vector2d(integral.bias_mps);
  }

  // FootstepMpc.solve with the CoM at the origin (t0 clipped into [0, T_s])
  const Eigen::Vector2d origin(0.0, 0.0);
  const double sign = static_cast<double>(in.support_sign);
  FootstepMpcResult best = mpc.solve(origin, velocity_heading, zmp_heading, std::min(std::max(remaining, 0.0), t_s),
                                     desired, sign, out.zmp_plan_heading, out.predicted);

  // step_timing: touchdown_velocity_error, then choose_step_timing over the earlier candidates
  if (cfg.robust && cfg.timing_enabled && !in.transition && best.status_ok) {
    const double ch = std::cosh(remaining * cfg.omega), sh = std::sinh(remaining * cfg.omega);
    const double b1 = -cfg.omega * sh;
    const double e0 = ch * velocity_heading[0] + b1 * zmp_heading[0] - desired[0];
    const double e1 = ch * velocity_heading[1] + b1 * zmp_heading[1] - desired[1];
    if (std::hypot(e0, e1) > cfg.min_velocity_error_mps) {
      const double candidate_tol = 1e-9;
      double best_t0 = remaining, best_cost = best.cost;
      s.candidate_plan.resize(n, 2);
      s.candidate_predicted.resize(n, 2);
      bool replaced = false;
      for (int k = 1;; ++k) {
        const double t0 = remaining - k * cfg.candidate_spacing_s;
        if (t0 < cfg.min_remaining_s - candidate_tol || in.swing_elapsed_s + t0 < cfg.min_swing_s - candidate_tol)
          break;
        const FootstepMpcResult candidate = mpc.solve(origin, velocity_heading, zmp_heading,
                                                      std::min(std::max(t0, 0.0), t_s), desired, sign,
                                                      s.candidate_plan, s.candidate_predicted);
        const double cost = candidate.cost + cfg.time_weight * std::pow(remaining - t0, 2.0);
        if (candidate.status_ok && cost < best_cost) {
          best_t0 = t0;
          best_cost = cost;
          best = candidate;
          s.best_plan = s.candidate_plan;
          s.best_predicted = s.candidate_predicted;
          replaced = true;
        }
      }
      if (replaced) {  // an earlier touchdown: this cycle plans for it, the gait clock moves towards it
        out.zmp_plan_heading = s.best_plan;
        out.predicted = s.best_predicted;
        result.gait_clock_advance_s = std::min(remaining - best_t0, cfg.max_advance_rate * in.plan_dt_s);
      }
    }
  }
  result.iterations = best.iterations;
  result.status_ok = best.status_ok;
  result.cost = best.cost;
  result.solve_time_us = best.solve_time_us;
  result.ground_height_m = ground;

  // the plan in the world frame: com + plan @ heading^T
  for (int i = 0; i < n; ++i) {
    const double p0 = out.zmp_plan_heading(i, 0), p1 = out.zmp_plan_heading(i, 1);
    out.zmp_plan_world(i, 0) = com_xy[0] + (p0 * c + p1 * -sn);
    out.zmp_plan_world(i, 1) = com_xy[1] + (p0 * sn + p1 * c);
  }
  out.zmp_now_world = zmp_now;

  // Eq. (10): the next support pair about p1, turned by the steering command
  const double delta = in.command_yaw_rate * (remaining + 0.5 * in.phase_swing_duration_s);
  const double a_plus = in.angle_rad + delta, a_minus = in.angle_rad - delta;
  double offsets[4][2];
  offsets[kLF][0] = std::cos(a_plus), offsets[kLF][1] = std::sin(a_plus);
  offsets[kRH][0] = -std::cos(a_plus), offsets[kRH][1] = -std::sin(a_plus);
  offsets[kRF][0] = std::cos(a_minus), offsets[kRF][1] = -std::sin(a_minus);
  offsets[kLH][0] = -std::cos(a_minus), offsets[kLH][1] = std::sin(a_minus);
  out.footholds = foot_positions;
  for (int leg = 0; leg < 4; ++leg) {
    if (in.stance[leg]) continue;
    const double u0 = out.zmp_plan_heading(0, 0) + cfg.radius_m * offsets[leg][0];
    const double u1 = out.zmp_plan_heading(0, 1) + cfg.radius_m * offsets[leg][1];
    out.footholds(leg, 0) = com_xy[0] + (c * u0 + -sn * u1);
    out.footholds(leg, 1) = com_xy[1] + (sn * u0 + c * u1);
    out.footholds(leg, 2) = ground;
  }
  return result;
}

}  // namespace anymal_native
