// The team: what is fixed for a run (the robots' models, the graph, the gains, the plant's and the
// imperfect world's settings), built once from TeamOptions and never written by a run. Several
// runs (RunData, workspace.hpp) may share one.
#pragma once

#include "common.hpp"
#include "dynamics.hpp"
#include "edges/registry.hpp"
#include "layout.hpp"
#include "options.hpp"

#include <algorithm>
#include <memory>
#include <utility>
#include <vector>

namespace formation {

// Robots whose models share one generated library with lanes, four per chunk in robot order (a
// group's last chunk padded with its last robot, whose extra results are dropped), and the robots
// called one at a time. The chunks do not depend on the threads, and a lane's result not on the
// other lanes: threads and padding change no result. The groups (their robots in robot order) are
// what runs side by side pack across runs (Kernel::side_by_side).
struct Chunk {
  int robot[4];
  int count;  // robots of the chunk's own (the first count lanes)
};
struct LanePlan {
  std::vector<Chunk> chunks;
  std::vector<int> single;
  std::vector<std::vector<int>> groups;
};

// What a follower's task-space propagation works in (propagation.hpp): the thread's own small
// scratch, or one of its own (sized at the run's start).
enum ScratchKind : char { DYNAMIC_SCRATCH, SMALL_SCRATCH, ROWS3_SCRATCH };
constexpr int kSmall = 7;  // rows and joints of the small scratches
constexpr std::int64_t kMaxRows = 4096, kMaxInt = std::numeric_limits<int>::max();

struct TeamModel {
  // -- robots ----------------------------------------------------------------------------------
  StateLayout layout;
  // the laws' and the plants' models (model error: a plant of its own): this team's own copies
  // (robots that shared one still share one), and each robot's index among `distinct`
  std::vector<std::shared_ptr<const Dynamics>> distinct;
  std::vector<int> robot_model, plant_model;
  std::vector<Eigen::Matrix3d> base_rotation;
  std::vector<Eigen::Vector3d> base_translation;
  std::vector<std::int64_t> continuous;        // per coordinate of q (Mq): 1 for a continuous joint
  std::vector<std::vector<int>> wrap_joints;   // per robot: its continuous joints (local velocity rows)
  Vec damping_all;                             // B_i (n_i × n_i, column-major) side by side at damping_at[i]
  std::vector<int> damping_at;
  std::vector<double> inertia_damping;         // (N): γ_i of B_i + γ_i H_i(q), 1/s (0: B_i alone)
  Vec effort_limit;                            // (M)
  const Dynamics &robot(int i) const { return *distinct[robot_model[i]]; }
  const Dynamics &plant(int i) const { return *distinct[plant_model[i]]; }

  // -- edges -----------------------------------------------------------------------------------
  int E = 0, R_size = 0;  // edges, Σ m_e
  Vec gains_all;          // K_e side by side (the graph's order): what EdgeModel::K maps
  std::vector<EdgeModel> edges;  // the graph's order
  // The loop's own order of the edges' Δf, ḟ, K Δf, offsets and gains: by the later robot of each
  // edge (robots are in depth-first order, so a tree's edges by child). A sample then walks these
  // buffers, the robots' states and their sums in step, and at thousands of robots reads whole
  // cache lines in order instead of one line per edge end (the graph's edge order is any order).
  // R, the network's per-edge arrays and the sums' order stay the graph's.
  struct EdgeHot {  // what the fast paths read of an edge, compact (EdgeModel is large)
    int i, j, m, r, s, g;  // r: offset in R; s, g: of its rows and gains in the slot buffers
    int e;  // the edge (graph order)
    bool sync, wraps;
  };
  std::vector<EdgeHot> hot;        // slot order
  std::vector<int> slot_of_edge;   // per edge (graph order): its slot
  std::vector<int> later_at;       // per robot: its range of hot (the edges of which it is the later robot)
  Vec offset_slot, gains_slot;     // the joint synchronisations' offsets and every gain, slot order
  struct Incidence {
    int e, s, side;  // s: the edge's slot offset (EdgeModel::s)
    bool sync;
  };
  std::vector<Incidence> incidence;  // each robot's (edge, side), edge order: robot i's at incidence_at[i] ..
  std::vector<int> incidence_at;
  struct FrameEnd {
    int robot, edge, side;
  };
  std::vector<FrameEnd> frame_ends;                // by robot
  std::vector<std::pair<int, int>> frame_groups;  // frame_ends [begin, end) of one robot each

