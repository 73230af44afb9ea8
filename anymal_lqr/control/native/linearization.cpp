#include "linearization.hpp"

#include <stdexcept>
#include <string>

#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/aba-derivatives.hpp>
#include <pinocchio/algorithm/constrained-dynamics.hpp>
#include <pinocchio/algorithm/constrained-dynamics-derivatives.hpp>
#include <pinocchio/math.hpp>

namespace anymal_native {

namespace {

using ConstraintModels = PINOCCHIO_STD_VECTOR_WITH_EIGEN_ALLOCATOR(pinocchio::RigidConstraintModel);
using ConstraintDatas = PINOCCHIO_STD_VECTOR_WITH_EIGEN_ALLOCATOR(pinocchio::RigidConstraintData);

Eigen::Matrix3d skew(const Eigen::Vector3d& w) {
  Eigen::Matrix3d m;
  m << 0.0, -w(2), w(1), w(2), 0.0, -w(0), -w(1), w(0), 0.0;
  return m;
}

pinocchio::SE3 se3_of(const Eigen::Matrix4d& h) {
  return pinocchio::SE3(Eigen::Matrix3d(h.topLeftCorner<3, 3>()), Eigen::Vector3d(h.topRightCorner<3, 1>()));
}

}  // namespace

struct BaseLinearizer::Impl {
  struct Workspace {
    explicit Workspace(const pinocchio::Model& model) : data(model) {}
    pinocchio::Data data;
    ConstraintModels models;
    ConstraintDatas datas;
  };

  pinocchio::Model model;
  std::vector<FootSpec> feet;
  std::vector<std::unique_ptr<Workspace>> workspaces;  // by stance mask
  pinocchio::ProximalSettings settings{1e-12, 0.0, 1};
  Eigen::VectorXd tau;

  Workspace& workspace(const std::vector<bool>& stance) {
    if (stance.size() != feet.size()) {
      throw std::invalid_argument("stance has " + std::to_string(stance.size()) + " entries, expected " +
                                  std::to_string(feet.size()));
    }
    unsigned key = 0;
    for (std::size_t leg = 0; leg < stance.size(); ++leg) key |= stance[leg] ? (1u << leg) : 0u;
    std::unique_ptr<Workspace>& ws = workspaces[key];
    if (!ws) {
      ws = std::make_unique<Workspace>(model);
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

  void check(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& v,
             const Eigen::Ref<const Eigen::VectorXd>& tau_in) const {
    if (q.size() != model.nq || v.size() != model.nv || tau_in.size() != model.nv) {
      throw std::invalid_argument("q, v, tau must have sizes " + std::to_string(model.nq) + ", " +
                                  std::to_string(model.nv) + ", " + std::to_string(model.nv));
    }
  }
};

BaseLinearizer::BaseLinearizer(const std::vector<JointSpec>& joints, const std::vector<FootSpec>& feet)
    : impl_(std::make_unique<Impl>()) {
  pinocchio::Model& model = impl_->model;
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
  if (model.nv < 6 || joints.empty() || joints[0].type != 0) {
    throw std::invalid_argument("the first joint must be the free-flyer base");
  }
  for (const FootSpec& foot : feet) {
    if (foot.joint < 1 || foot.joint >= static_cast<int>(model.njoints)) throw std::invalid_argument("bad foot joint");
  }
  impl_->feet = feet;
  impl_->workspaces.resize(std::size_t{1} << feet.size());
  impl_->tau = Eigen::VectorXd::Zero(model.nv);
}

BaseLinearizer::~BaseLinearizer() = default;

int BaseLinearizer::nq() const { return impl_->model.nq; }
int BaseLinearizer::nv() const { return impl_->model.nv; }

void BaseLinearizer::linearize(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& v,
                               const Eigen::Ref<const Eigen::VectorXd>& tau0, const std::vector<bool>& stance,
                               Eigen::Ref<RowMatrix> a, Eigen::Ref<RowMatrix> b) {
  Impl& impl = *impl_;
  impl.check(q, v, tau0);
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
  Eigen::MatrixXd ddq_dtau;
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
  impl.check(q, v, tau);
  Impl::Workspace& ws = impl.workspace(stance);
  if (ws.models.empty()) return pinocchio::aba(impl.model, ws.data, q, v, tau);
  return pinocchio::constraintDynamics(impl.model, ws.data, q, v, tau, ws.models, ws.datas, impl.settings);
}

}  // namespace anymal_native
