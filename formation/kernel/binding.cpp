// formation._native: the compiled sample loop of formation's fast path (formation/native.py and
// formation/compiled.py are its Python side). Everything is in the headers beside this file; this
// is their one translation unit and their Python binding.
//
// It is compiled header-only against Pinocchio's and Eigen's headers (no link to libpinocchio, so
// the runtime Pinocchio version does not matter): Python builds the models from its pin.Model,
// owns every array, and formats the messages; the loop only loops. Why compiled: at five 2-DOF
// arms one batched Pinocchio call from Python costs more than the whole robot-step
// (benchmarks/bench_formation.py).

#include "kernel.hpp"
#include "frame_reference.hpp"
#include "log6.hpp"
#include "record_pool.hpp"
#include "task_reference.hpp"

#include <pybind11/eigen.h>
#include <pybind11/stl.h>

namespace py = pybind11;
using namespace formation;

namespace {

void bind_options(py::module_ &m) {
  py::class_<RobotsOptions>(m, "RobotsOptions", "The robots of a TeamOptions (formation/kernel/options.hpp)")
      .def(py::init<>())
      .def_readwrite("models", &RobotsOptions::models)
      .def_readwrite("base_rotation", &RobotsOptions::base_rotation)
      .def_readwrite("base_translation", &RobotsOptions::base_translation)
      .def_readwrite("continuous", &RobotsOptions::continuous)
      .def_readwrite("damping", &RobotsOptions::damping)
      .def_readwrite("inertia_damping", &RobotsOptions::inertia_damping)
      .def_readwrite("effort_limit", &RobotsOptions::effort_limit);
  py::class_<EdgesOptions>(m, "EdgesOptions", "The edges of a TeamOptions (formation/kernel/options.hpp)")
      .def(py::init<>())
      .def_readwrite("kinds", &EdgesOptions::kinds)
      .def_readwrite("i", &EdgesOptions::i)
      .def_readwrite("j", &EdgesOptions::j)
      .def_readwrite("rows", &EdgesOptions::rows)
      .def_readwrite("frame_i", &EdgesOptions::frame_i)
      .def_readwrite("frame_j", &EdgesOptions::frame_j)
      .def_readwrite("gains", &EdgesOptions::gains)
      .def_readwrite("parameters", &EdgesOptions::parameters)
      .def_readwrite("parameter_counts", &EdgesOptions::parameter_counts)
      .def_readwrite("wrap", &EdgesOptions::wrap);
  py::class_<LawOptions>(m, "LawOptions", "The law of a TeamOptions (formation/kernel/options.hpp)")
      .def(py::init<>())
      .def_readwrite("tracking", &LawOptions::tracking)
      .def_readwrite("delayed", &LawOptions::delayed)
      .def_readwrite("leader_stiffness", &LawOptions::leader_stiffness)
      .def_readwrite("lam", &LawOptions::lam)
      .def_readwrite("beta", &LawOptions::beta)
      .def_readwrite("epsilon", &LawOptions::epsilon)
      .def_readwrite("parent", &LawOptions::parent)
      .def_readwrite("parent_edge", &LawOptions::parent_edge)
      .def_readwrite("pinv_damping", &LawOptions::pinv_damping)
      .def_readwrite("posture_gain", &LawOptions::posture_gain)
      .def_readwrite("postures", &LawOptions::postures)
      .def_readwrite("singularity_threshold", &LawOptions::singularity_threshold)
      .def_readwrite("singularity_damping", &LawOptions::singularity_damping);
  py::class_<PlantOptions>(m, "PlantOptions", "The plant of a TeamOptions (formation/kernel/options.hpp)")
      .def(py::init<>())
      .def_readwrite("control_period", &PlantOptions::control_period)
      .def_readwrite("step", &PlantOptions::step)
      .def_readwrite("substeps", &PlantOptions::substeps)
      .def_readwrite("rk4", &PlantOptions::rk4)
      .def_readwrite("saturate", &PlantOptions::saturate)
      .def_readwrite("state_limit", &PlantOptions::state_limit)
      .def_readwrite("models", &PlantOptions::models)
      .def_readwrite("viscous", &PlantOptions::viscous)
      .def_readwrite("coulomb", &PlantOptions::coulomb)
      .def_readwrite("lanes", &PlantOptions::lanes);
  py::class_<WorldOptions>(m, "WorldOptions", "The network and sensors of a TeamOptions (formation/kernel/options.hpp)")
      .def(py::init<>())
      .def_readwrite("message_delay", &WorldOptions::message_delay)
      .def_readwrite("state_delay", &WorldOptions::state_delay)
      .def_readwrite("networked", &WorldOptions::networked)
      .def_readwrite("sensing", &WorldOptions::sensing)
      .def_readwrite("q_resolution", &WorldOptions::q_resolution);
  py::class_<TeamOptions>(m, "TeamOptions", "What is fixed for a run: Kernel(options) (formation/kernel/options.hpp)")
      .def(py::init<>())
      .def_readwrite("robots", &TeamOptions::robots)
      .def_readwrite("edges", &TeamOptions::edges)
      .def_readwrite("law", &TeamOptions::law)
      .def_readwrite("plant", &TeamOptions::plant)
      .def_readwrite("world", &TeamOptions::world);
  py::class_<RunOptions>(m, "RunOptions", "One run's arrays: Kernel.start(options) (formation/kernel/options.hpp)")
      .def(py::init<>())
      .def_readwrite("X", &RunOptions::X)
      .def_readwrite("U", &RunOptions::U)
      .def_readwrite("R", &RunOptions::R)
      .def_readwrite("ref_p", &RunOptions::ref_p)
      .def_readwrite("ref_v", &RunOptions::ref_v)
      .def_readwrite("ref_a", &RunOptions::ref_a)
      .def_readwrite("rows", &RunOptions::rows)
      .def_readwrite("rec_k", &RunOptions::rec_k)
      .def_readwrite("rec_X", &RunOptions::rec_X)
      .def_readwrite("rec_U", &RunOptions::rec_U)
      .def_readwrite("rec_R", &RunOptions::rec_R)
      .def_readwrite("rec_V", &RunOptions::rec_V)
      .def_readwrite("rec_Y", &RunOptions::rec_Y)
      .def_readwrite("record_every", &RunOptions::record_every)
      .def_readwrite("message_lost", &RunOptions::message_lost)
      .def_readwrite("state_lost", &RunOptions::state_lost)
      .def_readwrite("noise_q", &RunOptions::noise_q)
      .def_readwrite("noise_v", &RunOptions::noise_v)
      .def_readwrite("final_window", &RunOptions::final_window)
      .def_readwrite("control_period", &RunOptions::control_period)
      .def_readwrite("threads", &RunOptions::threads)
      .def_readwrite("pin_threads", &RunOptions::pin_threads);
}

// The continuous joints' velocity rows `wrap` (their differences wrapped), each checked in 0 .. n − 1.
std::vector<int> velocity_rows(const IndexArray &wrap, int n) {
  std::vector<int> rows;
  for (py::ssize_t i = 0; i < wrap.size(); i++) {
    const auto c = wrap.data()[i];
    if (c < 0 || c >= n) throw std::invalid_argument("wrap: velocity rows in 0 .. nv - 1");
    rows.push_back(static_cast<int>(c));
  }
  return rows;
}

// K, the rows of two (K, nq) tables of configurations of `d`.
py::ssize_t rows_of(const Dynamics &d, const Array &a, const Array &b) {
  if (a.ndim() != 2 || b.ndim() != 2 || a.shape(1) != d.nq() || b.shape(1) != d.nq() || a.shape(0) != b.shape(0))
    throw std::invalid_argument("expected two tables of configurations of one shape (K, nq = " + std::to_string(d.nq()) + ")");
  return a.shape(0);
}

void bind_dynamics(py::module_ &m) {
  py::class_<Dynamics, std::shared_ptr<Dynamics>>(m, "Dynamics")
      .def(py::init<const std::vector<int> &, const std::vector<int> &, const Array &, const Array &, const Array &,
                    const Array &, const Array &, const Array &, const Array &, const Array &>(),
           py::kw_only(), py::arg("kinds"), py::arg("parents"), py::arg("placements"), py::arg("axes"),
           py::arg("masses"), py::arg("levers"), py::arg("rotational_inertias"), py::arg("armature"),
           py::arg("gravity"), py::arg("signs"))
      .def_property_readonly("nv", &Dynamics::nv)
      .def_property_readonly("nq", &Dynamics::nq)
      .def_property_readonly("root_nv", &Dynamics::root_nv)  // 3 (planar), 6 (free flyer) or 0 (fixed base)
      // the loop's Lie-group operations on this model (configuration.hpp), for the tests
      .def("integrate", [](const Dynamics &d, const Vec &q, const Vec &v) {
             d.check_q(q);
             d.check({&v});
             Vec out(d.nq());
             configuration::integrate(d, q, v, out);
             return out;
           }, py::arg("q"), py::arg("v"))
      .def("difference", [](const Dynamics &d, const Vec &q0, const Vec &q1) {
             d.check_q(q0);
             d.check_q(q1);
             Vec out(d.nv());
             configuration::difference(d, q0, q1, {}, out);
             return out;
           }, py::arg("q0"), py::arg("q1"))
      .def("difference_jacobian", [](const Dynamics &d, const Vec &q0, const Vec &q1) {
             d.check_q(q0);
             d.check_q(q1);
             Mat out(d.nv(), d.nv());
             configuration::difference_jacobian(d, q0, q1, out);
             return out;
           }, py::arg("q0"), py::arg("q1"))
      // (each call from Python in a Data of its own: the loop's threads have theirs)
      .def("rnea", [](const Dynamics &d, const Vec &q, const Vec &v, const Vec &a) {
             d.check_q(q);
             d.check({&v, &a});
             DynamicsData data = d.make_data();
             return Vec(d.rnea(data, q, v, a));
           }, py::arg("q"), py::arg("v"), py::arg("a"))
      .def("aba", [](const Dynamics &d, const Vec &q, const Vec &v, const Vec &tau) {
             d.check_q(q);
             d.check({&v, &tau});
             DynamicsData data = d.make_data();
             return Vec(d.aba(data, q, v, tau));
           }, py::arg("q"), py::arg("v"), py::arg("tau"))
      .def("mass_matrix", [](const Dynamics &d, const Vec &q) {
             d.check_q(q);
             DynamicsData data = d.make_data();
             return d.mass_matrix(data, q);
           }, py::arg("q"))
      // H(q_k) of K configurations (K, nq) in one call, (K, nv, nv): the margins along a run
      // (formation/run_margins.py) evaluate a thousand of them, where a call from Python costs more than one CRBA
      .def("mass_matrices", [](const Dynamics &d, const Array &configurations) {
             if (configurations.ndim() != 2 || configurations.shape(1) != d.nq())
               throw std::invalid_argument("expected configurations of shape (K, nq = " + std::to_string(d.nq()) + ")");
             const py::ssize_t count = configurations.shape(0), n = d.nv();
             py::array_t<double> out({count, n, n});
             const double *q = configurations.data();
             double *H = out.mutable_data();
             DynamicsData data = d.make_data();
             for (py::ssize_t k = 0; k < count; ++k)  // (H symmetric: its column-major copy is its row-major one)
               Eigen::Map<Mat>(H + k * n * n, n, n) = d.mass_matrix(data, Eigen::Map<const Vec>(q + k * d.nq(), d.nq()));
             return out;
           }, py::arg("configurations"))
      // Frame `frame`'s position p (K, 3) and rotation R (K, 3, 3) in the base frame, and its LOCAL_WORLD_ALIGNED
      // Jacobian (K, 6, nv), at K configurations (an edge's Jacobians at a run's samples: formation/run_margins.py)
      .def("frames_aligned", [](const Dynamics &d, const Array &configurations, int frame) {
             if (configurations.ndim() != 2 || configurations.shape(1) != d.nq())
               throw std::invalid_argument("expected configurations of shape (K, nq = " + std::to_string(d.nq()) + ")");
             if (frame < 0 || frame >= d.model().nframes) throw std::invalid_argument("frames_aligned: no such frame");
             if (d.library() != nullptr) throw std::invalid_argument("frames_aligned: a model without generated code");
             const py::ssize_t count = configurations.shape(0), nq = d.nq(), n = d.nv();
             py::array_t<double> p({count, py::ssize_t(3)}), R({count, py::ssize_t(3), py::ssize_t(3)}),
                 J({count, py::ssize_t(6), n});
             DynamicsData data = d.make_data();
             const Vec zero = Vec::Zero(n);
             Mat J6(6, n), dJ6(6, n);
             Eigen::Matrix3d rotation;
             Eigen::Vector3d position;
             for (py::ssize_t k = 0; k < count; ++k) {
               d.kinematics(data, Eigen::Map<const Vec>(configurations.data() + k * nq, nq), zero);
               d.frame_aligned(data, frame, rotation, position, J6, dJ6);
               Eigen::Map<Eigen::Vector3d>(p.mutable_data() + 3 * k) = position;
               Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R.mutable_data() + 9 * k) = rotation;
               Eigen::Map<RowMat>(J.mutable_data() + 6 * n * k, 6, n) = J6;
             }
             return py::make_tuple(p, R, J);
           }, py::arg("configurations"), py::arg("frame"))
      // q_to ⊖ q_from and the transport of w from q_from to q_to, row by row of K configurations (the leader's
      // errors on its group along a whole run: formation.simulation.leader_errors_on_group)
      .def("differences", [](const Dynamics &d, const Array &q_from, const Array &q_to, const IndexArray &wrap) {
             const py::ssize_t count = rows_of(d, q_from, q_to), nq = d.nq(), n = d.nv();
             const std::vector<int> rows = velocity_rows(wrap, static_cast<int>(n));
             py::array_t<double> out({count, n});
             for (py::ssize_t k = 0; k < count; ++k)
               configuration::difference(d, Eigen::Map<const Vec>(q_from.data() + k * nq, nq),
                                         Eigen::Map<const Vec>(q_to.data() + k * nq, nq), rows,
                                         Eigen::Map<Vec>(out.mutable_data() + k * n, n));
             return out;
           }, py::arg("q_from"), py::arg("q_to"), py::arg("wrap"))
      .def("transports", [](const Dynamics &d, const Array &q_from, const Array &q_to, const Array &w) {
             const py::ssize_t count = rows_of(d, q_from, q_to), nq = d.nq(), n = d.nv();
             if (w.ndim() != 2 || w.shape(0) != count || w.shape(1) != n)
               throw std::invalid_argument("expected velocities of shape (K, nv = " + std::to_string(n) + ")");
             py::array_t<double> out({count, n});
             if (d.root() < 0) {  // (no root: the identity)
               std::copy(w.data(), w.data() + count * n, out.mutable_data());
               return out;
             }
             for (py::ssize_t k = 0; k < count; ++k)
               configuration::transport(d, q_from.data() + k * nq, q_to.data() + k * nq,
                                        Eigen::Map<const Vec>(w.data() + k * n, n), Eigen::Map<Vec>(out.mutable_data() + k * n, n));
             return out;
           }, py::arg("q_from"), py::arg("q_to"), py::arg("w"))
      .def("add_frame", &Dynamics::add_frame, py::arg("parent_joint"), py::arg("placement"))
      .def("use_generated", &Dynamics::use_generated, py::arg("path"))
      .def_property_readonly("generated", &Dynamics::generated)
      .def(
          "frame_terms",
          [](const Dynamics &d, const Vec &q, const Vec &v, int frame) {
            Eigen::Vector3d p;
            Mat J(3, d.nv()), Jdot(3, d.nv());
            d.check_q(q);
            d.check({&v});
            DynamicsData data = d.make_data();
            d.kinematics(data, q, v);
            d.frame(data, frame, p, J, Jdot);
            return py::make_tuple(Vec(p), J, Jdot);
          },
          py::arg("q"), py::arg("v"), py::arg("frame"),
          "(p, ∂p/∂q, d/dt ∂p/∂q) of a frame added by add_frame, in the base frame")
      .def(
          "frame_pose_terms",
          [](const Dynamics &d, const Vec &q, const Vec &v, int frame) {
            Eigen::Matrix3d R;
            Eigen::Vector3d p;
            Mat J(6, d.nv()), Jdot(6, d.nv());
            d.check_q(q);
            d.check({&v});
            DynamicsData data = d.make_data();
            d.kinematics(data, q, v);
            d.frame_pose(data, frame, R, p, J, Jdot);
            return py::make_tuple(Eigen::Matrix3d(R), Vec(p), J, Jdot);
          },
          py::arg("q"), py::arg("v"), py::arg("frame"),
          "(R, p, J^L, J̇^L) of a frame added by add_frame: placement in the base frame, LOCAL Jacobian and its rate");
}

