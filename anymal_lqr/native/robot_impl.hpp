// Robot::Impl: the Pinocchio model (for the compiled stages' sources only).
#pragma once

#include <pinocchio/multibody.hpp>

#include "robot.hpp"

namespace anymal_native {

struct Robot::Impl {
  pinocchio::Model model;
  std::vector<FootSpec> feet;
  std::vector<pinocchio::FrameIndex> foot_frames;
};

inline pinocchio::SE3 se3_of(const Eigen::Matrix4d& h) {
  return pinocchio::SE3(Eigen::Matrix3d(h.topLeftCorner<3, 3>()), Eigen::Vector3d(h.topRightCorner<3, 1>()));
}

}  // namespace anymal_native
