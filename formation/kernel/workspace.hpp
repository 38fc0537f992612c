// One run of a team: everything that changes every sample (the state the loop writes in place, what
// the laws see, the edges' terms, the messages and their rings, the recording, the faults) and each
// thread's scratch. The team itself (TeamModel) is only read: several runs may share it.
#pragma once

#include "common.hpp"
#include "faults.hpp"
#include "model.hpp"
#include "options.hpp"
#include "pseudo_inverse.hpp"
#include "threads.hpp"

#include <array>
#include <atomic>
#include <memory>
#include <tuple>
#include <vector>

namespace formation {

// The plant step of a robot with a root (integrator.hpp's plant_step_on_group): its stages' vectors
// and D₁ (nv × nv), sized for the team's largest robot with a root (empty in a team of arms).
struct GroupWork {
  Vec q0, qs, x0, xs, a1, a2, a3, a4, w2, w3, w4, xi, tau;
  Mat D;
  void size(int nq, int nv) {
    for (Vec *x : {&q0, &qs}) zeros(*x, nq);
    for (Vec *x : {&x0, &xs, &a1, &a2, &a3, &a4, &w2, &w3, &w4, &xi, &tau}) zeros(*x, nv);
    zeros(D, nv, nv);
  }
};

// One thread's scratch: a Data of its own for each of the team's models, and vectors.
struct ThreadScratch {
  std::vector<DynamicsData> data;  // per TeamModel::distinct
  Vec tmp, tmp2, tau, zero, acc;  // one robot's vectors (largest n)
  Vec plant;  // the plant step's work (plant_step.h: 2 nq + 9 nv)
  Vec lane;  // a lane call's gathered arrays: 5 of 4 × (largest n)
  Mat fJ, fJdot;  // 3 × (largest n): a frame's Jacobian and its rate
  SmallScratch small;  // a task-space follower's propagation (propagation.hpp), m, n, n_l ≤ 7 ...
  Rows3Scratch rows3;  // ... and with m = 3 and 3 ≤ n, n_l ≤ 7
  GroupWork group;  // a robot with a root: its plant step
  ThreadScratch(const TeamModel &model) {
    for (const auto &dynamics : model.distinct) data.push_back(dynamics->make_data());
    const int n = model.layout.largest;
    for (Vec *x : {&tmp, &tmp2, &tau, &zero, &acc}) zeros(*x, n);
    zeros(plant, 11 * n);
    zeros(lane, 5 * 4 * n);
    zeros(fJ, 3, n);
    zeros(fJdot, 3, n);
    int nq_root = 0, nv_root = 0;
    for (int i = 0; i < model.layout.N; ++i)
      if (model.layout.rooted[i]) {
        nq_root = std::max(nq_root, model.layout.nq[i]);
        nv_root = std::max(nv_root, model.layout.n[i]);
      }
    if (nv_root > 0) group.size(nq_root, nv_root);
  }
  DynamicsData &robot(const TeamModel &model, int i) { return data[model.robot_model[i]]; }
  DynamicsData &plant_data(const TeamModel &model, int i) { return data[model.plant_model[i]]; }
};

// The recording: rows of the kept samples, sample-major as the state itself (records.hpp).
struct Records {
  std::int64_t *k = nullptr;
  double *X = nullptr, *U = nullptr, *R = nullptr, *V = nullptr, *Y = nullptr;
  long capacity = 0, count = 0;
  std::int64_t every = 1;
  bool rows_now = false;  // this sample's rows already written (with the torques)
};

struct RunData {
  // -- the state ---------------------------------------------------------------------------------
  const StateLayout &layout;  // (the team's)
  double *X = nullptr, *U = nullptr, *R = nullptr;  // the caller's arrays, written in place
  double *view = nullptr;  // the state the laws see: Y with sensing, else X
  Vec Y;  // the measured state [q; q̇] (Mq + M)
  // What the laws see of robot i ...
  MapV q(int i) const { return MapV(layout.q_of(view, i), layout.nq[i]); }
  MapV v(int i) const { return MapV(layout.v_of(view, i), layout.n[i]); }
  // ... and what the plant is (integration, the state limit, the records), and its torques held.
  MapV xq(int i) const { return MapV(layout.q_of(X, i), layout.nq[i]); }
  MapV xv(int i) const { return MapV(layout.v_of(X, i), layout.n[i]); }
  MapV u(int i) const { return MapV(layout.at(U, i), layout.n[i]); }
  // Robot i's sums (see `sums`) and its message (q̇_ip, q̈_ip) in a message buffer (side by side at 2 o_i).
  MapV direction(int i) { return MapV(sums.data() + 3 * layout.o[i], layout.n[i]); }
  MapV direction_rate(int i) { return MapV(sums.data() + 3 * layout.o[i] + layout.n[i], layout.n[i]); }
  MapV feedback(int i) { return MapV(sums.data() + 3 * layout.o[i] + 2 * layout.n[i], layout.n[i]); }
  MapV message_velocity(double *buffer, int i) const { return MapV(buffer + 2 * layout.o[i], layout.n[i]); }
  MapV message_acceleration(double *buffer, int i) const { return MapV(buffer + 2 * layout.o[i] + layout.n[i], layout.n[i]); }

