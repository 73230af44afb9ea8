#include "contact_dynamics.hpp"

#include <stdexcept>
#include <string>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include "robot_impl.hpp"

namespace anymal_native {

struct ContactDynamics::Impl {
  Impl(const Robot& robot_, double null_eigenvalue_)
      : robot(robot_), model(robot_.impl->model), data(model), null_eigenvalue(null_eigenvalue_) {
    zero = Eigen::VectorXd::Zero(model.nv);
    frame_jacobian = Eigen::MatrixXd::Zero(6, model.nv);
  }
  Robot robot;
  const pinocchio::Model& model;
  pinocchio::Data data;
  Eigen::VectorXd zero;
  Eigen::MatrixXd frame_jacobian;
  double null_eigenvalue;
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eigen;
};

ContactDynamics::ContactDynamics(const Robot& robot, double null_eigenvalue)
    : impl_(std::make_unique<Impl>(robot, null_eigenvalue)) {}
ContactDynamics::~ContactDynamics() = default;

void ContactDynamics::compute(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& v,
                              const std::vector<bool>& stance, ContactTermsOut& out) {
  Impl& impl = *impl_;
  check_sizes(impl.robot, q.size(), v.size(), v.size());
  const unsigned key = stance_key(impl.robot, stance);
  const pinocchio::Model& model = impl.model;
  pinocchio::Data& data = impl.data;
  const Eigen::Index nv = model.nv;
  const Eigen::Index feet = impl.robot.num_feet();
  Eigen::Index k = 0;
  for (Eigen::Index leg = 0; leg < feet; ++leg) k += (key >> leg) & 1u;
  const auto square = [nv](const Eigen::Ref<RowMatrix>& m) { return m.rows() == nv && m.cols() == nv; };
  if (!square(out.mass_matrix) || out.nonlinear.size() != nv || out.contact_jacobian.rows() != 3 * feet ||
      out.contact_jacobian.cols() != nv || out.contact_drift.size() != 3 * feet || !square(out.projector) ||
      !square(out.constraint_inertia) || out.projector_dot_v.size() != nv || out.foot_jacobians.rows() != 3 * feet ||
      out.foot_jacobians.cols() != nv || out.foot_drifts.rows() != feet || out.foot_drifts.cols() != 3 ||
      out.foot_positions.rows() != feet || out.foot_positions.cols() != 3 || !square(out.torque_map)) {
    throw std::invalid_argument("contact terms: output arrays of the wrong shape");
  }
  // The same sequence as ProjectedDynamics.compute.
  pinocchio::forwardKinematics(model, data, q, v, impl.zero);
  pinocchio::computeJointJacobians(model, data);
  pinocchio::updateFramePlacements(model, data);
  pinocchio::crba(model, data, q);
  data.M.triangularView<Eigen::StrictlyLower>() = data.M.transpose().triangularView<Eigen::StrictlyLower>();
  out.mass_matrix = data.M;
  out.nonlinear = pinocchio::nonLinearEffects(model, data, q, v);
  Eigen::Index row = 0;
  for (Eigen::Index leg = 0; leg < feet; ++leg) {
    const pinocchio::FrameIndex fid = impl.robot.impl->foot_frames[static_cast<std::size_t>(leg)];
    impl.frame_jacobian.setZero();
    pinocchio::getFrameJacobian(model, data, fid, pinocchio::LOCAL_WORLD_ALIGNED, impl.frame_jacobian);
    out.foot_jacobians.middleRows(3 * leg, 3) = impl.frame_jacobian.topRows<3>();
    out.foot_drifts.row(leg) =
        pinocchio::getFrameClassicalAcceleration(model, data, fid, pinocchio::LOCAL_WORLD_ALIGNED).linear().transpose();
    out.foot_positions.row(leg) = data.oMf[fid].translation().transpose();
    if ((key >> leg) & 1u) {
      out.contact_jacobian.middleRows(row, 3) = out.foot_jacobians.middleRows(3 * leg, 3);
      out.contact_drift.segment<3>(row) = out.foot_drifts.row(leg).transpose();
      row += 3;
    }
  }
  if (k == 0) {
    out.projector.setIdentity();
    out.projector_dot_v.setZero();
  } else {
    // J_c^+ = J^T (J J^T)^-1 (J_c has full row rank), P = I - J_c^+ J_c, Pdot v = -J_c^+ Jdot_c v.
    const Eigen::MatrixXd jc = out.contact_jacobian.topRows(3 * k);
    const Eigen::MatrixXd jc_pinv = Eigen::MatrixXd(jc * jc.transpose()).ldlt().solve(jc).transpose();
    out.projector = -jc_pinv * jc;
    out.projector.diagonal().array() += 1.0;
    out.projector_dot_v = -jc_pinv * out.contact_drift.head(3 * k);
  }
  out.constraint_inertia = out.projector * out.mass_matrix;
  out.constraint_inertia -= out.projector;
  out.constraint_inertia.diagonal().array() += 1.0;

  // W of ProjectedDynamics.torque_map: P S tau = P b has the least-norm solution tau_base = 0,
  // tau_j = P_jj^+ (P b)_j, with P_jj^+ from the eigenvalues of P_jj above null_eigenvalue.
  const Eigen::Index nj = nv - 6;
  impl.eigen.compute(out.projector.bottomRightCorner(nj, nj));
  if (impl.eigen.info() != Eigen::Success) throw std::runtime_error("torque map: eigendecomposition failed");
  Eigen::MatrixXd pinv = Eigen::MatrixXd::Zero(nj, nj);
  const Eigen::VectorXd& eigenvalues = impl.eigen.eigenvalues();
  const Eigen::MatrixXd& vectors = impl.eigen.eigenvectors();
  for (Eigen::Index i = 0; i < nj; ++i) {
    if (eigenvalues(i) > impl.null_eigenvalue) pinv.noalias() += vectors.col(i) * (vectors.col(i).transpose() / eigenvalues(i));
  }
  out.torque_map.topRows(6).setZero();
  out.torque_map.bottomRows(nj).noalias() = pinv * out.projector.bottomRows(nj);
}

void ContactDynamics::foot_positions(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Ref<RowMatrix> out) {
  Impl& impl = *impl_;
  check_sizes(impl.robot, q.size(), impl.model.nv, impl.model.nv);
  const Eigen::Index feet = impl.robot.num_feet();
  if (out.rows() != feet || out.cols() != 3) throw std::invalid_argument("foot positions: output must be feet x 3");
  pinocchio::framesForwardKinematics(impl.model, impl.data, q);
  for (Eigen::Index leg = 0; leg < feet; ++leg) {
    out.row(leg) = impl.data.oMf[impl.robot.impl->foot_frames[static_cast<std::size_t>(leg)]].translation().transpose();
  }
}

}  // namespace anymal_native
