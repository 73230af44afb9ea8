#include "riccati.hpp"

#include <cmath>
#include <utility>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>

namespace anymal_native {

namespace {

/// The diagonal blocks (start, size 1 or 2) of a real quasi-triangular Schur factor.
std::vector<std::pair<Eigen::Index, Eigen::Index>> schur_blocks(const Eigen::MatrixXd& t) {
  std::vector<std::pair<Eigen::Index, Eigen::Index>> blocks;
  const Eigen::Index n = t.rows();
  for (Eigen::Index i = 0; i < n;) {
    const Eigen::Index size = (i + 1 < n && t(i + 1, i) != 0.0) ? 2 : 1;
    blocks.emplace_back(i, size);
    i += size;
  }
  return blocks;
}

}  // namespace

bool solve_lyapunov(const Eigen::MatrixXd& a, const Eigen::MatrixXd& q, Eigen::MatrixXd& s) {
  // Bartels-Stewart: A = Z T Z^T (real Schur, T upper quasi-triangular), so with Y = Z^T S Z the equation
  // is T^T Y + Y T = C := -Z^T Q Z, solved block by block (1x1 or 2x2 diagonal blocks of T), block column J
  // and block row I ascending: T_II^T Y_IJ + Y_IJ T_JJ = C_IJ - sum_{k<I} T_kI^T Y_kJ - sum_{k<J} Y_Ik T_kJ,
  // each a Sylvester equation of at most 4 unknowns (its Kronecker form solved by LU).
  Eigen::RealSchur<Eigen::MatrixXd> schur(a, true);
  if (schur.info() != Eigen::Success) return false;
  const Eigen::MatrixXd& t = schur.matrixT();
  const Eigen::MatrixXd& z = schur.matrixU();
  Eigen::MatrixXd y = -(z.transpose() * q * z);
  const auto blocks = schur_blocks(t);
  for (const auto& [j0, nj] : blocks) {
    for (const auto& [i0, ni] : blocks) {
      Eigen::Matrix<double, 2, 2> rhs = Eigen::Matrix<double, 2, 2>::Zero();
      for (Eigen::Index c = 0; c < nj; ++c) {
        for (Eigen::Index r = 0; r < ni; ++r) {
          const Eigen::Index i = i0 + r, j = j0 + c;
          double value = y(i, j);
          for (Eigen::Index k = 0; k < i0; ++k) value -= t(k, i) * y(k, j);
          for (Eigen::Index k = 0; k < j0; ++k) value -= y(i, k) * t(k, j);
          rhs(r, c) = value;
        }
      }
      // Kronecker form, column-major vec: (I_nj (x) T_II^T + T_JJ^T (x) I_ni) vec(Y_IJ) = vec(rhs).
      const Eigen::Index m = ni * nj;
      Eigen::Matrix4d kron = Eigen::Matrix4d::Zero();
      for (Eigen::Index c = 0; c < nj; ++c) {
        for (Eigen::Index r = 0; r < ni; ++r) {
          const Eigen::Index row = c * ni + r;
          for (Eigen::Index rr = 0; rr < ni; ++rr) kron(row, c * ni + rr) += t(i0 + rr, i0 + r);
          for (Eigen::Index cc = 0; cc < nj; ++cc) kron(row, cc * ni + r) += t(j0 + cc, j0 + c);
        }
      }
      Eigen::Vector4d b = Eigen::Vector4d::Zero();
      for (Eigen::Index c = 0; c < nj; ++c)
        for (Eigen::Index r = 0; r < ni; ++r) b(c * ni + r) = rhs(r, c);
      const Eigen::MatrixXd k_block = kron.topLeftCorner(m, m);
      Eigen::FullPivLU<Eigen::MatrixXd> lu(k_block);
      if (!lu.isInvertible()) return false;
      const Eigen::VectorXd x = lu.solve(b.head(m));
      for (Eigen::Index c = 0; c < nj; ++c)
        for (Eigen::Index r = 0; r < ni; ++r) y(i0 + r, j0 + c) = x(c * ni + r);
    }
  }
  s.noalias() = z * y * z.transpose();
  s = 0.5 * (s + s.transpose()).eval();
  return s.allFinite();
}

NewtonKleinmanResult newton_kleinman(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b, const Eigen::MatrixXd& q,
                                     const Eigen::MatrixXd& r, const Eigen::MatrixXd& initial_gain, double tolerance,
                                     int max_iterations) {
  NewtonKleinmanResult result;
  const Eigen::VectorXd diagonal = r.diagonal();
  const bool is_diagonal = (r.array() != 0.0).count() == (diagonal.array() != 0.0).count();
  Eigen::LDLT<Eigen::MatrixXd> r_factor;
  Eigen::MatrixXd r_inv_bt;
  if (is_diagonal) {
    r_inv_bt = diagonal.cwiseInverse().asDiagonal() * b.transpose();
  } else {
    r_factor.compute(r);
    r_inv_bt = r_factor.solve(b.transpose());
  }
  Eigen::MatrixXd gain = initial_gain;
  Eigen::MatrixXd s;
  for (int iteration = 1; iteration <= max_iterations; ++iteration) {
    const Eigen::MatrixXd r_gain = is_diagonal ? Eigen::MatrixXd(diagonal.asDiagonal() * gain) : Eigen::MatrixXd(r * gain);
    if (!solve_lyapunov(a - b * gain, q + gain.transpose() * r_gain, s)) {
      result.status = NewtonKleinmanStatus::lyapunov_failed;
      result.iterations = iteration;
      return result;
    }
    Eigen::MatrixXd new_gain = r_inv_bt * s;
    const double step = (new_gain - gain).cwiseAbs().maxCoeff();
    gain.swap(new_gain);
    result.iterations = iteration;
    result.last_step = step;
    if (!std::isfinite(step)) {
      result.status = NewtonKleinmanStatus::not_finite;
      return result;
    }
    if (step <= tolerance * gain.cwiseAbs().maxCoeff()) {
      // From a non-stabilising start Newton can converge to another CARE solution; the stabilising
      // one is the only positive-definite one (Q > 0).
      Eigen::LLT<Eigen::MatrixXd> cholesky(s);
      result.status = cholesky.info() == Eigen::Success ? NewtonKleinmanStatus::converged
                                                        : NewtonKleinmanStatus::not_stabilising;
      result.gain = gain;
      result.riccati = s;
      return result;
    }
  }
  result.status = NewtonKleinmanStatus::no_convergence;
  return result;
}

}  // namespace anymal_native
