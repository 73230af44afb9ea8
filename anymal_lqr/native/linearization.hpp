// A, B of Eq. (18) from Pinocchio's analytic derivatives of the rigid-contact dynamics: the compiled
// twin of anymal_lqr.control.base_linearization.AnalyticBaseLinearizer (the Python path is its oracle).
#pragma once

#include <memory>
#include <vector>

#include "robot.hpp"

namespace anymal_native {

class BaseLinearizer {
 public:
  explicit BaseLinearizer(const Robot& robot);
  ~BaseLinearizer();
  BaseLinearizer(const BaseLinearizer&) = delete;
  BaseLinearizer& operator=(const BaseLinearizer&) = delete;

  /// Writes A (12x12) and B (12xnv) of Eq. (18) at (q, v, tau0); tau0's base part is ignored (S, Eq. (13)).
  void linearize(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& v,
                 const Eigen::Ref<const Eigen::VectorXd>& tau0, const std::vector<bool>& stance,
                 Eigen::Ref<RowMatrix> a, Eigen::Ref<RowMatrix> b);

  /// The rigid-contact forward dynamics qdd (Eq. (14)) of the rebuilt model: to check it against Python's.
  Eigen::VectorXd forward_dynamics(const Eigen::Ref<const Eigen::VectorXd>& q,
                                   const Eigen::Ref<const Eigen::VectorXd>& v,
                                   const Eigen::Ref<const Eigen::VectorXd>& tau, const std::vector<bool>& stance);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace anymal_native