  // -- the law ---------------------------------------------------------------------------------
  bool tracking = false, delayed = false;
  Mat lam, stiffness;
  Vec beta, epsilon, posture;
  double mu = 0.0, posture_gain = 0.0, singularity_threshold = 0.0, singularity_damping = 0.0;
  std::vector<std::int64_t> parent, parent_edge;  // per follower f = i − 1
  struct ParentHot {
    int own, s;  // the follower's side of its parent edge, the edge's slot offset
    bool sync;
  };
  std::vector<ParentHot> parent_hot;
  std::vector<char> scratch_kind;  // per robot (ScratchKind)
  std::vector<int> scratch_at;     // per robot: its place among the dynamic scratches (−1: none)
  std::vector<std::array<int, 3>> scratch_sizes;  // (m, n, n_l) of each dynamic scratch

  // -- the plant -------------------------------------------------------------------------------
  double dt = 1e-3, h = 1e-3, state_limit = -1.0;
  int substeps = 1;
  bool rk4 = true, saturate = false, friction = false;
  Vec Fv, Fc;  // viscous and Coulomb friction (M)
  LanePlan plant_lanes, law_lanes;

  // -- the imperfect world -------------------------------------------------------------------
  std::vector<std::int64_t> message_delay, state_delay;  // per edge, samples
  bool sensing = false, networked = false;
  bool all_delayed = false;  // every reference message is from an earlier sample
  Vec q_resolution;  // per coordinate of q (Mq): a root's are 0

  explicit TeamModel(const TeamOptions &options) {
    robots(options.robots, options.plant);
    edges_of(options.edges);
    law(options.law);
    plant(options.plant);
    world(options.world);
  }
  TeamModel(const TeamModel &) = delete;  // (the edges map its own buffers)
  TeamModel &operator=(const TeamModel &) = delete;

 private:
  // A model's index among `distinct`: its copy, made once per model (`copies`: original → index).
  int copy_of(const std::shared_ptr<Dynamics> &model, std::vector<std::pair<const Dynamics *, int>> &copies) {
    if (!model) throw std::invalid_argument("models: None is not a model");
    for (const auto &[original, index] : copies)
      if (original == model.get()) return index;
    distinct.push_back(std::make_shared<const Dynamics>(*model));
    copies.emplace_back(model.get(), static_cast<int>(distinct.size()) - 1);
    return static_cast<int>(distinct.size()) - 1;
  }

  void robots(const RobotsOptions &o, const PlantOptions &plant_options) {
    if (o.models.empty()) throw std::invalid_argument("robots: at least one");
    std::vector<std::pair<const Dynamics *, int>> copies;
    for (const auto &model : o.models) {
      robot_model.push_back(copy_of(model, copies));
      const Dynamics &robot = *distinct[robot_model.back()];
      if (robot.nq() != robot.nv() && robot.root() < 0) throw std::invalid_argument("every robot without a root needs nq = nv");
      if (robot.nv() < 1) throw std::invalid_argument("every robot needs at least one joint");
      layout.add(robot.nq(), robot.nv(), robot.root() >= 0);
    }
    const int N = layout.N, M = layout.M;
    if (!plant_options.models.empty()) {
      if (static_cast<int>(plant_options.models.size()) != N) throw std::invalid_argument("plants: one per robot, or none");
      for (int i = 0; i < N; ++i) {
        plant_model.push_back(copy_of(plant_options.models[i], copies));
        const Dynamics &plant = *distinct[plant_model[i]];
        if (plant.nv() != layout.n[i] || plant.nq() != layout.nq[i] || plant.root() != robot(i).root())
          throw std::invalid_argument("plants: each with its robot's nq, nv and root");
      }
    } else {
      plant_model = robot_model;
    }
    const std::int64_t *flags = indices_of(o.continuous, layout.Mq, "continuous: one flag per coordinate of q (Mq,)");
    continuous.assign(flags, flags + layout.Mq);
    for (int i = 0; i < N; ++i) {  // (a root's coordinates come first: joint c of q is velocity row c − (nq − n))
      wrap_joints.emplace_back();
      const int shift = layout.nq[i] - layout.n[i];
      for (int c = 0; c < layout.nq[i]; ++c)
        if (continuous[layout.oq[i] + c]) {
          if (c < shift) throw std::invalid_argument("continuous: a root's coordinates are not continuous joints");
          wrap_joints[i].push_back(c - shift);
        }
    }
    const double *Rb = data_of(o.base_rotation, 9 * N, "base_rotation (N, 3, 3)");
    const double *tb = data_of(o.base_translation, 3 * N, "base_translation (N, 3)");
    for (int i = 0; i < N; ++i) {
      base_rotation.emplace_back(CMapM(Rb + 9 * i, 3, 3));
      base_translation.emplace_back(Eigen::Vector3d(tb[3 * i], tb[3 * i + 1], tb[3 * i + 2]));
    }
    int squares = 0;
    for (int i = 0; i < N; ++i) squares += layout.n[i] * layout.n[i];
    damping_all = CMapV(data_of(o.damping, squares, "damping (Σ n_i²)"), squares);
    effort_limit = CMapV(data_of(o.effort_limit, M, "effort_limit (M,)"), M);
    for (int i = 0, at = 0; i < N; at += layout.n[i] * layout.n[i], ++i) damping_at.push_back(at);
    inertia_damping.assign(N, 0.0);
    if (o.inertia_damping.size() > 0) {
      const double *g = data_of(o.inertia_damping, N, "inertia_damping (N,)");
      inertia_damping.assign(g, g + N);
    }
  }

