// The plant between two samples: every robot integrated over one control period with its torque
// held (zero-order hold), RK4 or semi-implicit Euler (plant_step.h, the one source of the step),
// four robots of one generated model per call where the library has lanes, and each robot's state
// checked (faults.hpp) by the thread that integrated it.
#pragma once

#include "configuration.hpp"
#include "faults.hpp"
#include "workspace.hpp"

#include <algorithm>
#include <vector>

namespace formation {

namespace plant_step_detail {

// The stage torque of plant_step.h: u itself, or u − (F_v q̇ + F_c sign(q̇)) into tau (Eigen's
// cwiseSign is (x > 0) − (x < 0), as here).
inline const double *torque(const double *u, const double *fv, const double *fc, const double *v, double *tau, int n) {
  if (fv == nullptr) return u;
  for (int c = 0; c < n; ++c) tau[c] = u[c] - (fv[c] * v[c] + fc[c] * static_cast<double>((v[c] > 0.0) - (v[c] < 0.0)));
  return tau;
}
inline void aba(const Dynamics &model, DynamicsData &data, const double *q, const double *v, const double *tau,
                double *qdd, int n) {
  const CMapV Q(q, n), V(v, n), T(tau, n);
  MapV(qdd, n) = model.aba(data, Q, V, T);
}

// plant_step.h on Pinocchio's ABA, any joint count (the generated libraries compile the same file
// for their own ABA: Dynamics::integrate, integrate4)
#define PLANT_STEP_NAME plant_step_generic
#define PLANT_STEP_T double
#define PLANT_STEP_NQ n
#define PLANT_STEP_NV n
#define PLANT_STEP_PARAMETERS const Dynamics &model, DynamicsData &data, int n, double *work,
#define PLANT_STEP_WORK work
#define PLANT_STEP_ABA(q, v, tau, qdd) aba(model, data, q, v, tau, qdd, n)
#define PLANT_STEP_TORQUE(u, fv, fc, v, tau) torque(u, fv, fc, v, tau, n)
#include "plant_step.h"

// One control period of a robot with a root (configuration_space.rk4_step, simulation._integrate):
// RK4 in Munthe-Kaas's form, each stage at q ⊕ ξ for a tangent vector ξ at the step's start, the
// stages' velocities mapped by D₁(q, q ⊕ ξ) (the exponential's inverse right Jacobian) and combined in
// the tangent space; or semi-implicit Euler, q ← q ⊕ h q̇. In place on q (nq) and v (nv).
inline void plant_step_on_group(const Dynamics &model, DynamicsData &data, GroupWork &g, bool rk4, int substeps,
                                double h, const double *u, const double *fv, const double *fc, double *q_, double *v_) {
  const int nq = model.nq(), n = model.nv();
  MapV q(q_, nq), v(v_, n);
  auto q0 = g.q0.head(nq), qs = g.qs.head(nq);
  auto x0 = g.x0.head(n), xs = g.xs.head(n), a1 = g.a1.head(n), a2 = g.a2.head(n), a3 = g.a3.head(n),
       a4 = g.a4.head(n), w2 = g.w2.head(n), w3 = g.w3.head(n), w4 = g.w4.head(n), xi = g.xi.head(n);
  auto D = g.D.topLeftCorner(n, n);
  const auto abA = [&](const Eigen::Ref<const Vec> &at, const Eigen::Ref<const Vec> &x, Eigen::Ref<Vec> out) {
    const double *tau = torque(u, fv, fc, x.data(), g.tau.data(), n);
    out = model.aba(data, at, x, CMapV(tau, n));
  };
  // D₁(q0, qs) x into out: the stage's velocity as the rate of its tangent vector at q0
  const auto rate = [&](const Eigen::Ref<const Vec> &x, Eigen::Ref<Vec> out) {
    configuration::difference_jacobian(model, q0, qs, D);
    out.noalias() = D * x;
  };
  for (int s = 0; s < substeps; ++s) {
    if (!rk4) {
      abA(q, v, a1);
      v += h * a1;
      q0 = q;
      xi = h * v;
      configuration::integrate(model, q0, xi, q);
      continue;
    }
    q0 = q;
    x0 = v;
    abA(q0, x0, a1);
    xi = 0.5 * h * x0;
    configuration::integrate(model, q0, xi, qs);
    xs = x0 + 0.5 * h * a1;
    abA(qs, xs, a2);
    rate(xs, w2);
    xi = 0.5 * h * w2;
    configuration::integrate(model, q0, xi, qs);
    xs = x0 + 0.5 * h * a2;
    abA(qs, xs, a3);
    rate(xs, w3);
    xi = h * w3;
    configuration::integrate(model, q0, xi, qs);
    xs = x0 + h * a3;
    abA(qs, xs, a4);
    rate(xs, w4);
    xi = h / 6.0 * (x0 + 2.0 * w2 + 2.0 * w3 + w4);
    configuration::integrate(model, q0, xi, q);
    v = x0 + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
  }
}

}  // namespace plant_step_detail

// Robot i's state after its integration: a fault (Faults) unless finite and within the limit.
template <typename Joints>
inline void check_state(const TeamModel &m, RunData &r, int i, Joints N) {
  const StateLayout &L = m.layout;
  const bool fine = L.rooted[i]
      ? state_fine(L.q_of(r.X, i), L.nq[i], L.v_of(r.X, i), L.n[i], m.continuous.data() + L.oq[i], m.state_limit)
      : state_fine(L.q_of(r.X, i), L.v_of(r.X, i), m.continuous.data() + L.oq[i], m.state_limit, N);
  if (!fine) r.faults.state.store(true, std::memory_order_relaxed);
}

// Robot i alone: its generated step, or plant_step_generic on Pinocchio's ABA.
inline void integrate_robot(const TeamModel &m, RunData &r, int i, ThreadScratch &w) {
  const Dynamics &plant = m.plant(i);
  const int n = m.layout.n[i], o = m.layout.o[i];
  double *q = m.layout.q_of(r.X, i), *v = m.layout.v_of(r.X, i);
  const double *fv = m.friction ? m.Fv.data() + o : nullptr, *fc = m.friction ? m.Fc.data() + o : nullptr;
  if (m.layout.rooted[i])
    plant_step_detail::plant_step_on_group(plant, w.plant_data(m, i), w.group, m.rk4, m.substeps, m.h, r.U + o, fv, fc, q, v);
  else if (plant.generated())
    plant.integrate(m.rk4, m.substeps, m.h, r.U + o, fv, fc, q, v);
  else
    plant_step_detail::plant_step_generic(plant, w.plant_data(m, i), n, w.plant.data(), m.rk4 ? 1 : 0, m.substeps, m.h,
                                          r.U + o, fv, fc, q, v);
}

// Four robots of one generated model through formation_integrate_4: lane l is robot robot[l] of run
// *runs[l] (one run, or runs side by side: Kernel::side_by_side), its q, q̇, u (and friction) gathered
// lane-minor, stepped, and the first `count` lanes scattered back. A lane's arithmetic is its own, so
// a robot's step is the same whichever lane, chunk or run it is in.
inline void integrate_lanes(const TeamModel &m, RunData *const runs[4], const int robot[4], int count, ThreadScratch &w) {
  const StateLayout &L = m.layout;
  with_joints(L.n[robot[0]], [&](auto N) {  // (arms only: nq = n)
    const int n = N;
    double *q = w.lane.data(), *v = q + 4 * n, *u = v + 4 * n, *fv = u + 4 * n, *fc = fv + 4 * n;
    for (int l = 0; l < 4; ++l) {
      const RunData &r = *runs[l];
      const int o = L.o[robot[l]];
      const double *xq = L.q_of(r.X, robot[l]), *xv = L.v_of(r.X, robot[l]);
      for (int k = 0; k < N; ++k) {
        q[4 * k + l] = xq[k];
        v[4 * k + l] = xv[k];
        u[4 * k + l] = r.U[o + k];
      }
      if (m.friction)
        for (int k = 0; k < N; ++k) {
          fv[4 * k + l] = m.Fv[o + k];
          fc[4 * k + l] = m.Fc[o + k];
        }
    }
    m.plant(robot[0]).integrate4(m.rk4, m.substeps, m.h, u, m.friction ? fv : nullptr, m.friction ? fc : nullptr, q, v);
    for (int l = 0; l < count; ++l) {
      RunData &r = *runs[l];
      double *xq = L.q_of(r.X, robot[l]), *xv = L.v_of(r.X, robot[l]);
      for (int k = 0; k < N; ++k) {
        xq[k] = q[4 * k + l];
        xv[k] = v[4 * k + l];
      }
      check_state(m, r, robot[l], N);
    }
  });
}

inline void integrate_chunk(const TeamModel &m, RunData &r, const Chunk &c, ThreadScratch &w) {
  RunData *const runs[4] = {&r, &r, &r, &r};
  integrate_lanes(m, runs, c.robot, c.count, w);
}

// One control period of every robot with the torques held.
inline void integrate(const TeamModel &m, RunData &r) {
  r.threads.for_each(0, static_cast<int>(m.plant_lanes.chunks.size()), [&](int c, ThreadScratch &w) {
    integrate_chunk(m, r, m.plant_lanes.chunks[c], w);
  });
  r.threads.for_each(0, static_cast<int>(m.plant_lanes.single.size()), [&](int s, ThreadScratch &w) {
    const int i = m.plant_lanes.single[s];
    integrate_robot(m, r, i, w);
    with_joints(m.layout.n[i], [&](auto N) { check_state(m, r, i, N); });
  });
}

// One control period of several runs of one team (Kernel::side_by_side), on one thread: the robots
// of each lane group (LanePlan::groups) of every run packed four to a call across the runs, run after
// run (the last call padded with its last robot); the other robots one at a time, each run with its
// own scratch. Every robot's step is the one its run alone takes (integrate_lanes).
inline void integrate_side_by_side(const TeamModel &m, const std::vector<RunData *> &runs) {
  ThreadScratch &w = runs.front()->threads.scratch.front();
  for (const std::vector<int> &group : m.plant_lanes.groups) {
    const std::size_t per_run = group.size(), total = runs.size() * per_run;
    for (std::size_t at = 0; at < total; at += 4) {
      const int count = static_cast<int>(std::min<std::size_t>(4, total - at));
      RunData *lane_runs[4];
      int robot[4];
      for (int l = 0; l < 4; ++l) {
        const std::size_t item = at + std::min(l, count - 1);
        lane_runs[l] = runs[item / per_run];
        robot[l] = group[item % per_run];
      }
      integrate_lanes(m, lane_runs, robot, count, w);
    }
  }
  for (RunData *r : runs)
    for (const int i : m.plant_lanes.single) {
      integrate_robot(m, *r, i, r->threads.scratch.front());
      with_joints(m.layout.n[i], [&](auto N) { check_state(m, *r, i, N); });
    }
}

}  // namespace formation
