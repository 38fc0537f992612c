// Where each robot's coordinates are in the loop's flat arrays: the one place of the state's layout.
//
// Robots are in the loop's order (formation/compiled.py: the graph's depth-first order); robot i
// has nq_i configuration coordinates at offset oq_i and n_i velocity coordinates at offset o_i, in
// X = [q_1 … q_N, q̇_1 … q̇_N] (Mq + M, Mq = Σ nq_i, M = Σ n_i). For a fixed-base arm nq_i = n_i;
// a planar root adds one coordinate (x, y, cos θ, sin θ for 3 velocities), a free flyer one
// (x, y, z and a unit quaternion for 6). Everything per velocity coordinate (U, the sums, the
// messages, the references, the noise) uses the offsets o_i. The loop reaches q only through q_of.
#pragma once

#include <algorithm>
#include <vector>

namespace formation {

struct StateLayout {
  int N = 0;        // robots
  int M = 0;        // Σ n_i: velocity coordinates
  int Mq = 0;       // Σ nq_i: configuration coordinates (M for a team of arms)
  int largest = 0;  // max n_i
  std::vector<int> n, o;    // per robot: its velocity coordinates and their offset
  std::vector<int> nq, oq;  // per robot: its configuration coordinates and their offset in the q half
  std::vector<char> rooted;  // per robot: a moving root (nq ≠ nv; its q is on a Lie group)

  void add(int configuration, int velocities, bool root) {
    n.push_back(velocities);
    o.push_back(M);
    nq.push_back(configuration);
    oq.push_back(Mq);
    rooted.push_back(root ? 1 : 0);
    M += velocities;
    Mq += configuration;
    ++N;
    largest = std::max(largest, velocities);
  }
  // the size of a state [q; q̇]
  int state_size() const { return Mq + M; }
  bool any_root() const { return std::any_of(rooted.begin(), rooted.end(), [](char c) { return c != 0; }); }
  // robot i's q and q̇ in a state [q; q̇] (Mq + M), and its entries of a velocity-space array (M)
  template <typename T>
  T *q_of(T *X, int i) const { return X + oq[i]; }
  template <typename T>
  T *v_of(T *X, int i) const { return X + Mq + o[i]; }
  template <typename T>
  T *at(T *array, int i) const { return array + o[i]; }
};

}  // namespace formation