// The leader's task-space resolution (task_reference.hpp) on `dynamics`' generated frame `frame`.
py::tuple resolve_task_reference(const Dynamics &dynamics, int frame, const Array &rotation, const Array &translation,
                                 const Array &q_start, const IndexArray &continuous, double step, const Array &path0,
                                 const Array &path_mid, const Array &path_end, double ik_gain, double posture_gain,
                                 double pinv_damping) {
  const Generated *library = dynamics.library();
  if (library == nullptr) throw std::invalid_argument("resolve_task_reference: the model has no generated code");
  const int n = dynamics.nv();
  if (n < 1 || n > task_reference::kMaxJoints)
    throw std::invalid_argument("the task-space resolution takes 1 to 16 joints, not " + std::to_string(n));
  const int fk = dynamics.generated_frame(frame);
  if (fk < 0 || fk >= library->nframes) throw std::invalid_argument("resolve_task_reference: no such generated frame");
  if (path0.ndim() != 2 || path0.shape(1) != 9) throw std::invalid_argument("path0: (count, 9)");
  const py::ssize_t count = path0.shape(0);
  if (count < 1) throw std::invalid_argument("path0: at least one row");
  const task_reference::Problem problem{library->frame, fk, n,
                                        data_of(rotation, 9, "rotation (3, 3)"), data_of(translation, 3, "translation (3,)"),
                                        ik_gain, posture_gain, pinv_damping,
                                        data_of(q_start, n, "q_start (n,)"), indices_of(continuous, n, "continuous (n,)")};
  const double *mid = data_of(path_mid, size_product(count, 6, "path_mid"), "path_mid (count, 6)");
  const double *end = data_of(path_end, size_product(count, 6, "path_end"), "path_end (count, 6)");
  size_product(count, n, "the resolved grid");
  py::array_t<double> q({count, static_cast<py::ssize_t>(n)}), v({count, static_cast<py::ssize_t>(n)}),
      a({count, static_cast<py::ssize_t>(n)});
  {
    py::gil_scoped_release release;
    task_reference::resolve(problem, static_cast<long>(count), step, path0.data(), mid, end, q.mutable_data(),
                            v.mutable_data(), a.mutable_data());
  }
  return py::make_tuple(q, v, a);
}

