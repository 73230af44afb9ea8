#include "references.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <stdexcept>

#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/math.hpp>

#include "robot_impl.hpp"

namespace anymal_native {

namespace {

struct Sample {
  double position, velocity, acceleration;
};

/// swing.hermite: the cubic Hermite segment on [0, duration] at t (clipped), the same expressions.
Sample hermite(double p0, double v0, double p1, double v1, double duration, double t) {
  t = std::min(std::max(t, 0.0), duration);
  const double d = duration;
  const double a2 = (3.0 * (p1 - p0) - (2.0 * v0 + v1) * d) / std::pow(d, 2.0);
  const double a3 = (2.0 * (p0 - p1) + (v0 + v1) * d) / std::pow(d, 3.0);
  return {p0 + v0 * t + a2 * std::pow(t, 2.0) + a3 * std::pow(t, 3.0), v0 + 2.0 * a2 * t + 3.0 * a3 * std::pow(t, 2.0),
          2.0 * a2 + 6.0 * a3 * t};
}

/// base_state.wrap_angle: (a + pi) mod 2 pi - pi, with NumPy's remainder (the sign of the divisor).
double wrap_angle(double angle) {
  const double divisor = 2.0 * M_PI;
  double mod = std::fmod(angle + M_PI, divisor);
  if (mod != 0.0) {
    if (mod < 0.0) mod += divisor;
  } else {
    mod = std::copysign(0.0, divisor);
  }
  return mod - M_PI;
}

/// swing.SwingTrajectory: one foot's reference from lift-off to touchdown.
struct Swing {
  bool active = false;
  double duration = 0.0, t = 0.0;
  Eigen::Vector3d liftoff, target;
  Eigen::Vector2d xy, vxy;

  void start(const Eigen::Vector3d& liftoff_position, double swing_duration_s) {
    active = true;
    duration = swing_duration_s;
    liftoff = liftoff_position;
    xy = liftoff.head<2>();
    vxy.setZero();
    t = 0.0;
    target = liftoff;
  }

