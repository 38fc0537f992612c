// Where each robot's coordinates are in the loop's flat arrays: the one place of the state's layout.
//
// Robots are in the loop's order (formation/compiled.py: the graph's depth-first order); robot i
// has n_i joints at offset o_i of X = [q_1 … q_N, q̇_1 … q̇_N] (2 M, M = Σ n_i) and of the torques
// U (M). Everything per joint in velocity space (U, the sums, the messages, the references) uses
// the same offsets. A robot with a moving root (configuration size nq ≠ velocity size nv) makes
// the q half its own offsets and size here; the loop reaches q only through q_of and the sizes below.
#pragma once

#include <algorithm>
#include <vector>

namespace formation {

struct StateLayout {
  int N = 0;        // robots
  int M = 0;        // Σ n_i: coordinates of each half of X
  int largest = 0;  // max n_i
  std::vector<int> n, o;  // per robot: its joints and their offset in each half

  void add(int joints) {
    n.push_back(joints);
    o.push_back(M);
    M += joints;
    ++N;
    largest = std::max(largest, joints);
  }
  // robot i's q and q̇ in a state [q; q̇] (2 M), and its entries of a velocity-space array (M)
  template <typename T>
  T *q_of(T *X, int i) const { return X + o[i]; }
  template <typename T>
  T *v_of(T *X, int i) const { return X + M + o[i]; }
  template <typename T>
  T *at(T *array, int i) const { return array + o[i]; }
};

}  // namespace formation
