// The _native module: compiled twins of the cycle's per-cycle numerics (see anymal_lqr.control.compiled).
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include "constraint_qp.hpp"
#include "contact_dynamics.hpp"
#include "footstep_mpc.hpp"
#include "footstep_plan.hpp"
#include "leg_acceleration.hpp"
#include "linearization.hpp"
#include "references.hpp"
#include "riccati.hpp"
#include "robot.hpp"
#include "state_estimator.hpp"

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

  nb::class_<EstimatorModel>(m, "EstimatorModel")
      .def(nb::init<>())
      .def_rw("dt", &EstimatorModel::dt)
      .def_rw("gravity", &EstimatorModel::gravity)
      .def_rw("foot_height", &EstimatorModel::foot_height)
      .def_rw("foot_position_variance", &EstimatorModel::foot_position_variance)
      .def_rw("velocity_variance", &EstimatorModel::velocity_variance)
      .def_rw("height_variance", &EstimatorModel::height_variance)
      .def_rw("gate_chi2", &EstimatorModel::gate_chi2);

  nb::class_<KalmanCycle>(m, "KalmanCycle")
      .def(nb::init<const Robot&, const EstimatorModel&>(), nb::arg("robot"), nb::arg("model"))
      .def("step", &KalmanCycle::step, nb::arg("quaternion_xyzw"), nb::arg("linear_acceleration_body"),
           nb::arg("angular_velocity_body"), nb::arg("q"), nb::arg("v"), nb::arg("candidates"),
           nb::arg("process_noise_diagonal"), nb::arg("x").noconvert(), nb::arg("p").noconvert(),
           "Predicts and updates x (18) and p (18x18, C-ordered float64) in place; returns the feet the gate trusted.");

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

  nb::class_<ConstraintQpSettings>(m, "ConstraintQpSettings")
      .def(nb::init<>())
      .def_rw("friction_coefficient", &ConstraintQpSettings::friction_coefficient)
      .def_rw("min_normal_force_n", &ConstraintQpSettings::min_normal_force_n)
      .def_rw("acceleration_objective", &ConstraintQpSettings::acceleration_objective)
      .def_rw("torque_regularization", &ConstraintQpSettings::torque_regularization)
      .def_rw("cone_margin", &ConstraintQpSettings::cone_margin)
      .def_rw("active_tolerance", &ConstraintQpSettings::active_tolerance)
      .def_rw("polish_agreement", &ConstraintQpSettings::polish_agreement)
      .def_rw("slack_weight", &ConstraintQpSettings::slack_weight)
      .def_rw("eps_abs", &ConstraintQpSettings::eps_abs)
      .def_rw("max_iter", &ConstraintQpSettings::max_iter)
      .def_rw("max_iter_in", &ConstraintQpSettings::max_iter_in)
      .def_rw("envelope_peak_torque_nm", &ConstraintQpSettings::envelope_peak_torque_nm)
      .def_rw("envelope_max_speed_radps", &ConstraintQpSettings::envelope_max_speed_radps)
      .def_rw("envelope_lookahead_s", &ConstraintQpSettings::envelope_lookahead_s);

  nb::class_<ConstraintQpSolver>(m, "ConstraintQpSolver")
      .def(nb::init<const ConstraintQpSettings&>(), nb::arg("settings"),
           "The constraint-space QP of Eq. (12) with its ProxQPs built once (warm-started across calls).")
      .def(
          "solve",
          // J_c and Jdot_c v by value: with no stance foot they have no rows, which a Ref does not take.
          [](ConstraintQpSolver& self, const Eigen::Ref<const RowMatrix>& mass,
             const Eigen::Ref<const Eigen::VectorXd>& nonlinear, const RowMatrix& contact_jacobian,
             const Eigen::VectorXd& contact_drift, const Eigen::Ref<const Eigen::VectorXd>& motion_torque,
             const Eigen::Ref<const Eigen::VectorXd>& torque_lower,
             const Eigen::Ref<const Eigen::VectorXd>& torque_upper,
             const Eigen::Ref<const Eigen::VectorXd>& joint_velocity, OutVector torque) {
            RowMatrix forces(contact_jacobian.rows() / 3, 3);
            const ConstraintQpOutcome r = self.solve(mass, nonlinear, contact_jacobian, contact_drift, motion_torque,
                                                     torque_lower, torque_upper, joint_velocity, torque, forces);
            return std::make_tuple(r.ok, r.active, r.relaxed, r.max_friction_ratio, std::move(forces));
          },
          nb::arg("mass_matrix"), nb::arg("nonlinear"), nb::arg("contact_jacobian"), nb::arg("contact_drift"),
          nb::arg("motion_torque"), nb::arg("torque_lower"), nb::arg("torque_upper"), nb::arg("joint_velocity"),
          nb::arg("torque").noconvert(),
          "-> (ok, active, relaxed, max_friction_ratio, forces (k, 3)); torque (nv-6) is written.");

  nb::class_<ReferenceSettings>(m, "ReferenceSettings")
      .def(nb::init<>())
      .def_rw("apex_height_m", &ReferenceSettings::apex_height_m)
      .def_rw("freeze_before_touchdown_s", &ReferenceSettings::freeze_before_touchdown_s)
      .def_rw("touchdown_depth_m", &ReferenceSettings::touchdown_depth_m)
      .def_rw("max_descent_s", &ReferenceSettings::max_descent_s)
      .def_rw("late_retarget_speed_mps", &ReferenceSettings::late_retarget_speed_mps)
      .def_rw("late_retarget_until_s", &ReferenceSettings::late_retarget_until_s)
      .def_rw("control_period_s", &ReferenceSettings::control_period_s)
      .def_rw("base_height_m", &ReferenceSettings::base_height_m)
      .def_rw("max_yaw_error_rad", &ReferenceSettings::max_yaw_error_rad)
      .def_rw("omega", &ReferenceSettings::omega)
      .def_rw("transition_a", &ReferenceSettings::transition_a)
      .def_rw("transition_b", &ReferenceSettings::transition_b);

  nb::class_<ReferenceCore>(m, "ReferenceCore")
      .def(nb::init<const Robot&, const ReferenceSettings&>(), nb::arg("robot"), nb::arg("settings"),
           "The trajectory generator's swing splines, yaw and base reference, with its state kept across calls.")
      .def(
          "update",
          [](ReferenceCore& self, const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& v,
             const std::vector<bool>& stance, double swing_elapsed_s, double swing_duration_s, double yaw_rate,
             double yaw_dt_s, In footholds, const Eigen::Vector2d& zmp_now, double ground_height_m, In foot_positions,
             OutVector base_state, OutVector base_acceleration, Out swing_position, Out swing_velocity,
             Out swing_acceleration) {
            ReferenceOut out{base_state, base_acceleration, swing_position, swing_velocity, swing_acceleration};
            return self.update(q, v, stance, swing_elapsed_s, swing_duration_s, yaw_rate, yaw_dt_s, footholds, zmp_now,
                               ground_height_m, foot_positions, out);
          },
          nb::arg("q"), nb::arg("v"), nb::arg("stance"), nb::arg("swing_elapsed_s"), nb::arg("swing_duration_s"),
          nb::arg("yaw_rate"), nb::arg("yaw_dt_s"), nb::arg("footholds"), nb::arg("zmp_now"),
          nb::arg("ground_height_m"), nb::arg("foot_positions"), nb::arg("base_state").noconvert(),
          nb::arg("base_acceleration").noconvert(), nb::arg("swing_position").noconvert(),
          nb::arg("swing_velocity").noconvert(), nb::arg("swing_acceleration").noconvert(),
          "-> the desired yaw; X_d (its Euler angles left zero), the feed-forward acceleration and the swing "
          "legs' rows of the swing references are written.");

  nb::class_<FootstepPlanSettings>(m, "FootstepPlanSettings")
      .def(nb::init<>())
      .def_rw("robust", &FootstepPlanSettings::robust)
      .def_rw("radius_m", &FootstepPlanSettings::radius_m)
      .def_rw("mpc_swing_duration_s", &FootstepPlanSettings::mpc_swing_duration_s)
      .def_rw("remaining_swing_tolerance_s", &FootstepPlanSettings::remaining_swing_tolerance_s)
      .def_rw("omega", &FootstepPlanSettings::omega)
      .def_rw("integral_gain_per_s", &FootstepPlanSettings::integral_gain_per_s)
      .def_rw("integral_error_window_mps", &FootstepPlanSettings::integral_error_window_mps)
      .def_rw("integral_limit_mps", &FootstepPlanSettings::integral_limit_mps)
      .def_rw("timing_enabled", &FootstepPlanSettings::timing_enabled)
      .def_rw("candidate_spacing_s", &FootstepPlanSettings::candidate_spacing_s)
      .def_rw("min_swing_s", &FootstepPlanSettings::min_swing_s)
      .def_rw("min_remaining_s", &FootstepPlanSettings::min_remaining_s)
      .def_rw("time_weight", &FootstepPlanSettings::time_weight)
      .def_rw("max_advance_rate", &FootstepPlanSettings::max_advance_rate)
      .def_rw("min_velocity_error_mps", &FootstepPlanSettings::min_velocity_error_mps);

  nb::class_<FootstepPlanResult>(m, "FootstepPlanResult")
      .def_ro("handled", &FootstepPlanResult::handled)
      .def_ro("ground_height_m", &FootstepPlanResult::ground_height_m)
      .def_ro("iterations", &FootstepPlanResult::iterations)
      .def_ro("status_ok", &FootstepPlanResult::status_ok)
      .def_ro("cost", &FootstepPlanResult::cost)
      .def_ro("solve_time_us", &FootstepPlanResult::solve_time_us)
      .def_ro("gait_clock_advance_s", &FootstepPlanResult::gait_clock_advance_s)
      .def_ro("integral_time_s", &FootstepPlanResult::integral_time_s)
      .def_ro("integral_step_index", &FootstepPlanResult::integral_step_index);

  nb::class_<FootstepPlanCore>(m, "FootstepPlanCore")
      .def(nb::init<const Robot&, const FootstepPlanSettings&>(), nb::arg("robot"), nb::arg("settings"),
           "The footstep plan around the MPC while walking: CoM state, p0, velocity integral, step timing, Eq. (10).")
      .def(
          "plan",
          [](FootstepPlanCore& self, FootstepMpcQp& mpc, const Eigen::Ref<const Eigen::VectorXd>& q,
             const Eigen::Ref<const Eigen::VectorXd>& v, In foot_positions, const std::vector<bool>& stance,
             double remaining_swing_s, double swing_elapsed_s, double phase_swing_duration_s, int support_sign,
             long step_index, bool transition, double command_vx, double command_vy, double command_yaw_rate,
             double plan_dt_s, double angle_rad, OutVector bias_mps, OutVector error_time_integral,
             double integral_time_s, long integral_step_index, Out footholds, Out zmp_plan_world,
             Out zmp_plan_heading, Out predicted, OutVector zmp_now_world) {
            FootstepPlanInput input{stance,     remaining_swing_s, swing_elapsed_s, phase_swing_duration_s,
                                    support_sign, step_index,      transition,      command_vx,
                                    command_vy, command_yaw_rate,  plan_dt_s,       angle_rad};
            VelocityIntegralRefs integral{bias_mps, error_time_integral};
            FootstepPlanOut out{footholds, zmp_plan_world, zmp_plan_heading, predicted, zmp_now_world};
            return self.plan(mpc, q, v, foot_positions, input, integral, integral_time_s, integral_step_index, out);
          },
          nb::arg("mpc"), nb::arg("q"), nb::arg("v"), nb::arg("foot_positions"), nb::arg("stance"),
          nb::arg("remaining_swing_s"), nb::arg("swing_elapsed_s"), nb::arg("phase_swing_duration_s"),
          nb::arg("support_sign"), nb::arg("step_index"), nb::arg("transition"), nb::arg("command_vx"),
          nb::arg("command_vy"), nb::arg("command_yaw_rate"), nb::arg("plan_dt_s"), nb::arg("angle_rad"),
          nb::arg("bias_mps").noconvert(), nb::arg("error_time_integral").noconvert(), nb::arg("integral_time_s"),
          nb::arg("integral_step_index"), nb::arg("footholds").noconvert(), nb::arg("zmp_plan_world").noconvert(),
          nb::arg("zmp_plan_heading").noconvert(), nb::arg("predicted").noconvert(),
          nb::arg("zmp_now_world").noconvert(),
          "-> FootstepPlanResult; the velocity integral's arrays and the footholds, plans and p0 are written. "
          "handled False: an input for the Python path (nothing written).");
}