  void sample(const ReferenceSettings& cfg, double elapsed_s, const Eigen::Vector3d& foothold, double dt_s,
              Eigen::Vector3d& pos, Eigen::Vector3d& vel, Eigen::Vector3d& acc) {
    const double remaining = duration - t;
    if (remaining > cfg.freeze_before_touchdown_s) {
      target = foothold;
    } else if (remaining > cfg.late_retarget_until_s && cfg.late_retarget_speed_mps > 0.0) {
      // swing.late_retarget
      const double max_step = cfg.late_retarget_speed_mps * dt_s;
      const Eigen::Vector2d delta = foothold.head<2>() - target.head<2>();
      const double distance = std::hypot(delta[0], delta[1]);
      if (distance <= max_step) {
        target.head<2>() += delta;
      } else {
        target.head<2>() += delta * (max_step / distance);
      }
    }
    const double t_next = std::min(elapsed_s + dt_s, duration);
    const double step = t_next - t;
    for (int k = 0; k < 2; ++k) {
      const Sample s = remaining > 1e-9 ? hermite(xy[k], vxy[k], target[k], 0.0, remaining, step)
                                        : Sample{target[k], 0.0, 0.0};
      pos[k] = s.position;
      vel[k] = s.velocity;
      acc[k] = s.acceleration;
    }
    const double half = 0.5 * duration;
    const double descent = std::min(half, cfg.max_descent_s);
    const double apex = liftoff[2] + cfg.apex_height_m;
    Sample z;
    if (t_next <= half) {
      z = hermite(liftoff[2], 0.0, apex, 0.0, half, t_next);
    } else if (t_next <= duration - descent) {
      z = {apex, 0.0, 0.0};
    } else {
      z = hermite(apex, 0.0, target[2] - cfg.touchdown_depth_m, 0.0, descent, t_next - (duration - descent));
    }
    pos[2] = z.position;
    vel[2] = z.velocity;
    acc[2] = z.acceleration;
    if (step > 0.0) {
      xy = pos.head<2>();
      vxy = vel.head<2>();
      t = t_next;
    }
  }
};

}  // namespace

struct ReferenceCore::Impl {
  Impl(const Robot& robot_, const ReferenceSettings& settings_)
      : robot(robot_), model(robot_.impl->model), data(model), cfg(settings_) {}
  Robot robot;
  const pinocchio::Model& model;
  pinocchio::Data data;
  ReferenceSettings cfg;
  std::array<Swing, 4> swings;
  bool has_yaw = false;
  double yaw_desired = 0.0;
};

ReferenceCore::ReferenceCore(const Robot& robot, const ReferenceSettings& settings)
    : impl_(std::make_unique<Impl>(robot, settings)) {
  if (robot.num_feet() != 4) throw std::invalid_argument("references: a robot with four feet expected");
}
ReferenceCore::~ReferenceCore() = default;

double ReferenceCore::update(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& v,
                             const std::vector<bool>& stance, double swing_elapsed_s, double swing_duration_s,
                             double yaw_rate, double yaw_dt_s, const Eigen::Ref<const RowMatrix>& footholds,
                             const Eigen::Vector2d& zmp_now, double ground_height_m,
                             const Eigen::Ref<const RowMatrix>& foot_positions, ReferenceOut& out) {
  Impl& s = *impl_;
  const ReferenceSettings& cfg = s.cfg;
  check_sizes(s.robot, q.size(), v.size(), v.size());
  stance_key(s.robot, stance);
  if (footholds.rows() != 4 || footholds.cols() != 3 || foot_positions.rows() != 4 || foot_positions.cols() != 3 ||
      out.base_state.size() != 12 || out.base_acceleration.size() != 6 || out.swing_position.rows() != 4 ||
      out.swing_position.cols() != 3 || out.swing_velocity.rows() != 4 || out.swing_velocity.cols() != 3 ||
      out.swing_acceleration.rows() != 4 || out.swing_acceleration.cols() != 3)
    throw std::invalid_argument("references: footholds and foot positions (4 x 3), X_d (12), acceleration (6) and "
                                "swing references (4 x 3) expected");
  // planner.com_state
  pinocchio::centerOfMass(s.model, s.data, q, v);
  const Eigen::Vector3d com = s.data.com[0], vcom = s.data.vcom[0];
  const Eigen::Matrix3d rotation = Eigen::Quaterniond(q[6], q[3], q[4], q[5]).toRotationMatrix();
  const double yaw = pinocchio::rpy::matrixToRpy(rotation)[2];
  const Eigen::Vector3d base_vel_world = rotation * v.head<3>();
  bool walking = false;
  for (int leg = 0; leg < 4; ++leg) {
    if (stance[leg]) s.swings[leg].active = false;  // a landed leg's spline is forgotten
    walking = walking || !stance[leg];
  }
  if (!s.has_yaw) {
    s.yaw_desired = yaw;
    s.has_yaw = true;
  }
  const double error = wrap_angle(s.yaw_desired + yaw_rate * yaw_dt_s - yaw);
  s.yaw_desired = yaw + std::min(std::max(error, -cfg.max_yaw_error_rad), cfg.max_yaw_error_rad);

  out.base_state.setZero();
  out.base_acceleration.setZero();
  if (walking) {
    for (int leg = 0; leg < 4; ++leg) {
      if (stance[leg]) continue;
      Swing& swing = s.swings[leg];
      if (!swing.active) swing.start(foot_positions.row(leg).transpose(), swing_duration_s);
      Eigen::Vector3d pos, vel, acc;
      swing.sample(cfg, swing_elapsed_s, footholds.row(leg).transpose(), cfg.control_period_s, pos, vel, acc);
      out.swing_position.row(leg) = pos.transpose();
      out.swing_velocity.row(leg) = vel.transpose();
      out.swing_acceleration.row(leg) = acc.transpose();
    }
    // Eq. (2) with t = one control period, from the current CoM state and ZMP p0.
    const Eigen::Matrix2d& a = cfg.transition_a;
    const Eigen::Vector2d& b = cfg.transition_b;
    for (int k = 0; k < 2; ++k) {
      const double com_next = a(0, 0) * com[k] + a(0, 1) * vcom[k] + b[0] * zmp_now[k];
      const double vcom_next = a(1, 0) * com[k] + a(1, 1) * vcom[k] + b[1] * zmp_now[k];
      out.base_state[k] = q[k] + (com_next - com[k]);
      out.base_state[6 + k] = base_vel_world[k] + (vcom_next - vcom[k]);
      out.base_acceleration[k] = std::pow(cfg.omega, 2.0) * (com[k] - zmp_now[k]);
    }
  } else {
    for (int k = 0; k < 2; ++k) out.base_state[k] = q[k] + (zmp_now[k] - com[k]);
  }
  out.base_state[2] = ground_height_m + cfg.base_height_m;
  out.base_state[11] = yaw_rate;
  return s.yaw_desired;
}

}  // namespace anymal_native
