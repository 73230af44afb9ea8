// The _native module: compiled twins of the cycle's per-cycle numerics (see anymal_lqr.control.compiled).
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include "contact_dynamics.hpp"
#include "footstep_mpc.hpp"
#include "leg_acceleration.hpp"
#include "linearization.hpp"
#include "riccati.hpp"
#include "robot.hpp"

namespace nb = nanobind;
using namespace anymal_native;

NB_MODULE(_native, m) {
  m.doc() = "Compiled twins of the controller's per-cycle numerics; the Python fast path is their oracle.";

  nb::class_<JointSpec>(m, "JointSpec")
      .def(nb::init<>())
      .def_rw("type", &JointSpec::type)
      .def_rw("parent", &JointSpec::parent)
      .def_rw("placement", &JointSpec::placement)
      .def_rw("mass", &JointSpec::mass)
      .def_rw("lever", &JointSpec::lever)
      .def_rw("inertia", &JointSpec::inertia);

  nb::class_<FootSpec>(m, "FootSpec")
      .def(nb::init<>())
      .def_rw("joint", &FootSpec::joint)
      .def_rw("placement", &FootSpec::placement);

  nb::class_<Robot>(m, "Robot")
      .def(nb::init<const std::vector<JointSpec>&, const std::vector<FootSpec>&>(), nb::arg("joints"),
           nb::arg("feet"), "A C++ copy of the Pinocchio model: its joints, inertias and foot contact points.")
      .def_prop_ro("nq", &Robot::nq)
      .def_prop_ro("nv", &Robot::nv)
      .def_prop_ro("num_feet", &Robot::num_feet);

  using Out = Eigen::Ref<RowMatrix>;
  using OutVector = Eigen::Ref<Eigen::VectorXd>;
  nb::class_<ContactDynamics>(m, "ContactDynamics")
      .def(nb::init<const Robot&, double>(), nb::arg("robot"), nb::arg("null_eigenvalue"))
      .def(
          "compute",
          [](ContactDynamics& self, const Eigen::Ref<const Eigen::VectorXd>& q,
             const Eigen::Ref<const Eigen::VectorXd>& v, const std::vector<bool>& stance, Out mass, OutVector nonlinear,
             Out contact_jacobian, OutVector contact_drift, Out projector, Out constraint_inertia,
             OutVector projector_dot_v, Out foot_jacobians, Out foot_drifts, Out foot_positions, Out torque_map) {
            ContactTermsOut out{mass,        nonlinear,       contact_jacobian, contact_drift,
                                projector,   constraint_inertia, projector_dot_v, foot_jacobians,
                                foot_drifts, foot_positions,  torque_map};
            self.compute(q, v, stance, out);
          },
          nb::arg("q"), nb::arg("v"), nb::arg("stance"), nb::arg("mass_matrix").noconvert(),
          nb::arg("nonlinear").noconvert(), nb::arg("contact_jacobian").noconvert(),
          nb::arg("contact_drift").noconvert(), nb::arg("projector").noconvert(),
          nb::arg("constraint_inertia").noconvert(), nb::arg("projector_dot_v").noconvert(),
          nb::arg("foot_jacobians").noconvert(), nb::arg("foot_drifts").noconvert(),
          nb::arg("foot_positions").noconvert(), nb::arg("torque_map").noconvert(),
          "Writes the terms of Eqs. (11)-(14) into C-ordered float64 arrays (foot_jacobians as (feet*3, nv)).")
      .def("foot_positions", &ContactDynamics::foot_positions, nb::arg("q"), nb::arg("out").noconvert(),
           "Writes the feet's world positions (feet x 3) at q (forward kinematics alone).");

  nb::class_<BaseLinearizer>(m, "BaseLinearizer")
      .def(nb::init<const Robot&>(), nb::arg("robot"))
      .def("linearize", &BaseLinearizer::linearize, nb::arg("q"), nb::arg("v"), nb::arg("tau0"), nb::arg("stance"),
           nb::arg("a").noconvert(), nb::arg("b").noconvert(),
           "Writes A (12x12) and B (12xnv) of Eq. (18) into the C-ordered float64 arrays a and b.")
      .def("forward_dynamics", &BaseLinearizer::forward_dynamics, nb::arg("q"), nb::arg("v"), nb::arg("tau"),
           nb::arg("stance"));

  using In = Eigen::Ref<const RowMatrix>;
  m.def(
      "desired_acceleration",
      [](const Eigen::Ref<const Eigen::VectorXd>& v, const Eigen::Ref<const Eigen::VectorXd>& base_acc_world,
         In rotation, In foot_jacobians, In foot_positions, In foot_drifts, const std::vector<bool>& swing,
         In swing_position, In swing_velocity, In swing_acceleration, double kp, double kd,
         const Eigen::Ref<const IndexMatrix>& leg_columns, double min_singular_value, OutVector qdd) {
        const FootTerms feet{foot_jacobians, foot_positions, foot_drifts};
        const SwingReferences refs{swing, swing_position, swing_velocity, swing_acceleration};
        return desired_acceleration(v, base_acc_world, rotation, feet, refs, kp, kd, leg_columns, min_singular_value,
                                    qdd);
      },
      nb::arg("v"), nb::arg("base_acc_world"), nb::arg("rotation"), nb::arg("foot_jacobians"),
      nb::arg("foot_positions"), nb::arg("foot_drifts"), nb::arg("swing"), nb::arg("swing_position"),
      nb::arg("swing_velocity"), nb::arg("swing_acceleration"), nb::arg("kp"), nb::arg("kd"),
      nb::arg("leg_columns"), nb::arg("min_singular_value"), nb::arg("qdd").noconvert(),
      "Writes qdd_d into qdd; returns the number of legs solved by damped least squares.");

  m.def(
      "newton_kleinman",
      [](const Eigen::MatrixXd& a, const Eigen::MatrixXd& b, const Eigen::MatrixXd& q, const Eigen::MatrixXd& r,
         const Eigen::MatrixXd& initial_gain, double tolerance, int max_iterations) {
        if (a.rows() != a.cols() || b.rows() != a.rows() || q.rows() != a.rows() || q.cols() != a.cols() ||
            r.rows() != b.cols() || r.cols() != b.cols() || initial_gain.rows() != b.cols() ||
            initial_gain.cols() != a.rows()) {
          throw nb::value_error("newton_kleinman: A (n x n), B (n x m), Q (n x n), R (m x m), K0 (m x n) expected");
        }
        NewtonKleinmanResult res;
        {
          nb::gil_scoped_release release;
          res = newton_kleinman(a, b, q, r, initial_gain, tolerance, max_iterations);
        }
        return std::make_tuple(std::move(res.gain), std::move(res.riccati), res.iterations,
                               static_cast<int>(res.status), res.last_step);
      },
      nb::arg("a"), nb::arg("b"), nb::arg("q"), nb::arg("r"), nb::arg("initial_gain"), nb::arg("tolerance"),
      nb::arg("max_iterations"),
      "(K, S, iterations, status, last_step); status 0 converged, 1 not finite, 2 not stabilising, "
      "3 no convergence, 4 Lyapunov solve failed.");

  m.def(
      "solve_lyapunov",
      [](const Eigen::MatrixXd& a, const Eigen::MatrixXd& q) {
        Eigen::MatrixXd s;
        if (!solve_lyapunov(a, q, s)) throw nb::value_error("Lyapunov solve failed");
        return s;
      },
      nb::arg("a"), nb::arg("q"), "S with A^T S + S A + Q = 0.");

  nb::class_<FootstepMpcSettings>(m, "FootstepMpcSettings")
      .def(nb::init<>())
      .def_rw("eps_abs", &FootstepMpcSettings::eps_abs)
      .def_rw("eps_rel", &FootstepMpcSettings::eps_rel)
      .def_rw("max_iter", &FootstepMpcSettings::max_iter)
      .def_rw("max_iter_in", &FootstepMpcSettings::max_iter_in);

  nb::class_<FootstepMpcQp>(m, "FootstepMpcQp")
      .def(nb::init<const Eigen::MatrixXd&, const Eigen::MatrixXd&, const Eigen::MatrixXd&, const Eigen::MatrixXd&,
                    const Eigen::MatrixXd&, const Eigen::MatrixXd&, const Eigen::VectorXd&, const Eigen::VectorXd&,
                    double, double, double, double, double, double, const FootstepMpcSettings&>(),
           nb::arg("hessian"), nb::arg("q_gt"), nb::arg("phi"), nb::arg("g_map"), nb::arg("d_mat"), nb::arg("h_inv"),
           nb::arg("ref_plus"), nb::arg("r_dt_ref_plus"), nb::arg("r_scaled"), nb::arg("omega"),
           nb::arg("kinematic_bound_m"), nb::arg("pacing_offset_m"), nb::arg("velocity_weight"),
           nb::arg("step_weight"), nb::arg("settings"),
           "The footstep MPC's two ProxQPs (Eqs. (5)-(9)), built once from the Python path's matrices.")
      .def_prop_ro("horizon", &FootstepMpcQp::horizon)
      .def(
          "solve",
          [](FootstepMpcQp& self, const Eigen::Vector2d& position, const Eigen::Vector2d& velocity,
             const Eigen::Vector2d& zmp, double remaining_swing_s, const Eigen::Vector2d& desired_velocity,
             double support_sign, Out plan, Out predicted) {
            const FootstepMpcResult r =
                self.solve(position, velocity, zmp, remaining_swing_s, desired_velocity, support_sign, plan, predicted);
            return std::make_tuple(r.iterations, r.status_ok, r.cost, r.solve_time_us);
          },
          nb::arg("position"), nb::arg("velocity"), nb::arg("zmp"), nb::arg("remaining_swing_s"),
          nb::arg("desired_velocity"), nb::arg("support_sign"), nb::arg("plan").noconvert(),
          nb::arg("predicted").noconvert(),
          "-> (iterations, status_ok, cost, solve_time_us); plan and predicted (N, 2) are written.");
}
