#include "state_estimator.hpp"

#include <stdexcept>

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>

#include "robot_impl.hpp"

namespace anymal_native {

namespace {
constexpr Eigen::Index kState = 18;  // p (3), v (3), four feet (12)
constexpr Eigen::Index kFeet = 4;
}  // namespace

struct KalmanCycle::Impl {
  Impl(const Robot& robot_, const EstimatorModel& model_)
      : robot(robot_), model(robot_.impl->model), data(model), config(model_) {
    frame_jacobian = Eigen::MatrixXd::Zero(6, model.nv);
  }
  Robot robot;
  const pinocchio::Model& model;
  pinocchio::Data data;
  EstimatorModel config;
  Eigen::MatrixXd frame_jacobian;
};

KalmanCycle::KalmanCycle(const Robot& robot, const EstimatorModel& model)
    : impl_(std::make_unique<Impl>(robot, model)) {
  if (robot.num_feet() != kFeet) throw std::invalid_argument("the estimator needs a robot with four feet");
}
KalmanCycle::~KalmanCycle() = default;

std::vector<bool> KalmanCycle::step(const Eigen::Ref<const Eigen::Vector4d>& quaternion_xyzw,
                                    const Eigen::Ref<const Eigen::Vector3d>& linear_acceleration_body,
                                    const Eigen::Ref<const Eigen::Vector3d>& angular_velocity_body,
                                    const Eigen::Ref<const Eigen::VectorXd>& q,
                                    const Eigen::Ref<const Eigen::VectorXd>& v, const std::vector<bool>& candidates,
                                    const Eigen::Ref<const Eigen::VectorXd>& process_noise_diagonal,
                                    Eigen::Ref<Eigen::VectorXd> x, Eigen::Ref<RowMatrix> p) {
  Impl& impl = *impl_;
  check_sizes(impl.robot, q.size(), v.size(), v.size());
  const unsigned offered = stance_key(impl.robot, candidates);
  if (x.size() != kState || p.rows() != kState || p.cols() != kState || process_noise_diagonal.size() != kState) {
    throw std::invalid_argument("estimator: x, p and the process noise must have 18, 18 x 18 and 18 entries");
  }
  const EstimatorModel& cfg = impl.config;
  const pinocchio::Model& model = impl.model;
  pinocchio::Data& data = impl.data;
  const Eigen::Matrix3d rotation =
      Eigen::Quaterniond(quaternion_xyzw(3), quaternion_xyzw(0), quaternion_xyzw(1), quaternion_xyzw(2))
          .toRotationMatrix();

  // Leg kinematics in the base frame (StateEstimator.leg_kinematics).
  pinocchio::computeJointJacobians(model, data, q);
  pinocchio::updateFramePlacements(model, data);
  Eigen::Matrix<double, kFeet, 3, Eigen::RowMajor> feet_base, feet_velocity_base;
  for (Eigen::Index leg = 0; leg < kFeet; ++leg) {
    const pinocchio::FrameIndex fid = impl.robot.impl->foot_frames[static_cast<std::size_t>(leg)];
    feet_base.row(leg) = data.oMf[fid].translation().transpose();
    impl.frame_jacobian.setZero();
    pinocchio::getFrameJacobian(model, data, fid, pinocchio::LOCAL_WORLD_ALIGNED, impl.frame_jacobian);
    feet_velocity_base.row(leg) = (impl.frame_jacobian.topRows<3>() * v).transpose();
  }

  // Predict: x <- F x + u, P <- F P F^T + Q, F = I with dt between velocity and position.
  const double dt = cfg.dt;
  const Eigen::Vector3d acc = rotation * linear_acceleration_body + Eigen::Vector3d(0.0, 0.0, -cfg.gravity);
  Eigen::Matrix<double, kState, kState> f = Eigen::Matrix<double, kState, kState>::Identity();
  f.block<3, 3>(0, 3) = dt * Eigen::Matrix3d::Identity();
  Eigen::Matrix<double, kState, 1> mean = f * x;
  mean.segment<3>(0) += 0.5 * dt * dt * acc;
  mean.segment<3>(3) += dt * acc;
  Eigen::Matrix<double, kState, kState> cov = f * Eigen::Matrix<double, kState, kState>(p) * f.transpose();
  cov.diagonal() += process_noise_diagonal;

  // The rows: every foot's position relative to the base, then each gated stance foot's velocity and height.
  const Eigen::Index max_rows = 3 * kFeet + 4 * kFeet;
  Eigen::MatrixXd h = Eigen::MatrixXd::Zero(max_rows, kState);
  Eigen::VectorXd y(max_rows), r(max_rows);
  for (Eigen::Index leg = 0; leg < kFeet; ++leg) {
    h.block<3, 3>(3 * leg, 0) = -Eigen::Matrix3d::Identity();
    h.block<3, 3>(3 * leg, 6 + 3 * leg) = Eigen::Matrix3d::Identity();
    y.segment<3>(3 * leg) = rotation * feet_base.row(leg).transpose();
  }
  r.head(3 * kFeet).setConstant(cfg.foot_position_variance);
  Eigen::Index rows = 3 * kFeet;
  std::vector<bool> trusted(kFeet, false);
  if (offered != 0) {
    const Eigen::Matrix3d gate = (cov.block<3, 3>(3, 3) + cfg.velocity_variance * Eigen::Matrix3d::Identity());
    const Eigen::PartialPivLU<Eigen::Matrix3d> gate_lu(gate);
    for (Eigen::Index leg = 0; leg < kFeet; ++leg) {
      if (!((offered >> leg) & 1u)) continue;
      const Eigen::Vector3d foot = feet_base.row(leg).transpose();
      const Eigen::Vector3d relative = angular_velocity_body.cross(foot) + feet_velocity_base.row(leg).transpose();
      const Eigen::Vector3d velocity = -(rotation * relative);
      const Eigen::Vector3d residual = velocity - mean.segment<3>(3);
      if (residual.dot(gate_lu.solve(residual)) > cfg.gate_chi2) continue;
      trusted[static_cast<std::size_t>(leg)] = true;
      h.block<3, 3>(rows, 3) = Eigen::Matrix3d::Identity();
      y.segment<3>(rows) = velocity;
      r.segment<3>(rows).setConstant(cfg.velocity_variance);
      h(rows + 3, 8 + 3 * leg) = 1.0;
      y(rows + 3) = cfg.foot_height;
      r(rows + 3) = cfg.height_variance;
      rows += 4;
    }
  }

  // Update (LinearKalmanFilter.update, the Joseph form).
  const auto hr = h.topRows(rows);
  const Eigen::MatrixXd hp = hr * cov;
  Eigen::MatrixXd s = hp * hr.transpose();
  s.diagonal() += r.head(rows);
  const Eigen::MatrixXd gain = s.partialPivLu().solve(hp).transpose();
  mean += gain * (y.head(rows) - hr * mean);
  Eigen::Matrix<double, kState, kState> a = Eigen::Matrix<double, kState, kState>::Identity();
  a.noalias() -= gain * hr;
  cov = a * cov * a.transpose() + gain * r.head(rows).asDiagonal() * gain.transpose();
  x = mean;
  p = cov;
  return trusted;
}

}  // namespace anymal_native
