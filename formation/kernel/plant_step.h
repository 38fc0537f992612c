/* One control period of one robot's plant with its torque u held: `substeps` steps of h, RK4 (rk4 != 0) or
   semi-implicit Euler, in place on q and v; with friction (fv, fc not NULL) the torque at each stage is
   u − F_v q̇ − F_c sign(q̇). The one source of the plant's step: the compiled loop includes it for
   Pinocchio's ABA (formation/kernel/integrator.hpp), and formation/codegen pastes it into every
   generated library, for its scalar ABA (formation_integrate) and its four-lane one
   (formation_integrate_4, formation/codegen/lanes.py). Plain C, also valid C++.

   Parameters, defined before including this file (undefined at its end):
     PLANT_STEP_NAME                 the function's name
     PLANT_STEP_T                    a coordinate's type: double, or four lanes' vector
     PLANT_STEP_NQ, PLANT_STEP_NV    configuration and velocity sizes (constants, or parameters named in
                                     PLANT_STEP_PARAMETERS)
     PLANT_STEP_PARAMETERS           leading parameters (each followed by a comma), or nothing
     PLANT_STEP_ABA(q, v, tau, qdd)  q̈ = ABA(q, v, τ) into qdd
     PLANT_STEP_TORQUE(u, fv, fc, v, tau)  the stage torque: u itself without friction, else tau filled
     PLANT_STEP_WORK                 (optional) 2 NQ + 9 NV coordinates of the caller's, instead of the stack

   Positions enter in two places only, PLANT_STEP_MOVE and PLANT_STEP_COMBINE: a robot with a moving root
   (nq ≠ nv) changes those two into Lie-group integrates, q ⊕ Σ w v, and nothing else here. */

#ifndef PLANT_STEP_MOVE
/* q ← q0 + w v, coordinate by coordinate */
#define PLANT_STEP_MOVE(q, q0, w, v)                                     \
  for (int c_ = 0; c_ < PLANT_STEP_NQ; ++c_) (q)[c_] = (q0)[c_] + (w) * (v)[c_]
/* q ← q0 + s v0 + t v2 + t v3 + s v4, left to right (RK4's last step) */
#define PLANT_STEP_COMBINE(q, q0, s, t, v0, v2, v3, v4)                  \
  for (int c_ = 0; c_ < PLANT_STEP_NQ; ++c_)                              \
    (q)[c_] = (q0)[c_] + (s) * (v0)[c_] + (t) * (v2)[c_] + (t) * (v3)[c_] + (s) * (v4)[c_]
#endif

static inline void PLANT_STEP_NAME(PLANT_STEP_PARAMETERS int rk4, int substeps, double h, const PLANT_STEP_T *u,
                                   const double *fv, const double *fc, PLANT_STEP_T *q, PLANT_STEP_T *v) {
  const double half = 0.5 * h, sixth = h / 6.0, third = h / 3.0;
#ifdef PLANT_STEP_WORK
  PLANT_STEP_T *const q0 = (PLANT_STEP_WORK), *const qs = q0 + PLANT_STEP_NQ, *const tau = qs + PLANT_STEP_NQ,
                      *const v0 = tau + PLANT_STEP_NV, *const v2 = v0 + PLANT_STEP_NV, *const v3 = v2 + PLANT_STEP_NV,
                      *const v4 = v3 + PLANT_STEP_NV, *const a1 = v4 + PLANT_STEP_NV, *const a2 = a1 + PLANT_STEP_NV,
                      *const a3 = a2 + PLANT_STEP_NV, *const a4 = a3 + PLANT_STEP_NV;
#else
  PLANT_STEP_T q0[PLANT_STEP_NQ], qs[PLANT_STEP_NQ], tau[PLANT_STEP_NV], v0[PLANT_STEP_NV], v2[PLANT_STEP_NV],
      v3[PLANT_STEP_NV], v4[PLANT_STEP_NV], a1[PLANT_STEP_NV], a2[PLANT_STEP_NV], a3[PLANT_STEP_NV], a4[PLANT_STEP_NV];
#endif
  for (int s = 0; s < substeps; ++s) {
    if (!rk4) {
      PLANT_STEP_ABA(q, v, PLANT_STEP_TORQUE(u, fv, fc, v, tau), a1);
      for (int c = 0; c < PLANT_STEP_NV; ++c) v[c] += h * a1[c];
      PLANT_STEP_MOVE(q, q, h, v);
      continue;
    }
    /* stage velocities are the q-derivatives: k1 = (v0, a1), k2 = (v2, a2), k3 = (v3, a3), k4 = (v4, a4) */
    for (int c = 0; c < PLANT_STEP_NQ; ++c) q0[c] = q[c];
    for (int c = 0; c < PLANT_STEP_NV; ++c) v0[c] = v[c];
    PLANT_STEP_ABA(q0, v0, PLANT_STEP_TORQUE(u, fv, fc, v0, tau), a1);
    PLANT_STEP_MOVE(qs, q0, half, v0);
    for (int c = 0; c < PLANT_STEP_NV; ++c) v2[c] = v0[c] + half * a1[c];
    PLANT_STEP_ABA(qs, v2, PLANT_STEP_TORQUE(u, fv, fc, v2, tau), a2);
    PLANT_STEP_MOVE(qs, q0, half, v2);
    for (int c = 0; c < PLANT_STEP_NV; ++c) v3[c] = v0[c] + half * a2[c];
    PLANT_STEP_ABA(qs, v3, PLANT_STEP_TORQUE(u, fv, fc, v3, tau), a3);
    PLANT_STEP_MOVE(qs, q0, h, v3);
    for (int c = 0; c < PLANT_STEP_NV; ++c) v4[c] = v0[c] + h * a3[c];
    PLANT_STEP_ABA(qs, v4, PLANT_STEP_TORQUE(u, fv, fc, v4, tau), a4);
    PLANT_STEP_COMBINE(q, q0, sixth, third, v0, v2, v3, v4);
    for (int c = 0; c < PLANT_STEP_NV; ++c) v[c] = v0[c] + sixth * a1[c] + third * a2[c] + third * a3[c] + sixth * a4[c];
  }
}

#undef PLANT_STEP_NAME
#undef PLANT_STEP_T
#undef PLANT_STEP_NQ
#undef PLANT_STEP_NV
#undef PLANT_STEP_PARAMETERS
#undef PLANT_STEP_ABA
#undef PLANT_STEP_TORQUE
#undef PLANT_STEP_WORK