// The leader's frame-path resolution on its manifold (frame_reference.hpp) on `dynamics`' frame `frame`.
frame_reference::Problem frame_problem(const Dynamics &dynamics, int frame, const Array &rotation,
                                       const Array &translation, const Array &q_start, const IndexArray &joints,
                                       const IndexArray &wrap, const IndexArray &rows, bool oriented, double ik_gain,
                                       double posture_gain, double pinv_damping) {
  if (dynamics.library() != nullptr)
    throw std::invalid_argument("resolve_frame_reference: a model without generated code (Pinocchio's kinematics)");
  const int n = dynamics.nv(), nq = dynamics.nq();
  if (frame < 0 || frame >= dynamics.model().nframes) throw std::invalid_argument("resolve_frame_reference: no such frame");
  frame_reference::Problem problem;
  problem.robot = &dynamics;
  problem.frame = frame;
  problem.R_base = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(data_of(rotation, 9, "rotation (3, 3)"));
  problem.t_base = Eigen::Map<const Eigen::Vector3d>(data_of(translation, 3, "translation (3,)"));
  problem.oriented = oriented;
  problem.k = ik_gain;
  problem.k_n = posture_gain;
  problem.mu = pinv_damping;
  problem.q_start = Eigen::Map<const Vec>(data_of(q_start, nq, "q_start (nq,)"), nq);
  const std::int64_t *mask = indices_of(joints, n, "joints (nv,)");
  problem.joints.resize(n);
  for (int i = 0; i < n; i++) problem.joints[i] = mask[i] ? -posture_gain : 0.0;
  problem.wrap = velocity_rows(wrap, n);
  for (py::ssize_t i = 0; i < rows.size(); i++) {
    const auto a = rows.data()[i];
    if (a < 0 || a > 2) throw std::invalid_argument("rows: world axes in 0 .. 2");
    problem.rows.push_back(static_cast<int>(a));
  }
  if (problem.rows.empty() && !oriented) throw std::invalid_argument("rows: at least one axis, or the orientation");
  return problem;
}

