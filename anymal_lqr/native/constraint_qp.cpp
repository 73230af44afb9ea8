#include "constraint_qp.hpp"

#include <cmath>
#include <limits>
#include <proxsuite/proxqp/dense/dense.hpp>
#include <stdexcept>

namespace anymal_native {

namespace pq = proxsuite::proxqp;

namespace {
constexpr int kPyramidFaces = 8;
constexpr int kRowsPerContact = kPyramidFaces + 1;
constexpr int kMaxContacts = 4;
constexpr int kContactRows = kRowsPerContact * kMaxContacts;
constexpr double kInf = 1e20;  // constraint_qp._INF
constexpr double kMotionTolerance = 1e-9;
}  // namespace

struct ConstraintQpSolver::Impl {
  ConstraintQpSettings cfg;
  Eigen::Matrix<double, kPyramidFaces, 3> pyramid;
  std::unique_ptr<pq::dense::QP<double>> qp, relaxed;
  int joints = -1;
  int rows_total = kContactRows;  // the contact rows, then 2 nj predicted-envelope rows (predictive())
  // Per-cycle workspaces (the joint count is fixed by the first call); box_lower/box_upper: this cycle's torque
  // bounds (the drives' envelope at the state's joint speeds, ConstraintQp.torque_limits).
  Eigen::MatrixXd minv, minv_jt, gram, rhs, solution, force_map, c, hessian, force, acc_matrix;
  Eigen::VectorXd offset, lower, upper, tau_m, g, rows, box_lower, box_upper, acc_offset;

  bool predictive() const { return cfg.envelope_max_speed_radps > 0.0 && cfg.envelope_lookahead_s > 0.0; }

  void configure(int nj) {
    if (joints == nj) return;
    joints = nj;
    rows_total = kContactRows + (predictive() ? 2 * nj : 0);
    qp = std::make_unique<pq::dense::QP<double>>(nj, 0, rows_total, true);
    settle(*qp);
    qp->settings.initial_guess = pq::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
    relaxed.reset();
    qp_initialized = false;
  }

  void settle(pq::dense::QP<double>& problem) const {  // constraint_qp._dense_qp
    problem.settings.eps_abs = cfg.eps_abs;
    problem.settings.eps_rel = 0.0;
    problem.settings.max_iter = cfg.max_iter;
    problem.settings.max_iter_in = cfg.max_iter_in;
    problem.settings.verbose = false;
  }

  /// ConstraintQp.polish: the KKT solution on ProxQP's active set, kept only if feasible and close.
  Eigen::VectorXd polish(const Eigen::VectorXd& tau) const {
    const Eigen::Index nj = tau.size();
    const Eigen::VectorXd at = c * tau;
    std::vector<Eigen::Index> upper_rows, lower_rows, box_rows;
    for (Eigen::Index i = 0; i < rows_total; ++i) {
      if (upper[i] < kInf && at[i] >= upper[i] - cfg.active_tolerance) upper_rows.push_back(i);
    }
    for (Eigen::Index i = 0; i < rows_total; ++i) {
      if (lower[i] > -kInf && at[i] <= lower[i] + cfg.active_tolerance) lower_rows.push_back(i);
    }
    for (Eigen::Index j = 0; j < nj; ++j) {
      if (tau[j] >= box_upper[j] - cfg.active_tolerance || tau[j] <= box_lower[j] + cfg.active_tolerance)
        box_rows.push_back(j);
    }
    const Eigen::Index k = static_cast<Eigen::Index>(upper_rows.size() + lower_rows.size() + box_rows.size());
    Eigen::MatrixXd kkt = Eigen::MatrixXd::Zero(nj + k, nj + k);
    Eigen::VectorXd right(nj + k);
    kkt.topLeftCorner(nj, nj) = hessian;
    right.head(nj).noalias() = hessian * tau_m;
    Eigen::Index r = nj;
    for (Eigen::Index i : upper_rows) {
      kkt.block(r, 0, 1, nj) = c.row(i);
      right[r++] = upper[i];
    }
    for (Eigen::Index i : lower_rows) {
      kkt.block(r, 0, 1, nj) = c.row(i);
      right[r++] = lower[i];
    }
    for (Eigen::Index j : box_rows) {
      kkt(r, j) = 1.0;
      right[r++] = tau[j] >= box_upper[j] - cfg.active_tolerance ? box_upper[j] : box_lower[j];
    }
    kkt.topRightCorner(nj, k) = kkt.bottomLeftCorner(k, nj).transpose();
    // The least-squares, least-norm solution (NumPy's lstsq on the Python path).
    const Eigen::VectorXd polished = Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd>(kkt).solve(right).head(nj);
    const Eigen::VectorXd at_polished = c * polished;
    const double agree = cfg.polish_agreement;
    const bool feasible = (at_polished.array() <= upper.array() + agree).all() &&
                          (at_polished.array() >= lower.array() - agree).all() &&
                          (polished.array() <= box_upper.array() + agree).all() &&
                          (polished.array() >= box_lower.array() - agree).all();
    if (feasible && polished.allFinite() && (polished - tau).cwiseAbs().maxCoeff() <= agree) return polished;
    return tau;
  }

