// What Python hands the loop (formation/compiled.py builds these; formation/kernel/binding.cpp binds
// them field by field): TeamOptions, what is fixed for a run, becomes the TeamModel; RunOptions,
// one run's arrays, is Kernel::start's. Arrays are flat and C-ordered; robots are in the loop's order.
#pragma once

#include "common.hpp"
#include "dynamics.hpp"

#include <memory>
#include <string>
#include <vector>

namespace formation {

struct RobotsOptions {
  std::vector<std::shared_ptr<Dynamics>> models;  // one per robot (robots of one model may share one)
  Array base_rotation;     // (N, 3, 3): each base's rotation in the world
  Array base_translation;  // (N, 3), m
  IndexArray continuous;   // (M,): 1 for a continuous joint (angle errors wrapped, its q not limited)
  Array damping;           // B_i (n_i × n_i) side by side: Σ n_i² values
  Array inertia_damping;   // (N,) γ_i, 1/s: the damping is B_i + γ_i H_i(q) (the laws' files); empty: all 0
  Array effort_limit;      // (M,), N·m or N
};

struct EdgesOptions {
  std::vector<std::string> kinds;  // per edge: a kind of edges/registry.hpp
  IndexArray i, j;                 // (E,): its robots
  IndexArray rows;                 // (E,): m_e
  IndexArray frame_i, frame_j;     // (E,): each end's frame (Dynamics.add_frame), −1 for kinds without
  Array gains;                     // K_e (m_e × m_e) side by side: Σ m_e² values
  Array parameters;                // each kind's own, side by side (edges/*.hpp say which) ...
  IndexArray parameter_counts;     // ... (E,) values each
  IndexArray wrap;                 // (Σ m_e,): 1 for a row that is an angle of a continuous joint
};

struct LawOptions {
  bool tracking = false;           // eqs. 28-35; else regulation, eq. 11
  bool delayed = false;            // eq. 46: each message from the sample before
  Array leader_stiffness;          // regulation: A_L (n_L × n_L)
  Array lam;                       // tracking: λ_L (n_L × n_L), 1/s
  Array beta, epsilon;             // tracking: (N,) β_i, ε_i (1/s)
  IndexArray parent, parent_edge;  // tracking: (N − 1,) each follower's parent and the edge to it
  double pinv_damping = 0.0;       // μ of the damped pseudo-inverse
  double posture_gain = 0.0;       // k_n of redundant followers' null-space posture task, 1/s
  Array postures;                  // (M,) their postures, rad
  double singularity_threshold = 0.0;  // σ_min below which a follower is reported (take_singularities)
  double singularity_damping = 0.0;    // μ_s: the pseudo-inverse's damping grows by it below the threshold
};

struct PlantOptions {
  double control_period = 1e-3;    // s
  double step = 1e-3;              // s: integration step, `substeps` per control period
  int substeps = 1;
  bool rk4 = true;                 // else semi-implicit Euler
  bool saturate = false;           // torques held within effort_limit
  double state_limit = -1.0;       // rad, rad/s: beyond it the run stops (negative: none)
  std::vector<std::shared_ptr<Dynamics>> models;  // model error: what is integrated, one per robot (empty: the laws')
  Array viscous, coulomb;          // (M,) friction of the plants, or empty
  bool lanes = true;               // four robots of one generated model per call (formation.codegen.lanes)
};

struct WorldOptions {
  IndexArray message_delay, state_delay;  // (E,) samples; both empty: the law's own (0, or 1 for eq. 46), 0
  bool networked = false;          // neighbour states travel over the network (delays, losses)
  bool sensing = false;            // the laws see measurements, not the state
  Array q_resolution;              // (M,) the encoders' resolution, rad (0: none); with sensing
};

struct TeamOptions {
  RobotsOptions robots;
  EdgesOptions edges;
  LawOptions law;
  PlantOptions plant;
  WorldOptions world;
};

// One run: the arrays it writes in place (float64, C-contiguous, writeable: checked), the leader's
// reference, the recording and the imperfect world's draws.
struct RunOptions {
  py::array X, U, R;              // (2 M), (M), (Σ m_e): the state, the torques held, the residuals
  Array ref_p, ref_v, ref_a;      // (K, nq_L), (K, n_L) twice: the leader's reference at t_k = k Δt, k < K
  std::int64_t rows = 0;          // the run's samples + 1; 0: K (the reference covers the run)
  py::array rec_k;                // (capacity,) int64: each kept sample's index
  py::array rec_X, rec_U, rec_R;  // (capacity rows of 2 M, M, Σ m_e)
  py::array rec_V;                // regulation: (capacity,) V; else empty
  py::array rec_Y;                // with sensing: (capacity rows of 2 M) measurements; else empty
  std::int64_t record_every = 1;  // keep samples k with k % record_every = 0
  IndexArray message_lost;        // (samples + 1, E) or empty
  IndexArray state_lost;          // (samples + 1, E, 2) or empty
  Array noise_q, noise_v;         // (samples + 1, M) each with sensing, or empty
  double final_window = -1.0;     // >= 0: reduce the run to its errors over this final window (s), no recording
  double control_period = 0.0;    // Δt (s): the kept samples' times t_k = k Δt, with final_window
  int threads = 1;                // for the per-robot work of each sample (bit-identical results)
  bool pin_threads = true;        // on more than one thread: each on a core of its own (threads.hpp)
};

}  // namespace formation