// The path's tables of `count` rows: (p, ṗ[, p̈]) of `width` and, oriented, (R, ω[, ω̇]) of `rot_width`.
const double *path_table(const Array &table, py::ssize_t count, int width, const char *name) {
  return data_of(table, size_product(count, width, name), name);
}

py::tuple resolve_frame_reference(const Dynamics &dynamics, int frame, const Array &rotation, const Array &translation,
                                  const Array &q_start, const IndexArray &joints, const IndexArray &wrap,
                                  const IndexArray &rows, bool oriented, double step, const Array &path0,
                                  const Array &path_mid, const Array &path_end, const Array &rot0, const Array &rot_mid,
                                  const Array &rot_end, double ik_gain, double posture_gain, double pinv_damping) {
  const auto problem = frame_problem(dynamics, frame, rotation, translation, q_start, joints, wrap, rows, oriented,
                                     ik_gain, posture_gain, pinv_damping);
  if (path0.ndim() != 2 || path0.shape(1) != 9) throw std::invalid_argument("path0: (count, 9)");
  const py::ssize_t count = path0.shape(0);
  if (count < 1) throw std::invalid_argument("path0: at least one row");
  const double *mid = path_table(path_mid, count, 6, "path_mid (count, 6)");
  const double *end = path_table(path_end, count, 6, "path_end (count, 6)");
  const double *r0 = oriented ? path_table(rot0, count, 15, "rot0 (count, 15)") : nullptr;
  const double *rm = oriented ? path_table(rot_mid, count, 12, "rot_mid (count, 12)") : nullptr;
  const double *re = oriented ? path_table(rot_end, count, 12, "rot_end (count, 12)") : nullptr;
  const py::ssize_t nq = dynamics.nq(), n = dynamics.nv();
  size_product(count, nq, "the resolved grid");
  py::array_t<double> q({count, nq}), v({count, n}), a({count, n});
  {
    py::gil_scoped_release release;
    frame_reference::resolve(problem, static_cast<long>(count), step, path0.data(), mid, end, r0, rm, re,
                             q.mutable_data(), v.mutable_data(), a.mutable_data());
  }
  return py::make_tuple(q, v, a);
}

