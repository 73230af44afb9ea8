#include "linearization.hpp"

#include "robot_impl.hpp"

#include <stdexcept>
#include <string>

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/aba-derivatives.hpp>
#include <pinocchio/algorithm/constrained-dynamics.hpp>
#include <pinocchio/algorithm/constrained-dynamics-derivatives.hpp>
#include <pinocchio/math.hpp>

namespace anymal_native {

namespace {

using ConstraintModels = std::vector<pinocchio::RigidConstraintModel>;
using ConstraintDatas = std::vector<pinocchio::RigidConstraintData>;

Eigen::Matrix3d skew(const Eigen::Vector3d& w) {
  Eigen::Matrix3d m;
  m << 0.0, -w(2), w(1), w(2), 0.0, -w(0), -w(1), w(0), 0.0;
  return m;
}

}  // namespace

struct BaseLinearizer::Impl {
  struct Workspace {
    explicit Workspace(const pinocchio::Model& model) : data(model) {}
    pinocchio::Data data;
    ConstraintModels models;
    ConstraintDatas datas;
  };

  explicit Impl(const Robot& robot_) : robot(robot_), model(robot_.impl->model) {
    workspaces.resize(std::size_t{1} << robot.num_feet());
    tau = Eigen::VectorXd::Zero(model.nv);
  }

  Robot robot;  // shares the model
  const pinocchio::Model& model;
  std::vector<std::unique_ptr<Workspace>> workspaces;  // by stance mask
  pinocchio::ProximalSettings settings{1e-12, 0.0, 1};
  Eigen::VectorXd tau;

  Workspace& workspace(const std::vector<bool>& stance) {
    const unsigned key = stance_key(robot, stance);
    std::unique_ptr<Workspace>& ws = workspaces[key];
    if (!ws) {
      ws = std::make_unique<Workspace>(model);
      const auto& feet = robot.impl->feet;
      for (std::size_t leg = 0; leg < feet.size(); ++leg) {
        if (!stance[leg]) continue;
        ws->models.emplace_back(pinocchio::CONTACT_3D, model, static_cast<pinocchio::JointIndex>(feet[leg].joint),
                                se3_of(feet[leg].placement), pinocchio::LOCAL_WORLD_ALIGNED);
        ws->datas.emplace_back(ws->models.back());
      }
      pinocchio::initConstraintDynamics(model, ws->data, ws->models, ws->datas);
    }
    return *ws;
  }
};

BaseLinearizer::BaseLinearizer(const Robot& robot) : impl_(std::make_unique<Impl>(robot)) {}

BaseLinearizer::~BaseLinearizer() = default;


void BaseLinearizer::linearize(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& v,
                               const Eigen::Ref<const Eigen::VectorXd>& tau0, const std::vector<bool>& stance,
                               Eigen::Ref<RowMatrix> a, Eigen::Ref<RowMatrix> b) {
  Impl& impl = *impl_;
  check_sizes(impl.robot, q.size(), v.size(), tau0.size());
  const pinocchio::Model& model = impl.model;
  const int nv = model.nv;
  if (a.rows() != 12 || a.cols() != 12 || b.rows() != 12 || b.cols() != nv) {
    throw std::invalid_argument("a must be 12x12 and b 12x" + std::to_string(nv));
  }
  Impl::Workspace& ws = impl.workspace(stance);
  pinocchio::Data& data = ws.data;
  Eigen::VectorXd& tau = impl.tau;
  tau.head<6>().setZero();
  tau.tail(nv - 6) = tau0.tail(nv - 6);
  if (ws.models.empty()) {
    pinocchio::computeABADerivatives(model, data, q, v, tau);
    data.Minv.triangularView<Eigen::StrictlyLower>() = data.Minv.transpose().triangularView<Eigen::StrictlyLower>();
  } else {
    pinocchio::constraintDynamics(model, data, q, v, tau, ws.models, ws.datas, impl.settings);
    pinocchio::computeConstraintDynamicsDerivatives(model, data, ws.models, ws.datas, impl.settings);
  }
  const Eigen::MatrixXd& ddq_dq = data.ddq_dq;
  const Eigen::MatrixXd& ddq_dv = data.ddq_dv;
  const Eigen::MatrixXd& dtau = ws.models.empty() ? data.Minv : data.ddq_dtau;

  // Chain rule of AnalyticBaseLinearizer (see its docstring): X = [p, rpy, v_world, omega_body].
  const Eigen::Quaterniond quaternion(q(6), q(3), q(4), q(5));
  const Eigen::Matrix3d rotation = quaternion.toRotationMatrix();
  const Eigen::Vector3d v_b = v.segment<3>(0);
  const Eigen::Vector3d omega = v.segment<3>(3);
  const Eigen::Vector3d c = data.ddq.head<3>() + omega.cross(v_b);
  const Eigen::Matrix3d e = pinocchio::rpy::computeRpyJacobian(pinocchio::rpy::matrixToRpy(rotation), pinocchio::LOCAL);
  const Eigen::Matrix3d skew_vb = skew(v_b);
  const Eigen::Matrix3d skew_omega = skew(omega);
  const Eigen::Matrix3d dv_b_drpy = skew_vb * e;
  Eigen::Matrix<double, 6, 9> da;
  da.leftCols<3>() = ddq_dq.block<6, 3>(0, 3) * e + ddq_dv.block<6, 3>(0, 0) * dv_b_drpy;
  da.middleCols<3>(3) = ddq_dv.block<6, 3>(0, 0) * rotation.transpose();
  da.rightCols<3>() = ddq_dv.block<6, 3>(0, 3);
  Eigen::Matrix<double, 3, 9> dc = da.topRows<3>();
  dc.leftCols<3>() += skew_omega * dv_b_drpy;
  dc.middleCols<3>(3) += skew_omega * rotation.transpose();
  dc.rightCols<3>() -= skew_vb;

  a.setZero();
  a.block<6, 6>(0, 6).setIdentity();
  a.block<3, 9>(6, 3) = rotation * dc;
  a.block<3, 3>(6, 3) -= rotation * skew(c) * e;
  a.block<3, 9>(9, 3) = da.bottomRows<3>();
  b.setZero();
  b.block(6, 6, 3, nv - 6) = rotation * dtau.block(0, 6, 3, nv - 6);
  b.block(9, 6, 3, nv - 6) = dtau.block(3, 6, 3, nv - 6);
}

Eigen::VectorXd BaseLinearizer::forward_dynamics(const Eigen::Ref<const Eigen::VectorXd>& q,
                                                 const Eigen::Ref<const Eigen::VectorXd>& v,
                                                 const Eigen::Ref<const Eigen::VectorXd>& tau,
                                                 const std::vector<bool>& stance) {
  Impl& impl = *impl_;
  check_sizes(impl.robot, q.size(), v.size(), tau.size());
  Impl::Workspace& ws = impl.workspace(stance);
  if (ws.models.empty()) return pinocchio::aba(impl.model, ws.data, q, v, tau);
  return pinocchio::constraintDynamics(impl.model, ws.data, q, v, tau, ws.models, ws.datas, impl.settings);
}

}  // namespace anymal_native