  /// ConstraintQp.solve_relaxed: slack on every contact and predicted-envelope row; false if it did not converge.
  bool solve_relaxed(Eigen::VectorXd& tau) {
    const Eigen::Index nj = tau_m.size(), m = rows_total, n = nj + m;
    Eigen::MatrixXd h = Eigen::MatrixXd::Zero(n, n);
    h.topLeftCorner(nj, nj) = hessian;
    h.bottomRightCorner(m, m).diagonal().setConstant(cfg.slack_weight * hessian.diagonal().mean());
    Eigen::VectorXd gr = Eigen::VectorXd::Zero(n);
    gr.head(nj).noalias() = -(hessian * tau_m);
    Eigen::MatrixXd cr = Eigen::MatrixXd::Zero(m, n);
    cr.leftCols(nj) = c;
    // ConstraintQp._slack_sign: C tau - s <= u on the rows bounded above, C tau + s >= l below.
    for (Eigen::Index i = 0; i < kContactRows; ++i)
      cr(i, nj + i) = (i % kRowsPerContact) < kPyramidFaces ? -1.0 : 1.0;
    for (Eigen::Index i = kContactRows; i < m; ++i) cr(i, nj + i) = i < kContactRows + nj ? -1.0 : 1.0;
    Eigen::VectorXd box_low(n), box_up(n);
    box_low << box_lower, Eigen::VectorXd::Zero(m);
    box_up << box_upper, Eigen::VectorXd::Constant(m, kInf);
    if (!relaxed) {
      relaxed = std::make_unique<pq::dense::QP<double>>(n, 0, m, true);
      settle(*relaxed);
      relaxed->init(h, gr, proxsuite::nullopt, proxsuite::nullopt, cr, lower, upper, box_low, box_up);
    } else {
      relaxed->update(h, gr, proxsuite::nullopt, proxsuite::nullopt, cr, lower, upper, box_low, box_up);
    }
    relaxed->solve();
    const Eigen::VectorXd x = relaxed->results.x.head(nj);
    if (relaxed->results.info.status != pq::QPSolverOutput::PROXQP_SOLVED || !x.allFinite()) return false;
    tau = x;
    return true;
  }