  // -- the edges' terms: Δf, ḟ, K Δf in slot order (TeamModel::hot), and each edge's data ----------
  Vec df_all, dfdot_all, kdf_all;
  std::vector<EdgeData> edges;  // the graph's order
  Vec side_df, side_dfdot, side_kdf;  // with neighbour states over the network: each end's own ...
  std::vector<EdgeData> side_edges;  // ... per (edge, side), at 2 e + side
  const EdgeData &terms(const TeamModel &model, int e, int side) const {
    return model.networked ? side_edges[2 * e + side] : edges[e];
  }

  // -- the laws ------------------------------------------------------------------------------------
  // Robot i's Σ_j J_ijᵀ Δf_ij, d/dt Σ_j J_ijᵀ Δf_ij and Σ_j J_ijᵀ K_ij Δf_ij: three n_i-blocks side
  // by side at 3 o_i (one robot's sums contiguous).
  Vec sums;
  Vec msg;  // messages [q̇_ip, q̈_ip] of this sample, robot i's at 2 o_i, without a ring (no delay)
  double *msg_now = nullptr;  // where this sample's messages are written: msg, or their ring slot
  Vec ref_vel, ref_acc;  // every robot's nominal reference q̇_r, q̈_r of this sample (M each)
  Vec leader_error, leader_rate_error;
  // a leader on a root (terms.hpp): D₁ = ∂Δq_L/∂q_L, and the reference's velocity seen at q_L and its rate
  Mat leader_jacobian;
  Vec leader_seen, leader_seen_rate;
  std::vector<char> warned;  // (char, not bool: threads write different robots' flags)
  std::vector<std::tuple<int, long, double>> singular;  // (robot, sample, σ_min) not yet taken
  std::vector<Scratch> scratch;  // per follower with a large task-space parent edge (TeamModel::scratch_at)
  std::vector<double> kinetic;  // per robot: ½ q̇ᵀ H q̇ (regulation's V)
  std::vector<double> edge_energy;  // per edge slot: ½ Δfᵀ K Δf (regulation's V)

  // -- the leader's reference and the imperfect world's draws ---------------------------------------
  // The rows of the reference held: samples ref_first .. ref_end - 1, the whole run or a part of it
  // (Kernel::hold_reference, a run reduced as it goes holds one part at a time).
  const double *ref_p = nullptr, *ref_v = nullptr, *ref_a = nullptr;
  long ref_first = 0, ref_end = 0;
  long rows = 0;  // the run's samples + 1 (the draws' rows, the rings' bound)
  // Sample k's row of a reference array of `width` columns.
  const double *reference_row(const double *array, long k, int width) const { return array + (k - ref_first) * width; }
  long message_ring = 1, state_ring = 1;  // samples kept: the largest delay that matters + 1
  Vec msg_hist, state_hist;  // the last messages sent (2 M each) and measured states (Mq + M each), rings
  std::vector<Vec> received;  // per follower: the parent message it has [q̇_lp; q̈_lp]
  std::vector<Vec> delivered;  // per (edge, side): the neighbour state received [q (nq); q̇ (n)]
  const std::int64_t *message_lost = nullptr, *state_lost = nullptr;
  const double *noise_q = nullptr, *noise_v = nullptr;