  void edges_of(const EdgesOptions &o) {
    const int N = layout.N;
    E = static_cast<int>(o.kinds.size());
    const std::int64_t *ei = indices_of(o.i, E, "edges.i: one per edge"), *ej = indices_of(o.j, E, "edges.j: one per edge");
    const std::int64_t *rows = indices_of(o.rows, E, "edges.rows: one per edge");
    const std::int64_t *fi = indices_of(o.frame_i, E, "edges.frame_i: one per edge");
    const std::int64_t *fj = indices_of(o.frame_j, E, "edges.frame_j: one per edge");
    const std::int64_t *counts = indices_of(o.parameter_counts, E, "edges.parameter_counts: one per edge");
    std::int64_t rows_total = 0, gains_total = 0, values_total = 0;
    for (int e = 0; e < E; ++e) {
      if (rows[e] < 1 || rows[e] > kMaxRows) throw std::invalid_argument("edges.rows: 1 to 4096 per edge");
      if (counts[e] < 0 || counts[e] > kMaxRows * kMaxRows) throw std::invalid_argument("edges.parameter_counts: 0 to 4096² per edge");
      rows_total += rows[e];
      gains_total += rows[e] * rows[e];
      values_total += counts[e];
      if (gains_total > kMaxInt || values_total > kMaxInt) throw SizeError("edges: more gains or parameters than the loop's int holds");
    }
    R_size = static_cast<int>(rows_total);
    gains_all = CMapV(data_of(o.gains, gains_total, "edges.gains (Σ m_e²)"), gains_total);
    const double *values = data_of(o.parameters, values_total, "edges.parameters (Σ of parameter_counts)");
    const std::int64_t *wrap = indices_of(o.wrap, rows_total, "edges.wrap (Σ m_e)");
    edges.resize(E);
    for (int e = 0, r = 0, g = 0, v = 0; e < E; ++e) {
      EdgeModel &edge = edges[e];
      edge.i = static_cast<int>(ei[e]);
      edge.j = static_cast<int>(ej[e]);
      edge.m = static_cast<int>(rows[e]);
      if (ei[e] < 0 || ei[e] >= N || ej[e] < 0 || ej[e] >= N) throw std::invalid_argument("edge endpoint out of range");
      edge.kind = &edge_kind(o.kinds[e]);
      edge.sync = dynamic_cast<const JointSync *>(edge.kind) != nullptr;  // (the fast path's: J = ±I, never formed)
      if (edge.sync && (layout.rooted[edge.i] || layout.rooted[edge.j]))
        throw std::invalid_argument("joint_sync: between robots without a root only (a root's rows are a pose on the group)");
      edge.parameters = edge.kind->parse(values + v, static_cast<int>(counts[e]), edge.m, layout.n[edge.i], layout.n[edge.j]);
      edge.r = r;
      new (&edge.K) CMapM(gains_all.data() + g, edge.m, edge.m);  // (placement new re-points a Map)
      for (int row = 0; row < edge.m; ++row)
        if (wrap[r + row]) {
          if (!edge.kind->wraps()) throw std::invalid_argument("edges.wrap: only joint-synchronisation rows wrap");
          edge.wrap.push_back(row);
        }
      edge.frame[0] = static_cast<int>(fi[e]);
      edge.frame[1] = static_cast<int>(fj[e]);
      if (edge.kind->has_frames())
        for (int side = 0; side < 2; ++side) {
          const int robot = side == 0 ? edge.i : edge.j;
          if (edge.frame[side] < 0 || edge.frame[side] >= this->robot(robot).nframes())
            throw std::invalid_argument("frame_i, frame_j: frames of the robots' models (Dynamics.add_frame)");
          frame_ends.push_back({robot, e, side});
        }
      r += edge.m;
      g += edge.m * edge.m;
      v += static_cast<int>(counts[e]);
    }
    slots();
    std::stable_sort(frame_ends.begin(), frame_ends.end(), [](const FrameEnd &a, const FrameEnd &b) { return a.robot < b.robot; });
    for (int at = 0, begin = 0; at <= static_cast<int>(frame_ends.size()); ++at)
      if (at == static_cast<int>(frame_ends.size()) || frame_ends[at].robot != frame_ends[begin].robot) {
        if (at > begin) frame_groups.emplace_back(begin, at);
        begin = at;
      }
  }

