// The footstep MPC's per-cycle work (anymal_lqr.planning.footstep_mpc.FootstepMpc.solve), Eqs. (5)-(9):
// the touchdown state of Eq. (6), the QPs' linear terms and bounds, two warm-started ProxQP solves (proxsuite's
// C++ API, the solver the Python path calls), the fallback and the cost. The constant matrices are built in
// Python and passed in once.
#pragma once

#include <Eigen/Dense>
#include <memory>

namespace anymal_native {

struct FootstepMpcSettings {
  double eps_abs;
  double eps_rel;
  int max_iter;
  int max_iter_in;
};

struct FootstepMpcResult {
  int iterations;
  bool status_ok;
  double cost;
  double solve_time_us;
};

class FootstepMpcQp {
 public:
  // hessian (n x n, scaled), q_gt (n x n, scaled Q G'), phi (n x 2), g_map (n x n), d_mat (n x n, Eq. (7)),
  // h_inv (n x n), ref_plus (n, Eq. (9) steps for s = +1), r_dt_ref_plus (n), r_scaled.
  FootstepMpcQp(const Eigen::MatrixXd& hessian, const Eigen::MatrixXd& q_gt, const Eigen::MatrixXd& phi,
                const Eigen::MatrixXd& g_map, const Eigen::MatrixXd& d_mat, const Eigen::MatrixXd& h_inv,
                const Eigen::VectorXd& ref_plus, const Eigen::VectorXd& r_dt_ref_plus, double r_scaled,
                double omega, double kinematic_bound_m, double pacing_offset_m, double velocity_weight,
                double step_weight, const FootstepMpcSettings& settings);
  ~FootstepMpcQp();
  FootstepMpcQp(FootstepMpcQp&&) noexcept;
  FootstepMpcQp& operator=(FootstepMpcQp&&) noexcept;

  // Arguments as FootstepMpc.solve after its checks (t0 already clipped into [0, T_s]); plan and predicted
  // (n x 2, row-major) receive the ZMPs and the touchdown velocities.
  FootstepMpcResult solve(const Eigen::Vector2d& position, const Eigen::Vector2d& velocity,
                          const Eigen::Vector2d& zmp, double remaining_swing_s,
                          const Eigen::Vector2d& desired_velocity, double support_sign,
                          Eigen::Ref<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>> plan,
                          Eigen::Ref<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>> predicted);

  int horizon() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace anymal_native
