#include <stdexcept>
#include <string>

#include "robot_impl.hpp"

namespace anymal_native {

Robot::Robot(const std::vector<JointSpec>& joints, const std::vector<FootSpec>& feet) {
  auto built = std::make_shared<Impl>();
  pinocchio::Model& model = built->model;
  if (joints.empty() || joints[0].type != 0) throw std::invalid_argument("the first joint must be the free-flyer base");
  for (std::size_t i = 0; i < joints.size(); ++i) {
    const JointSpec& spec = joints[i];
    const std::string name = "joint_" + std::to_string(i + 1);
    if (spec.parent < 0 || spec.parent > static_cast<int>(i)) throw std::invalid_argument("bad parent of " + name);
    const auto parent = static_cast<pinocchio::JointIndex>(spec.parent);
    const pinocchio::SE3 placement = se3_of(spec.placement);
    pinocchio::JointIndex id;
    switch (spec.type) {
      case 0: id = model.addJoint(parent, pinocchio::JointModelFreeFlyer(), placement, name); break;
      case 1: id = model.addJoint(parent, pinocchio::JointModelRX(), placement, name); break;
      case 2: id = model.addJoint(parent, pinocchio::JointModelRY(), placement, name); break;
      case 3: id = model.addJoint(parent, pinocchio::JointModelRZ(), placement, name); break;
      default: throw std::invalid_argument("unsupported joint type of " + name);
    }
    model.appendBodyToJoint(id, pinocchio::Inertia(spec.mass, spec.lever, spec.inertia), pinocchio::SE3::Identity());
  }
  for (std::size_t leg = 0; leg < feet.size(); ++leg) {
    const FootSpec& foot = feet[leg];
    if (foot.joint < 1 || foot.joint >= static_cast<int>(model.njoints)) throw std::invalid_argument("bad foot joint");
    built->foot_frames.push_back(model.addFrame(pinocchio::Frame("foot_" + std::to_string(leg),
                                                                 static_cast<pinocchio::JointIndex>(foot.joint), 0,
                                                                 se3_of(foot.placement), pinocchio::OP_FRAME)));
  }
  built->feet = feet;
  impl = std::move(built);
}

int Robot::nq() const { return impl->model.nq; }
int Robot::nv() const { return impl->model.nv; }
int Robot::num_feet() const { return static_cast<int>(impl->feet.size()); }

unsigned stance_key(const Robot& robot, const std::vector<bool>& stance) {
  if (static_cast<int>(stance.size()) != robot.num_feet()) {
    throw std::invalid_argument("stance has " + std::to_string(stance.size()) + " entries, expected " +
                                std::to_string(robot.num_feet()));
  }
  unsigned key = 0;
  for (std::size_t leg = 0; leg < stance.size(); ++leg) key |= stance[leg] ? (1u << leg) : 0u;
  return key;
}

void check_sizes(const Robot& robot, Eigen::Index q, Eigen::Index v, Eigen::Index tau) {
  if (q != robot.nq() || v != robot.nv() || tau != robot.nv()) {
    throw std::invalid_argument("q, v, tau must have sizes " + std::to_string(robot.nq()) + ", " +
                                std::to_string(robot.nv()) + ", " + std::to_string(robot.nv()));
  }
}

}  // namespace anymal_native
