// The _native module: compiled twins of the controller's per-cycle numerics (see anymal_lqr.control.compiled).
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include "linearization.hpp"
#include "riccati.hpp"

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

  nb::class_<BaseLinearizer>(m, "BaseLinearizer")
      .def(nb::init<const std::vector<JointSpec>&, const std::vector<FootSpec>&>(), nb::arg("joints"),
           nb::arg("feet"))
      .def_prop_ro("nq", &BaseLinearizer::nq)
      .def_prop_ro("nv", &BaseLinearizer::nv)
      .def("linearize", &BaseLinearizer::linearize, nb::arg("q"), nb::arg("v"), nb::arg("tau0"), nb::arg("stance"),
           nb::arg("a").noconvert(), nb::arg("b").noconvert(),
           "Writes A (12x12) and B (12xnv) of Eq. (18) into the C-ordered float64 arrays a and b.")
      .def("forward_dynamics", &BaseLinearizer::forward_dynamics, nb::arg("q"), nb::arg("v"), nb::arg("tau"),
           nb::arg("stance"));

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
}