  Records records;
  Faults faults;

  // -- threads: one scratch each, and instant propagation's schedule (tracking.hpp) ------------------
  Threads<ThreadScratch> threads;
  std::vector<int> its_refs, ref_at, ref_thread;
  std::unique_ptr<std::atomic<long>[]> ready;
  long reference_phase = 0;

  explicit RunData(const TeamModel &model) : layout(model.layout) {
    const StateLayout &L = model.layout;
    const int N = L.N, M = L.M;
    zeros(df_all, model.R_size);
    zeros(dfdot_all, model.R_size);
    zeros(kdf_all, model.R_size);
    edges.resize(model.E);
    for (int e = 0; e < model.E; ++e) edge_data(model, e, edges[e], df_all, dfdot_all, kdf_all, 0);
    if (model.networked) {
      zeros(side_df, 2 * model.R_size);
      zeros(side_dfdot, 2 * model.R_size);
      zeros(side_kdf, 2 * model.R_size);
      side_edges.resize(2 * model.E);
      for (int e = 0; e < model.E; ++e)
        for (int side = 0; side < 2; ++side)
          edge_data(model, e, side_edges[2 * e + side], side_df, side_dfdot, side_kdf, side * model.R_size);
      delivered.resize(2 * model.E);
      for (int e = 0; e < model.E; ++e)
        for (int side = 0; side < 2; ++side) {
          const int other = side == 0 ? model.edges[e].j : model.edges[e].i;
          zeros(delivered[2 * e + side], L.nq[other] + L.n[other]);
        }
    }
    zeros(sums, 3 * M);
    zeros(msg, 2 * M);
    zeros(ref_vel, M);
    zeros(ref_acc, M);
    zeros(leader_error, L.n[0]);
    zeros(leader_rate_error, L.n[0]);
    if (L.rooted[0]) {
      zeros(leader_jacobian, L.n[0], L.n[0]);
      zeros(leader_seen, L.n[0]);
      zeros(leader_seen_rate, L.n[0]);
    }
    zeros(Y, L.state_size());
    received.resize(N);
    for (int i = 1; i < N && model.tracking; ++i) zeros(received[i], 2 * L.n[model.parent[i - 1]]);
    for (const auto &[m, n, nl] : model.scratch_sizes) scratch.emplace_back().size(m, n, nl);
    kinetic.assign(N, 0.0);
    edge_energy.assign(model.E, 0.0);
    warned.assign(N, 0);
  }
  RunData(const RunData &) = delete;  // (the edges map its own buffers)
  RunData &operator=(const RunData &) = delete;

 private:
  // Edge e's data: its Δf, ḟ, K Δf at `shift` + its slot offset of the buffers, its Jacobians, its kind's scratch.
  static void edge_data(const TeamModel &model, int e, EdgeData &d, Vec &df, Vec &dfdot, Vec &kdf, int shift) {
    const EdgeModel &edge = model.edges[e];
    const int at = shift + edge.s;
    new (&d.df) MapV(df.data() + at, edge.m);  // (placement new re-points a Map)
    new (&d.dfdot) MapV(dfdot.data() + at, edge.m);
    new (&d.kdf) MapV(kdf.data() + at, edge.m);
    if (edge.sync) return;  // (J = ±I, never formed)
    for (int side = 0; side < 2; ++side) {
      const int n = model.layout.n[side == 0 ? edge.i : edge.j];
      zeros(d.J[side], edge.m, n);
      zeros(d.Jdot[side], edge.m, n);
    }
    d.scratch = edge.kind->scratch(edge, model.layout.n[edge.i], model.layout.n[edge.j]);
  }
};

}  // namespace formation
