#include "footstep_mpc.hpp"

#include <chrono>
#include <cmath>
#include <proxsuite/proxqp/dense/dense.hpp>
#include <stdexcept>

namespace anymal_native {

namespace pq = proxsuite::proxqp;

struct FootstepMpcQp::Impl {
  int n;
  Eigen::MatrixXd q_gt, phi, g_map, h_inv;
  Eigen::VectorXd ref_plus, r_dt_ref_plus;
  double r_scaled, omega, bound, pacing, q_weight, r_weight;
  std::vector<pq::dense::QP<double>> qps;
  Eigen::VectorXd c[2], g[2], lower[2], upper[2], err;
};

FootstepMpcQp::FootstepMpcQp(const Eigen::MatrixXd& hessian, const Eigen::MatrixXd& q_gt, const Eigen::MatrixXd& phi,
                             const Eigen::MatrixXd& g_map, const Eigen::MatrixXd& d_mat, const Eigen::MatrixXd& h_inv,
                             const Eigen::VectorXd& ref_plus, const Eigen::VectorXd& r_dt_ref_plus, double r_scaled,
                             double omega, double kinematic_bound_m, double pacing_offset_m, double velocity_weight,
                             double step_weight, const FootstepMpcSettings& settings)
    : impl_(std::make_unique<Impl>()) {
  Impl& s = *impl_;
  s.n = static_cast<int>(hessian.rows());
  const int n = s.n;
  if (n < 1 || hessian.cols() != n || q_gt.rows() != n || q_gt.cols() != n || phi.rows() != n || phi.cols() != 2 ||
      g_map.rows() != n || g_map.cols() != n || d_mat.rows() != n || d_mat.cols() != n || h_inv.rows() != n ||
      h_inv.cols() != n || ref_plus.size() != n || r_dt_ref_plus.size() != n)
    throw std::invalid_argument("FootstepMpcQp: matrices of inconsistent horizon");
  s.q_gt = q_gt;
  s.phi = phi;
  s.g_map = g_map;
  s.h_inv = h_inv;
  s.ref_plus = ref_plus;
  s.r_dt_ref_plus = r_dt_ref_plus;
  s.r_scaled = r_scaled;
  s.omega = omega;
  s.bound = kinematic_bound_m;
  s.pacing = pacing_offset_m;
  s.q_weight = velocity_weight;
  s.r_weight = step_weight;
  s.err = Eigen::VectorXd(n);
  for (int axis = 0; axis < 2; ++axis) {
    s.c[axis] = Eigen::VectorXd(n);
    s.g[axis] = Eigen::VectorXd(n);
    s.lower[axis] = Eigen::VectorXd::Constant(n, -kinematic_bound_m);
    s.upper[axis] = Eigen::VectorXd::Constant(n, kinematic_bound_m);
    s.qps.emplace_back(n, 0, n);
    pq::dense::QP<double>& qp = s.qps.back();
    qp.settings.initial_guess = pq::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
    qp.settings.eps_abs = settings.eps_abs;
    qp.settings.eps_rel = settings.eps_rel;
    qp.settings.max_iter = settings.max_iter;
    qp.settings.max_iter_in = settings.max_iter_in;
    qp.settings.check_duality_gap = true;
    qp.settings.eps_duality_gap_abs = settings.eps_abs;
    qp.settings.eps_duality_gap_rel = settings.eps_rel;
    qp.settings.verbose = false;
    qp.init(hessian, Eigen::VectorXd::Zero(n), proxsuite::nullopt, proxsuite::nullopt, d_mat, s.lower[axis],
            s.upper[axis]);
    qp.solve();  // as the Python path: the first warm start then has a previous result
  }
}

FootstepMpcQp::~FootstepMpcQp() = default;
FootstepMpcQp::FootstepMpcQp(FootstepMpcQp&&) noexcept = default;
FootstepMpcQp& FootstepMpcQp::operator=(FootstepMpcQp&&) noexcept = default;

int FootstepMpcQp::horizon() const { return impl_->n; }

FootstepMpcResult FootstepMpcQp::solve(
    const Eigen::Vector2d& position, const Eigen::Vector2d& velocity, const Eigen::Vector2d& zmp,
    double remaining_swing_s, const Eigen::Vector2d& desired_velocity, double support_sign,
    Eigen::Ref<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>> plan,
    Eigen::Ref<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>> predicted) {
  Impl& s = *impl_;
  const int n = s.n;
  if (plan.rows() != n || plan.cols() != 2 || predicted.rows() != n || predicted.cols() != 2)
    throw std::invalid_argument("FootstepMpcQp.solve: plan and predicted must be (N, 2)");
  const double w = s.omega;
  const double ch = std::cosh(w * remaining_swing_s), sh = std::sinh(w * remaining_swing_s);
  Eigen::Vector2d x0;
  for (int axis = 0; axis < 2; ++axis) {
    const double p0 = zmp[axis];
    // Eq. (6): the state at the next touchdown (the same expressions, in the same order, as the Python path).
    x0[0] = ch * position[axis] + sh / w * velocity[axis] + (1.0 - ch) * p0;
    x0[1] = w * sh * position[axis] + ch * velocity[axis] - w * sh * p0;
    s.c[axis].noalias() = s.phi * x0;
    s.err = s.c[axis].array() - desired_velocity[axis];
    s.g[axis].noalias() = s.q_gt * s.err;
    s.g[axis][0] -= s.r_scaled * p0;
    if (axis == 1 && s.pacing > 0.0) s.g[axis] -= support_sign * s.r_dt_ref_plus;
    s.lower[axis][0] = p0 - s.bound;
    s.upper[axis][0] = p0 + s.bound;
  }
  const auto start = std::chrono::steady_clock::now();
  for (int axis = 0; axis < 2; ++axis) {
    s.qps[axis].update(proxsuite::nullopt, s.g[axis], proxsuite::nullopt, proxsuite::nullopt, proxsuite::nullopt,
                       s.lower[axis], s.upper[axis], false);
    s.qps[axis].solve();
  }
  const double solve_time_us =
      std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - start).count();

  FootstepMpcResult result{0, true, 0.0, solve_time_us};
  Eigen::VectorXd p(n), steps(n), velocity_error(n);
  for (int axis = 0; axis < 2; ++axis) {
    const pq::dense::QP<double>& qp = s.qps[axis];
    result.iterations += static_cast<int>(qp.results.info.iter);
    p = qp.results.x;
    if (qp.results.info.status != pq::QPSolverOutput::PROXQP_SOLVED || !std::isfinite(p.sum())) {
      result.status_ok = false;
      // The unconstrained optimum, each step then clipped to the bound d of Eq. (7).
      p = -(s.h_inv * s.g[axis]);
      double prev = zmp[axis];
      for (int i = 0; i < n; ++i) {
        const double value = std::isfinite(p[i]) ? p[i] : prev;
        p[i] = std::min(std::max(value, prev - s.bound), prev + s.bound);
        prev = p[i];
      }
    }
    plan.col(axis) = p;
    predicted.col(axis) = s.c[axis] + s.g_map * p;
    steps[0] = p[0] - zmp[axis];
    for (int i = 1; i < n; ++i) steps[i] = p[i] - p[i - 1];
    if (axis == 1 && s.pacing > 0.0) steps -= support_sign * s.ref_plus;
    velocity_error = predicted.col(axis).array() - desired_velocity[axis];
    result.cost += 0.5 * (s.q_weight * velocity_error.dot(velocity_error) + s.r_weight * steps.dot(steps));
  }
  return result;
}

}  // namespace anymal_native