  // The slot order (see `hot`), the incidences and each robot's range of later edges.
  void slots() {
    const int N = layout.N;
    std::vector<int> order(E);
    for (int e = 0; e < E; ++e) order[e] = e;
    std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
      const EdgeModel &x = edges[a], &y = edges[b];
      return std::make_pair(std::max(x.i, x.j), std::min(x.i, x.j)) < std::make_pair(std::max(y.i, y.j), std::min(y.i, y.j));
    });
    zeros(offset_slot, R_size);
    zeros(gains_slot, gains_all.size());
    slot_of_edge.assign(E, 0);
    for (int t = 0, at = 0, g = 0; t < E; ++t) {
      EdgeModel &edge = edges[order[t]];
      slot_of_edge[order[t]] = t;
      edge.s = at;
      if (edge.sync)
        offset_slot.segment(at, edge.m) = static_cast<const JointSyncParameters &>(*edge.parameters).offset;
      gains_slot.segment(g, edge.m * edge.m) = CMapV(edge.K.data(), edge.m * edge.m);
      hot.push_back({edge.i, edge.j, edge.m, edge.r, at, g, order[t], edge.sync, !edge.wrap.empty()});
      at += edge.m;
      g += edge.m * edge.m;
    }
    later_at.assign(N + 1, 0);
    for (const EdgeHot &h : hot) ++later_at[std::max(h.i, h.j) + 1];
    for (int r = 0; r < N; ++r) later_at[r + 1] += later_at[r];
    // each robot's edges in edge order (the reference sums them in that order)
    std::vector<std::vector<std::pair<int, int>>> by_robot(N);
    for (int e = 0; e < E; ++e) {
      by_robot[edges[e].i].push_back({e, 0});
      by_robot[edges[e].j].push_back({e, 1});
    }
    for (int i = 0; i < N; ++i) {
      incidence_at.push_back(static_cast<int>(incidence.size()));
      for (const auto &[e, side] : by_robot[i]) incidence.push_back({e, edges[e].s, side, edges[e].sync});
    }
    incidence_at.push_back(static_cast<int>(incidence.size()));
  }

  void law(const LawOptions &o) {
    const int N = layout.N, nL = layout.n[0];
    tracking = o.tracking;
    delayed = o.delayed;
    if (!tracking) {
      stiffness = CMapM(data_of(o.leader_stiffness, nL * nL, "leader_stiffness (n_L, n_L)"), nL, nL);
      return;
    }
    mu = o.pinv_damping;
    posture_gain = o.posture_gain;
    singularity_threshold = o.singularity_threshold;
    singularity_damping = o.singularity_damping;
    lam = CMapM(data_of(o.lam, nL * nL, "lam (n_L, n_L)"), nL, nL);
    beta = CMapV(data_of(o.beta, N, "beta (N,)"), N);
    epsilon = CMapV(data_of(o.epsilon, N, "epsilon (N,)"), N);
    const std::int64_t *p = indices_of(o.parent, N - 1, "parent: one per follower");
    const std::int64_t *pe = indices_of(o.parent_edge, N - 1, "parent_edge: one per follower");
    parent.assign(p, p + N - 1);
    parent_edge.assign(pe, pe + N - 1);
    for (int f = 0; f < N - 1; ++f) {  // a parent comes before its child (compiled.py: depth-first)
      const int i = f + 1;
      if (parent[f] < 0 || parent[f] > f || parent_edge[f] < 0 || parent_edge[f] >= E)
        throw std::invalid_argument("parent: each robot must come after its parent");
      const EdgeModel &edge = edges[parent_edge[f]];
      if (!((edge.i == i && edge.j == parent[f]) || (edge.j == i && edge.i == parent[f])))
        throw std::invalid_argument("parent_edge: must join the robot and its parent");
      parent_hot.push_back({edge.i == i ? 0 : 1, edge.s, edge.sync});
    }
    posture = CMapV(data_of(o.postures, layout.Mq, "postures (Mq,)"), layout.Mq);
    // a follower with a task-space parent edge: the thread's small scratch, or a dynamic one of its own
    scratch_kind.assign(N, DYNAMIC_SCRATCH);
    scratch_at.assign(N, -1);
    for (int i = 1; i < N; ++i) {
      const EdgeModel &edge = edges[parent_edge[i - 1]];
      if (edge.sync) continue;
      const int n = layout.n[i], nl = layout.n[parent[i - 1]];
      const bool small = edge.m <= kSmall && n <= kSmall && nl <= kSmall;
      if (small && edge.m == 3 && n >= 3 && nl >= 3) {
        scratch_kind[i] = ROWS3_SCRATCH;
      } else if (small) {
        scratch_kind[i] = SMALL_SCRATCH;
      } else {
        scratch_at[i] = static_cast<int>(scratch_sizes.size());
        scratch_sizes.push_back({edge.m, n, nl});
      }
    }
  }

  void plant(const PlantOptions &o) {
    dt = o.control_period;
    h = o.step;
    if (o.substeps < 1) throw std::invalid_argument("substeps: at least 1");
    substeps = o.substeps;
    rk4 = o.rk4;
    saturate = o.saturate;
    state_limit = o.state_limit;
    const int M = layout.M;
    friction = o.viscous.size() != 0;
    if (friction) {
      Fv = CMapV(data_of(o.viscous, M, "viscous (M,)"), M);
      Fc = CMapV(data_of(o.coulomb, M, "coulomb (M,)"), M);
    }
    plant_lanes = plan_lanes(plant_model, o.lanes);
    law_lanes = plan_lanes(robot_model, o.lanes);
  }

  void world(const WorldOptions &o) {
    if (o.message_delay.size() == 0 && o.state_delay.size() == 0) {  // the law's own
      message_delay.assign(E, delayed ? 1 : 0);
      state_delay.assign(E, 0);
    } else {
      const std::int64_t *dm = indices_of(o.message_delay, E, "message_delay: one per edge");
      const std::int64_t *ds = indices_of(o.state_delay, E, "state_delay: one per edge");
      message_delay.assign(dm, dm + E);
      state_delay.assign(ds, ds + E);
      for (int e = 0; e < E; ++e)
        if (message_delay[e] < 0 || state_delay[e] < 0) throw std::invalid_argument("delays: >= 0 samples");
    }
    all_delayed = E > 0;
    for (int e = 0; e < E; ++e) all_delayed = all_delayed && message_delay[e] >= 1;
    if (o.message_delay.size() == 0 && o.state_delay.size() == 0) all_delayed = delayed;
    sensing = o.sensing;
    if (sensing) q_resolution = CMapV(data_of(o.q_resolution, layout.Mq, "q_resolution (Mq,)"), layout.Mq);
    networked = o.networked;
  }

  LanePlan plan_lanes(const std::vector<int> &models, bool use) const {
    LanePlan plan;
    std::vector<std::pair<const void *, std::vector<int>>> groups;
    for (int i = 0; i < layout.N; ++i) {
      const Dynamics &model = *distinct[models[i]];
      if (!use || model.lanes() != 4) {
        plan.single.push_back(i);
        continue;
      }
      auto group = std::find_if(groups.begin(), groups.end(), [&](const auto &g) { return g.first == model.library(); });
      if (group == groups.end()) groups.emplace_back(model.library(), std::vector<int>{i}); else group->second.push_back(i);
    }
    for (const auto &[library, robots] : groups) {
      plan.groups.push_back(robots);
      for (std::size_t at = 0; at < robots.size(); at += 4) {
        Chunk chunk{};
        chunk.count = static_cast<int>(std::min<std::size_t>(4, robots.size() - at));
        for (int l = 0; l < 4; ++l) chunk.robot[l] = robots[at + std::min(l, chunk.count - 1)];
        plan.chunks.push_back(chunk);
      }
    }
    return plan;
  }
};

}  // namespace formation