  bool qp_initialized = false;
};

ConstraintQpSolver::ConstraintQpSolver(const ConstraintQpSettings& settings) : impl_(std::make_unique<Impl>()) {
  Impl& s = *impl_;
  s.cfg = settings;
  const double inner =
      settings.friction_coefficient * std::cos(M_PI / kPyramidFaces) * (1.0 - settings.cone_margin);
  for (int face = 0; face < kPyramidFaces; ++face) {
    const double angle = 2.0 * M_PI * face / kPyramidFaces;
    s.pyramid.row(face) << std::cos(angle), std::sin(angle), -inner;
  }
}

ConstraintQpSolver::~ConstraintQpSolver() = default;

ConstraintQpOutcome ConstraintQpSolver::solve(const Eigen::Ref<const RowMatrix>& mass,
                                              const Eigen::Ref<const Eigen::VectorXd>& nonlinear,
                                              const Eigen::Ref<const RowMatrix>& contact_jacobian,
                                              const Eigen::Ref<const Eigen::VectorXd>& contact_drift,
                                              const Eigen::Ref<const Eigen::VectorXd>& motion_torque,
                                              const Eigen::Ref<const Eigen::VectorXd>& torque_lower,
                                              const Eigen::Ref<const Eigen::VectorXd>& torque_upper,
                                              const Eigen::Ref<const Eigen::VectorXd>& joint_velocity,
                                              Eigen::Ref<Eigen::VectorXd> torque, Eigen::Ref<RowMatrix> forces) {
  Impl& s = *impl_;
  const Eigen::Index nv = mass.rows(), nj = nv - 6, rows3 = contact_jacobian.rows(), k = rows3 / 3;
  if (nv < 7 || mass.cols() != nv || nonlinear.size() != nv || contact_jacobian.cols() != nv || rows3 % 3 != 0 ||
      k > kMaxContacts || contact_drift.size() != rows3 || motion_torque.size() != nj || torque.size() != nj ||
      forces.rows() != k || forces.cols() != 3 || torque_lower.size() != nj || torque_upper.size() != nj ||
      joint_velocity.size() != nj)
    throw std::invalid_argument("constraint QP: M (nv x nv), h (nv), J_c (3k x nv), Jdot_c v (3k), tau_m (nv-6), "
                                "torque bounds and joint speeds (nv-6 each), torque (nv-6) and forces (k x 3) "
                                "expected, k <= 4");
  s.configure(static_cast<int>(nj));
  s.box_lower = torque_lower;
  s.box_upper = torque_upper;
  const ConstraintQpSettings& cfg = s.cfg;

  // contact_force_map: lambda = offset + force_map tau (see the Python module's docstring).
  s.minv = mass.partialPivLu().inverse();
  s.minv_jt.noalias() = s.minv * contact_jacobian.transpose();
  s.gram.noalias() = contact_jacobian * s.minv_jt;
  s.rhs.resize(rows3, 1 + nj);
  s.rhs.col(0).noalias() = s.minv_jt.transpose() * nonlinear;
  s.rhs.col(0) -= contact_drift;
  s.rhs.rightCols(nj) = s.minv_jt.transpose().rightCols(nj);
  if (k > 0) {
    s.solution = s.gram.partialPivLu().solve(s.rhs);
  } else {
    s.solution.resize(0, 1 + nj);
  }
  s.offset = s.solution.col(0);
  s.force_map = -s.solution.rightCols(nj);

  // constraint_rows: 8 pyramid rows and one normal-force row per stance contact, padded to 4 contacts.
  s.c.setZero(s.rows_total, nj);
  s.lower.setConstant(s.rows_total, -kInf);
  s.upper.setConstant(s.rows_total, kInf);
  for (Eigen::Index i = 0; i < k; ++i) {
    const auto matrix = s.force_map.middleRows(3 * i, 3);
    const Eigen::Vector3d off = s.offset.segment<3>(3 * i);
    s.c.middleRows(kRowsPerContact * i, kPyramidFaces).noalias() = s.pyramid * matrix;
    s.upper.segment(kRowsPerContact * i, kPyramidFaces) = -(s.pyramid * off);
    s.c.row(kRowsPerContact * i + kPyramidFaces) = matrix.row(2);
    s.lower[kRowsPerContact * i + kPyramidFaces] = cfg.min_normal_force_n - off[2];
  }
  if (s.predictive()) {
    // ConstraintQp.envelope_rows: -tau_p <= tau + k w(tau) <= tau_p at w(tau) = qd + dt (a + B tau), with
    // qdd = M^-1 (S tau + J_c^T lambda - h) and k = tau_p / w_max; the rows bounded above, then the same below.
    s.force.noalias() = contact_jacobian.transpose() * s.force_map;
    s.force.bottomRows(nj).diagonal().array() += 1.0;
    s.acc_matrix.noalias() = (s.minv * s.force).bottomRows(nj);
    Eigen::VectorXd generalized = -nonlinear;
    generalized.noalias() += contact_jacobian.transpose() * s.offset;
    s.acc_offset.noalias() = (s.minv * generalized).tail(nj);
    const double dt = cfg.envelope_lookahead_s, peak = cfg.envelope_peak_torque_nm;
    const double slope = peak / cfg.envelope_max_speed_radps;
    const Eigen::VectorXd speed_at_zero_torque = joint_velocity + dt * s.acc_offset;
    s.c.middleRows(kContactRows, nj) = (slope * dt) * s.acc_matrix;
    s.c.middleRows(kContactRows, nj).diagonal().array() += 1.0;
    s.c.middleRows(kContactRows + nj, nj) = s.c.middleRows(kContactRows, nj);
    s.upper.segment(kContactRows, nj) = (peak - slope * speed_at_zero_torque.array()).matrix();
    s.lower.segment(kContactRows + nj, nj) = (-peak - slope * speed_at_zero_torque.array()).matrix();
  }

  const bool finite_motion = motion_torque.allFinite();
  s.tau_m = finite_motion ? Eigen::VectorXd(motion_torque) : Eigen::VectorXd::Zero(nj);
  s.rows.noalias() = s.c * s.tau_m;
  const bool rows_ok = (s.rows.array() <= s.upper.array() + kMotionTolerance).all() &&
                       (s.rows.array() >= s.lower.array() - kMotionTolerance).all();
  ConstraintQpOutcome outcome{true, false, false, 0.0};
  Eigen::VectorXd tau;
  if (finite_motion && rows_ok && (s.tau_m.array() <= s.box_upper.array()).all() &&
      (s.tau_m.array() >= s.box_lower.array()).all()) {
    tau = s.tau_m;
  } else {
    // ConstraintQp.hessian
    if (cfg.acceleration_objective) {
      s.force.noalias() = contact_jacobian.transpose() * s.force_map;
      s.force.bottomRows(nj).diagonal().array() += 1.0;
      s.hessian.noalias() = s.force.transpose() * s.minv * s.force;
      s.hessian.diagonal().array() += cfg.torque_regularization;
    } else {
      s.hessian.setIdentity(nj, nj);
    }
    s.g.noalias() = -(s.hessian * s.tau_m);
    pq::dense::QP<double>& qp = *s.qp;
    if (!s.qp_initialized) {
      qp.init(s.hessian, s.g, proxsuite::nullopt, proxsuite::nullopt, s.c, s.lower, s.upper, s.box_lower,
              s.box_upper);
      s.qp_initialized = true;
    } else {
      qp.update(s.hessian, s.g, proxsuite::nullopt, proxsuite::nullopt, s.c, s.lower, s.upper, s.box_lower,
                s.box_upper);
    }
    qp.solve();
    tau = qp.results.x;
    const bool solved = qp.results.info.status == pq::QPSolverOutput::PROXQP_SOLVED && tau.allFinite();
    if (solved) tau = s.polish(tau);
    outcome.ok = solved && finite_motion;
    if (!solved) {
      outcome.relaxed = s.solve_relaxed(tau);
      if (!outcome.relaxed) tau = s.tau_m.cwiseMax(s.box_lower).cwiseMin(s.box_upper);
    }
    tau = tau.cwiseMax(s.box_lower).cwiseMin(s.box_upper);  // remove solver tolerance beyond the limit
    outcome.active = true;
  }
  torque = tau;
  // The planned stance forces and friction_ratio.
  double ratio = 0.0;
  for (Eigen::Index i = 0; i < k; ++i) {
    const Eigen::Vector3d f = s.offset.segment<3>(3 * i) + s.force_map.middleRows(3 * i, 3) * tau;
    forces.row(i) = f.transpose();
    if (f[2] <= 0.0) {
      ratio = std::numeric_limits<double>::infinity();
    } else if (std::isfinite(ratio)) {
      ratio = std::max(ratio, std::sqrt(f[0] * f[0] + f[1] * f[1]) / (cfg.friction_coefficient * f[2]));
    }
  }
  outcome.max_friction_ratio = ratio;
  return outcome;
}

}  // namespace anymal_native