py::tuple frame_reference_between(const Dynamics &dynamics, int frame, const Array &rotation, const Array &translation,
                                  const Array &q_start, const IndexArray &joints, const IndexArray &wrap,
                                  const IndexArray &rows, bool oriented, const Array &q_grid, const Array &v_grid,
                                  const Array &h, const Array &path_mid, const Array &path_end, const Array &path_t,
                                  const Array &rot_mid, const Array &rot_end, const Array &rot_t, double ik_gain,
                                  double posture_gain, double pinv_damping) {
  const auto problem = frame_problem(dynamics, frame, rotation, translation, q_start, joints, wrap, rows, oriented,
                                     ik_gain, posture_gain, pinv_damping);
  const py::ssize_t count = h.size(), nq = dynamics.nq(), n = dynamics.nv();
  const double *qg = path_table(q_grid, count, static_cast<int>(nq), "q_grid (count, nq)");
  const double *vg = path_table(v_grid, count, static_cast<int>(n), "v_grid (count, nv)");
  const double *mid = path_table(path_mid, count, 6, "path_mid (count, 6)");
  const double *end = path_table(path_end, count, 6, "path_end (count, 6)");
  const double *at = path_table(path_t, count, 9, "path_t (count, 9)");
  const double *rm = oriented ? path_table(rot_mid, count, 12, "rot_mid (count, 12)") : nullptr;
  const double *re = oriented ? path_table(rot_end, count, 12, "rot_end (count, 12)") : nullptr;
  const double *rt = oriented ? path_table(rot_t, count, 15, "rot_t (count, 15)") : nullptr;
  py::array_t<double> q({count, nq}), v({count, n}), a({count, n});
  {
    py::gil_scoped_release release;
    frame_reference::between(problem, static_cast<long>(count), qg, vg, h.data(), mid, end, at, rm, re, rt,
                             q.mutable_data(), v.mutable_data(), a.mutable_data());
  }
  return py::make_tuple(q, v, a);
}

}  // namespace

