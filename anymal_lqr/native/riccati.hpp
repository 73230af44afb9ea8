// Newton-Kleinman iteration on the CARE (Eq. (22)): the compiled twin of
// anymal_lqr.control.lqr.newton_kleinman (the Python path is its oracle).
#pragma once

#include <Eigen/Core>

namespace anymal_native {

enum class NewtonKleinmanStatus : int {
  converged = 0,
  not_finite = 1,
  not_stabilising = 2,
  no_convergence = 3,
  lyapunov_failed = 4,
};

struct NewtonKleinmanResult {
  Eigen::MatrixXd gain;     ///< K (m x n)
  Eigen::MatrixXd riccati;  ///< S (n x n)
  int iterations = 0;       ///< Lyapunov solves
  NewtonKleinmanStatus status = NewtonKleinmanStatus::no_convergence;
  double last_step = 0.0;   ///< max |K_{i+1} - K_i| of the last step
};

/// S with A^T S + S A + Q = 0 (Bartels-Stewart on the real Schur form of A); false when the
/// Schur decomposition fails or the equation is singular.
bool solve_lyapunov(const Eigen::MatrixXd& a, const Eigen::MatrixXd& q, Eigen::MatrixXd& s);

NewtonKleinmanResult newton_kleinman(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b, const Eigen::MatrixXd& q,
                                     const Eigen::MatrixXd& r, const Eigen::MatrixXd& initial_gain, double tolerance,
                                     int max_iterations);

}  // namespace anymal_native
