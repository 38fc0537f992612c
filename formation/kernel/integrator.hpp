// The plant between two samples: every robot integrated over one control period with its torque
// held (zero-order hold), RK4 or semi-implicit Euler (plant_step.h, the one source of the step),
// four robots of one generated model per call where the library has lanes, and each robot's state
// checked (faults.hpp) by the thread that integrated it.
#pragma once

#include "faults.hpp"
#include "workspace.hpp"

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

}  // namespace plant_step_detail

// Robot i's state after its integration: a fault (Faults) unless finite and within the limit.
template <typename Joints>
inline void check_state(const TeamModel &m, RunData &r, int i, Joints N) {
  const StateLayout &L = m.layout;
  if (!state_fine(L.q_of(r.X, i), L.v_of(r.X, i), m.continuous.data() + L.o[i], m.state_limit, N))
    r.faults.state.store(true, std::memory_order_relaxed);
}

// Robot i alone: its generated step, or plant_step_generic on Pinocchio's ABA.
inline void integrate_robot(const TeamModel &m, RunData &r, int i, ThreadScratch &w) {
  const Dynamics &plant = m.plant(i);
  const int n = m.layout.n[i], o = m.layout.o[i];
  double *q = m.layout.q_of(r.X, i), *v = m.layout.v_of(r.X, i);
  const double *fv = m.friction ? m.Fv.data() + o : nullptr, *fc = m.friction ? m.Fc.data() + o : nullptr;
  if (plant.generated())
    plant.integrate(m.rk4, m.substeps, m.h, r.U + o, fv, fc, q, v);
  else
    plant_step_detail::plant_step_generic(plant, w.plant_data(m, i), n, w.plant.data(), m.rk4 ? 1 : 0, m.substeps, m.h,
                                          r.U + o, fv, fc, q, v);
}

// The four robots of chunk c through formation_integrate_4: their q, q̇, u (and friction)
// gathered lane-minor, stepped, and the chunk's own robots scattered back.
inline void integrate_chunk(const TeamModel &m, RunData &r, const Chunk &c, ThreadScratch &w) {
  const StateLayout &L = m.layout;
  const int M = L.M;
  with_joints(L.n[c.robot[0]], [&](auto N) {
    const int n = N;
    double *q = w.lane.data(), *v = q + 4 * n, *u = v + 4 * n, *fv = u + 4 * n, *fc = fv + 4 * n;
    for (int l = 0; l < 4; ++l) {
      const int o = L.o[c.robot[l]];
      for (int k = 0; k < N; ++k) {
        q[4 * k + l] = r.X[o + k];
        v[4 * k + l] = r.X[M + o + k];
        u[4 * k + l] = r.U[o + k];
      }
      if (m.friction)
        for (int k = 0; k < N; ++k) {
          fv[4 * k + l] = m.Fv[o + k];
          fc[4 * k + l] = m.Fc[o + k];
        }
    }
    m.plant(c.robot[0]).integrate4(m.rk4, m.substeps, m.h, u, m.friction ? fv : nullptr, m.friction ? fc : nullptr, q, v);
    for (int l = 0; l < c.count; ++l) {
      const int o = L.o[c.robot[l]];
      for (int k = 0; k < N; ++k) {
        r.X[o + k] = q[4 * k + l];
        r.X[M + o + k] = v[4 * k + l];
      }
      check_state(m, r, c.robot[l], N);
    }
  });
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

}  // namespace formation