PYBIND11_MODULE(_native, m) {
  m.doc() = "formation's compiled sample loop (formation/kernel/; its Python side: formation/native.py, formation/compiled.py)";
  m.attr("PINOCCHIO_VERSION") = PINOCCHIO_VERSION;
  m.attr("POLARISATION") = py::make_tuple(polarisation::c1, polarisation::alpha(), polarisation::c2, polarisation::gamma);
  // the generated lane code needs AVX2 (formation/codegen/lanes.py; each library checks it too)
  m.def("cpu_lanes", [] { return __builtin_cpu_supports("avx2") ? 4 : 0; });
#ifdef _OPENMP
  m.attr("OPENMP") = true;
#else
  m.attr("OPENMP") = false;
#endif
  // sizes the loop cannot hold (common.hpp): formation.compiled raises SimulationSizeError for it
  py::register_exception<SizeError>(m, "SizeError", PyExc_ValueError);
  bind_dynamics(m);
  bind_options(m);
  m.def(
      "jlog6_terms",
      [](const Array &placement, const Array &twist) {
        const pin::SE3 E = placement_of(data_of(placement, 16, "placement (4, 4)"));
        const Vector6 xi = CMapV(data_of(twist, 6, "twist (6,)"), 6);
        const Log6Blocks blocks(E);
        Matrix6 jlog, rate;
        blocks.jlog6(jlog);
        blocks.rate(E, xi, rate);
        return py::make_tuple(Mat(jlog), Mat(rate));
      },
      py::arg("placement"), py::arg("twist"),
      "(Jlog6(E), d/dt Jlog6(E) along the body twist ξ) as the kernel computes them (formation.log6)");
  py::class_<Kernel>(m, "Kernel")
      .def(py::init<const TeamOptions &>(), py::arg("options"))
      .def("start", &Kernel::start, py::arg("options"))
      .def("run", &Kernel::run, py::arg("k_begin"), py::arg("k_end"), py::arg("integrate_first"))
      .def("hold_reference", &Kernel::hold_reference, py::arg("ref_p"), py::arg("ref_v"), py::arg("ref_a"),
           py::arg("first"), "the reference's rows for samples first .. first + K - 1 from now on")
      .def("clear_records", &Kernel::clear_records, "the next kept sample is written to row 0 again")
      .def("sibling", &Kernel::sibling, "a kernel of the same team (its model shared) for another run")
      .def("errors", &Kernel::errors, "a reduced run's errors so far (RunOptions.final_window)")
      .def("take_singularities", &Kernel::take_singularities)
      .def("state_faults", &Kernel::state_faults,
           "per robot: 0 fine, 1 a non-finite state, 2 beyond the state limit (the loop's check)")
      .def("torque_faults", &Kernel::torque_faults, "per robot: 1 where its held torques are not finite")
      .def("plant_lane_plan", &Kernel::plant_lane_plan)
      .def_property_readonly("threads", &Kernel::threads)
      .def_property_readonly("count", &Kernel::count);
  m.def("run_side_by_side", &run_side_by_side, py::arg("kernels"), py::arg("k_begin"), py::arg("k_end"),
        py::arg("integrate_first"), "samples k_begin .. k_end - 1 of each run (kernels of one team), in one call");
  m.def("resolve_task_reference", &resolve_task_reference, py::kw_only(), py::arg("dynamics"), py::arg("frame"),
        py::arg("rotation"), py::arg("translation"), py::arg("q_start"), py::arg("continuous"), py::arg("step"),
        py::arg("path0"), py::arg("path_mid"), py::arg("path_end"), py::arg("ik_gain"), py::arg("posture_gain"),
        py::arg("pinv_damping"),
        "(q, q̇, q̈) of the leader's task-space resolution on the grid (formation.task_reference)");
  m.def("resolve_frame_reference", &resolve_frame_reference, py::kw_only(), py::arg("dynamics"), py::arg("frame"),
        py::arg("rotation"), py::arg("translation"), py::arg("q_start"), py::arg("joints"), py::arg("wrap"),
        py::arg("rows"), py::arg("oriented"), py::arg("step"), py::arg("path0"), py::arg("path_mid"),
        py::arg("path_end"), py::arg("rot0"), py::arg("rot_mid"), py::arg("rot_end"), py::arg("ik_gain"),
        py::arg("posture_gain"), py::arg("pinv_damping"),
        "(q, q̇, q̈) of the leader's frame-path resolution on its manifold, on the grid (formation.frame_reference)");
  m.def("frame_reference_between", &frame_reference_between, py::kw_only(), py::arg("dynamics"), py::arg("frame"),
        py::arg("rotation"), py::arg("translation"), py::arg("q_start"), py::arg("joints"), py::arg("wrap"),
        py::arg("rows"), py::arg("oriented"), py::arg("q_grid"), py::arg("v_grid"), py::arg("h"), py::arg("path_mid"),
        py::arg("path_end"), py::arg("path_t"), py::arg("rot_mid"), py::arg("rot_end"), py::arg("rot_t"),
        py::arg("ik_gain"), py::arg("posture_gain"), py::arg("pinv_damping"),
        "(q, q̇, q̈) of the leader's frame-path reference at times between its grid points (formation.frame_reference)");
  // the recording's memory, kept between runs (record_pool.hpp; formation/native.py: record_arrays)
  py::class_<record_pool::Block>(m, "RecordBlock", py::buffer_protocol())
      .def(py::init<std::size_t, int>(), py::kw_only(), py::arg("bytes"), py::arg("threads"),
           py::call_guard<py::gil_scoped_release>())
      .def_property_readonly("bytes", &record_pool::Block::bytes)
      .def_buffer([](record_pool::Block &block) {
        return py::buffer_info(block.data(), 1, py::format_descriptor<std::uint8_t>::format(), 1,
                               {static_cast<py::ssize_t>(block.bytes())}, {static_cast<py::ssize_t>(1)});
      });
  m.def(
      "record_pool",
      [](py::object limit) {
        if (!limit.is_none()) record_pool::pool().set_limit(limit.cast<std::size_t>());
        const record_pool::Stats s = record_pool::pool().stats();
        py::dict out;
        out["limit"] = s.limit;
        out["kept_bytes"] = s.kept_bytes;
        out["reused"] = s.reused;
        out["allocated"] = s.allocated;
        return out;
      },
      py::kw_only(), py::arg("limit") = py::none());
}
