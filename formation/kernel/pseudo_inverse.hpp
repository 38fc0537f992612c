// The damped pseudo-inverse of a follower's parent-edge Jacobian, its rate and the singularity test
// (formation/linalg.py's damped_pseudo_inverse and its rate), applied to vectors, never formed: what
// the task-space propagation (propagation.hpp) works in.
#pragma once

#include "common.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>

#include <algorithm>

namespace formation {

// What a follower's task-space propagation (eq. 32/46, posture task) works in, sized once
// for its parent edge (m rows), its own n and its parent's n_l joints: nothing is allocated per
// sample. MJ: the Jacobians' type (m × n), MG: the Gram matrix's, VM, VN, VG: vectors of m, n
// (or n_l) and G's size; dynamic (Scratch), at most 7 (SmallScratch) or 3 rows (Rows3Scratch).
template <typename MJ, typename MG, typename VM, typename VN, typename VG>
struct ScratchOf {
  MJ J, Jd, Jl, Jld;  // the parent edge's Jacobians: of this robot's joints and of its parent's, and their rates
  MG gram, gram_rate, gram_plain, inverse;  // G (damped), Ġ, G undamped, G⁻¹: m × m (wide J) or n × n (tall)
  VM df, dfdot, y, yd;
  VN w, wdot, z, zdot, posture_v, posture_a, p1, p2;
  VG g1, g2, g3;  // the products' intermediates of G's size
  Eigen::PartialPivLU<MG> lu;
  Eigen::SelfAdjointEigenSolver<MG> eigen;
  Eigen::LLT<MG> llt;
  int sized[3] = {-1, -1, -1};  // (m, n, n_l) of the last size()
  void fit(int m, int n, int nl) {  // size(m, n, nl) unless already so
    if (m != sized[0] || n != sized[1] || nl != sized[2]) size(m, n, nl);
  }
  void size(int m, int n, int nl) {
    sized[0] = m, sized[1] = n, sized[2] = nl;
    const int g = m <= n ? m : n;  // J Jᵀ (m × m) for a wide or square J, Jᵀ J (n × n) for a tall one
    for (MJ *x : {&J, &Jd}) zeros(*x, m, n);
    for (MJ *x : {&Jl, &Jld}) zeros(*x, m, nl);
    for (MG *x : {&gram, &gram_rate, &gram_plain, &inverse}) zeros(*x, g, g);
    for (VM *x : {&df, &dfdot, &y, &yd}) zeros(*x, m);
    for (VN *x : {&w, &wdot}) zeros(*x, nl);
    for (VN *x : {&z, &zdot, &posture_v, &posture_a, &p1, &p2}) zeros(*x, n);
    for (VG *x : {&g1, &g2, &g3}) zeros(*x, g);
    // the solvers' storage of G's size, allocated here rather than in the loop (a solver built by
    // Eigen's size constructor and then assigned would copy its unset status: undefined behaviour)
    const MG identity = MG::Identity(g, g);
    lu.compute(identity);
    eigen.compute(identity, Eigen::EigenvaluesOnly);
    llt.compute(identity);
  }
};
// At most 7 × 7, stored inline: Eigen then multiplies them with coefficient loops (its small-
// product mode, below 8) instead of its blocked GEMM/GEMV kernels, whose dispatch cost more than
// the arithmetic at 3 × 7 (a task-space follower's propagation dominated a loop of three arms).
using SmallMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, 7, 7>;
using SmallVec = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, 7, 1>;
using Scratch = ScratchOf<Mat, Mat, Vec, Vec, Vec>;
using SmallScratch = ScratchOf<SmallMat, SmallMat, SmallVec, SmallVec, SmallVec>;
// The usual task-space edge: a frame's position (3 rows) on an arm of 3 to 7 joints. With the rows
// fixed, Eigen unrolls every product's inner loop over them and G, G⁻¹ are 3 × 3 (no loops).
using Rows3Mat = Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::ColMajor, 3, 7>;
using Rows3Scratch = ScratchOf<Rows3Mat, Eigen::Matrix3d, Eigen::Vector3d, SmallVec, Eigen::Vector3d>;

// w.inverse = w.gram⁻¹ (symmetric positive definite: damped): closed form up to 4 × 4 (Eigen's
// fixed-size inverse, no allocation or blocked LU at these sizes), else the LU.
template <typename S>
inline void invert(S &w) {
  if constexpr (std::decay_t<decltype(w.gram)>::RowsAtCompileTime == 3) {  // (Rows3Scratch)
    w.inverse = w.gram.inverse();
  } else {
    switch (w.gram.rows()) {
      case 1: w.inverse(0, 0) = 1.0 / w.gram(0, 0); return;
      case 2: w.inverse = Eigen::Matrix2d(w.gram).inverse(); return;
      case 3: w.inverse = Eigen::Matrix3d(w.gram).inverse(); return;
      case 4: w.inverse = Eigen::Matrix4d(w.gram).inverse(); return;
      default:
        w.lu.compute(w.gram);
        w.inverse = w.lu.inverse();
    }
  }
}


// The damped Gram matrix of J = w.J, its inverse and its rate (formation/linalg.py's damped
// pseudo-inverse): wide or square J (m ≤ n): G = J Jᵀ + μ² I, J⁺ = Jᵀ G⁻¹; tall: G = Jᵀ J + μ² I,
// J⁺ = G⁻¹ Jᵀ; Ġ along J̇ = w.Jd. With eps > 0 and extra > 0 the damping grows where σ_min(J) < eps
// (linalg.py's singularity_robust_damping, Nakamura & Hanafusa 1986, Chiaverini 1997):
// μ² = μ₀² + μ_s² (1 − λ/ε²)², λ = σ_min² the Gram matrix's smallest eigenvalue, u its eigenvector,
// and Ġ gains d(μ²)/dt I = −2 μ_s² (1 − λ/ε²) (uᵀ Ġ u)/ε² I. Above eps: one small Cholesky.
template <typename S>
inline void damped_gram(S &w, bool wide, double mu, double eps = 0.0, double extra = 0.0) {
  const auto &J = w.J, &Jd = w.Jd;
  if (wide) {
    w.gram.noalias() = J * J.transpose();
    w.gram_rate.noalias() = Jd * J.transpose();
    w.gram_rate.noalias() += J * Jd.transpose();
  } else {
    w.gram.noalias() = J.transpose() * J;
    w.gram_rate.noalias() = Jd.transpose() * J;
    w.gram_rate.noalias() += J.transpose() * Jd;
  }
  double mu2 = mu * mu;
  if (eps > 0.0 && extra > 0.0) {
    const double eps2 = eps * eps;
    w.gram_plain = w.gram;
    w.gram_plain.diagonal().array() -= eps2;
    w.llt.compute(w.gram_plain);
    if (w.llt.info() != Eigen::Success) {  // σ_min < ε (or on it)
      w.eigen.compute(w.gram, Eigen::ComputeEigenvectors);
      const double smallest = std::max(w.eigen.eigenvalues()(0), 0.0);
      if (smallest < eps2) {
        const auto u = w.eigen.eigenvectors().col(0);
        const double gap = 1.0 - smallest / eps2;
        mu2 += extra * extra * gap * gap;
        const double rate = -2.0 * extra * extra * gap * u.dot(w.gram_rate * u) / eps2;
        w.gram_rate.diagonal().array() += rate;
      }
    }
  }
  w.gram.diagonal().array() += mu2;
  invert(w);
}
// out = J⁺ x (x: m, out: n): Jᵀ (G⁻¹ x) for a wide J, G⁻¹ (Jᵀ x) for a tall one.
template <typename S, typename X, typename O>
inline void apply_pinv(S &w, const X &x, O &out, bool wide) {
  if (wide) {
    w.g1.noalias() = w.inverse * x;
    out.noalias() = w.J.transpose() * w.g1;
  } else {
    w.g1.noalias() = w.J.transpose() * x;
    out.noalias() = w.inverse * w.g1;
  }
}
// out = (d/dt J⁺) x: J̇ᵀ G⁻¹ x − Jᵀ G⁻¹ Ġ G⁻¹ x (wide), G⁻¹ J̇ᵀ x − G⁻¹ Ġ G⁻¹ Jᵀ x (tall).
template <typename S, typename X, typename O>
inline void apply_pinv_rate(S &w, const X &x, O &out, bool wide) {
  if (wide) {
    w.g1.noalias() = w.inverse * x;
    w.g2.noalias() = w.gram_rate * w.g1;
    w.g3.noalias() = w.inverse * w.g2;
    out.noalias() = w.Jd.transpose() * w.g1;
    out.noalias() -= w.J.transpose() * w.g3;
  } else {
    w.g1.noalias() = w.J.transpose() * x;
    w.g2.noalias() = w.inverse * w.g1;
    w.g3.noalias() = w.gram_rate * w.g2;
    w.g1.noalias() = w.Jd.transpose() * x;
    w.g1 -= w.g3;
    out.noalias() = w.inverse * w.g1;
  }
}

// Whether J = w.J's smallest singular value is below `threshold` (then `sigma` is it). σ_min ≥
// threshold ⇔ Gram − threshold² I is positive definite: one small Cholesky per call, the
// eigenvalue only when that fails (near a singularity).
template <typename S>
inline bool singular(S &w, bool wide, double threshold, double &sigma) {
  const auto &J = w.J;
  if (wide) w.gram_plain.noalias() = J * J.transpose(); else w.gram_plain.noalias() = J.transpose() * J;
  const double t2 = threshold * threshold;
  w.gram_plain.diagonal().array() -= t2;
  w.llt.compute(w.gram_plain);
  if (w.llt.info() == Eigen::Success) return false;
  w.gram_plain.diagonal().array() += t2;
  const double smallest = w.eigen.compute(w.gram_plain, Eigen::EigenvaluesOnly).eigenvalues()(0);
  sigma = std::sqrt(std::max(smallest, 0.0));
  return sigma < threshold;
}

}  // namespace formation
