// The compiled sample loop of formation's fast path (module ``formation._native``).
//
// It runs exactly the closed loop of formation/fast.py (same control laws, same
// polarised RNEA for H q̈_r + C(q, q̇) q̇_r + G, same zero-order hold and RK4 /
// semi-implicit Euler plant) with Pinocchio's own templated algorithms, compiled
// header-only against Eigen: there is no link to libpinocchio, so the runtime
// Pinocchio version does not matter. Python builds the models from its pin.Model
// (formation/native.py), owns every array, and formats the messages; this file
// only loops. Why compiled: at five 2-DOF arms one batched Pinocchio call from
// Python costs more than the whole robot-step (benchmarks/README.md).
//
// Array layouts are those of formation/fast.py: robots in the graph's breadth-first
// order, X = [q; q̇] of shape (2, N, n), U (N, n), residuals R (E, n).

// Pinocchio's joint variant needs these (its CMake targets set them). The relaxed get
// lets Pinocchio look for mimic joints in a variant that has none (it finds none).
#define BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS
#define BOOST_MPL_LIMIT_LIST_SIZE 30
#define BOOST_MPL_LIMIT_VECTOR_SIZE 30
#define BOOST_FUSION_INVOKE_MAX_ARITY 12
#define BOOST_VARIANT_USE_RELAXED_GET_BY_DEFAULT

#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/crba.hpp>

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <chrono>
#include <cmath>
#include <memory>
#include <stdexcept>
#include <utility>
#include <string>
#include <vector>

namespace py = pybind11;
namespace pin = pinocchio;

using Vec = Eigen::VectorXd;
using Mat = Eigen::MatrixXd;
using MapV = Eigen::Map<Eigen::VectorXd>;
using CMapV = Eigen::Map<const Eigen::VectorXd>;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using CMapM = Eigen::Map<const RowMat>;
using Array = py::array_t<double, py::array::c_style | py::array::forcecast>;
using IndexArray = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>;

// Only the joints a fixed-base arm with nq = nv has: a variant of 8 types instead of
// Pinocchio's 25 compiles several times faster and dispatches a little faster.
template<typename _Scalar, int _Options>
struct JointCollectionArmTpl {
  typedef _Scalar Scalar;
  static constexpr int Options = _Options;
  typedef pin::JointModelRevoluteTpl<Scalar, Options, 0> JointModelRX;
  typedef pin::JointModelRevoluteTpl<Scalar, Options, 1> JointModelRY;
  typedef pin::JointModelRevoluteTpl<Scalar, Options, 2> JointModelRZ;
  typedef pin::JointModelRevoluteUnalignedTpl<Scalar, Options> JointModelRevoluteUnaligned;
  typedef pin::JointModelPrismaticTpl<Scalar, Options, 0> JointModelPX;
  typedef pin::JointModelPrismaticTpl<Scalar, Options, 1> JointModelPY;
  typedef pin::JointModelPrismaticTpl<Scalar, Options, 2> JointModelPZ;
  typedef pin::JointModelPrismaticUnalignedTpl<Scalar, Options> JointModelPrismaticUnaligned;
  typedef boost::variant<JointModelRX, JointModelRY, JointModelRZ, JointModelRevoluteUnaligned, JointModelPX,
                         JointModelPY, JointModelPZ, JointModelPrismaticUnaligned>
      JointModelVariant;
  typedef pin::JointDataRevoluteTpl<Scalar, Options, 0> JointDataRX;
  typedef pin::JointDataRevoluteTpl<Scalar, Options, 1> JointDataRY;
  typedef pin::JointDataRevoluteTpl<Scalar, Options, 2> JointDataRZ;
  typedef pin::JointDataRevoluteUnalignedTpl<Scalar, Options> JointDataRevoluteUnaligned;
  typedef pin::JointDataPrismaticTpl<Scalar, Options, 0> JointDataPX;
  typedef pin::JointDataPrismaticTpl<Scalar, Options, 1> JointDataPY;
  typedef pin::JointDataPrismaticTpl<Scalar, Options, 2> JointDataPZ;
  typedef pin::JointDataPrismaticUnalignedTpl<Scalar, Options> JointDataPrismaticUnaligned;
  typedef boost::variant<JointDataRX, JointDataRY, JointDataRZ, JointDataRevoluteUnaligned, JointDataPX, JointDataPY,
                         JointDataPZ, JointDataPrismaticUnaligned>
      JointDataVariant;
};
using ArmModel = pin::ModelTpl<double, 0, JointCollectionArmTpl>;
using ArmData = pin::DataTpl<double, 0, JointCollectionArmTpl>;
using ArmJoint = pin::JointModelTpl<double, 0, JointCollectionArmTpl>;

namespace {

// Joint kinds, as formation/native.py encodes pin.Model.joints[j].shortname().
enum JointKind { RX = 0, RY, RZ, REVOLUTE_UNALIGNED, PX, PY, PZ, PRISMATIC_UNALIGNED };

const double *data_of(const Array &a, py::ssize_t size, const char *name) {
  if (a.size() != size)
    throw std::invalid_argument(std::string(name) + ": expected " + std::to_string(size) +
                                " values, got " + std::to_string(a.size()));
  return a.data();
}

double *mutable_data_of(Array &a, py::ssize_t size, const char *name) {
  if (a.size() != size)
    throw std::invalid_argument(std::string(name) + ": expected " + std::to_string(size) +
                                " values, got " + std::to_string(a.size()));
  return a.mutable_data();
}

}  // namespace

// One robot's rigid-body model (a pinocchio::Model rebuilt joint by joint) and its Data.
//
// ``signs`` (±1 per joint) reparametrises joints exactly: Pinocchio's URDF parser makes
// an axis like (0, -1, 0) a generic RevoluteUnaligned joint; Python passes it as RY with
// sign −1, i.e. q_internal = −q, which is exact in floating point and cheaper to compute.
class Dynamics {
 public:
  Dynamics(const std::vector<int> &kinds, const std::vector<int> &parents, const Array &placements,
           const Array &axes, const Array &masses, const Array &levers, const Array &rotational_inertias,
           const Array &armature, const Array &gravity, const Array &signs) {
    const auto J = static_cast<py::ssize_t>(kinds.size());
    if (static_cast<py::ssize_t>(parents.size()) != J) throw std::invalid_argument("parents: one per joint");
    const double *T = data_of(placements, 16 * J, "placements (J, 4, 4)");
    const double *ax = data_of(axes, 3 * J, "axes (J, 3)");
    const double *m = data_of(masses, J, "masses (J,)");
    const double *c = data_of(levers, 3 * J, "levers (J, 3)");
    const double *I = data_of(rotational_inertias, 9 * J, "rotational_inertias (J, 3, 3)");
    for (py::ssize_t j = 0; j < J; ++j) {
      const CMapM Tj(T + 16 * j, 4, 4);
      const pin::SE3 placement(Eigen::Matrix3d(Tj.topLeftCorner<3, 3>()), Eigen::Vector3d(Tj.topRightCorner<3, 1>()));
      const Eigen::Vector3d axis(ax[3 * j], ax[3 * j + 1], ax[3 * j + 2]);
      const std::string name = "joint_" + std::to_string(j + 1);
      const auto parent = static_cast<pin::JointIndex>(parents[j]);
      if (parent > static_cast<pin::JointIndex>(j))
        throw std::invalid_argument("parents: joint " + std::to_string(j + 1) + " has a later parent");
      ArmJoint joint;
      switch (kinds[j]) {
        case RX: joint = pin::JointModelRX(); break;
        case RY: joint = pin::JointModelRY(); break;
        case RZ: joint = pin::JointModelRZ(); break;
        case REVOLUTE_UNALIGNED: joint = pin::JointModelRevoluteUnaligned(axis); break;
        case PX: joint = pin::JointModelPX(); break;
        case PY: joint = pin::JointModelPY(); break;
        case PZ: joint = pin::JointModelPZ(); break;
        case PRISMATIC_UNALIGNED: joint = pin::JointModelPrismaticUnaligned(axis); break;
        default: throw std::invalid_argument("joint kind " + std::to_string(kinds[j]) + " is not supported");
      }
      const pin::JointIndex id = model_.addJoint(parent, joint, placement, name);
      const CMapM Ij(I + 9 * j, 3, 3);
      const pin::Inertia inertia(m[j], Eigen::Vector3d(c[3 * j], c[3 * j + 1], c[3 * j + 2]),
                                 pin::Symmetric3(Eigen::Matrix3d(Ij)));
      model_.appendBodyToJoint(id, inertia, pin::SE3::Identity());
    }
    const double *arm = data_of(armature, model_.nv, "armature (nv,)");
    model_.armature = CMapV(arm, model_.nv);
    const double *g = data_of(gravity, 3, "gravity (3,)");
    model_.gravity.linear(Eigen::Vector3d(g[0], g[1], g[2]));
    model_.gravity.angular().setZero();
    sign_ = CMapV(data_of(signs, model_.nv, "signs (nv,)"), model_.nv);
    flipped_ = (sign_.array() != 1.0).any();
    for (Vec *w : {&qs_, &vs_, &as_, &out_}) w->setZero(model_.nv);
    data_ = std::make_unique<ArmData>(model_);
  }

  // A copy with its own Data: each Kernel clones the models it uses, so that kernels may
  // run at the same time on different threads (the GIL is released while they run).
  Dynamics(const Dynamics &other)
      : model_(other.model_), data_(std::make_unique<ArmData>(other.model_)), sign_(other.sign_), qs_(other.qs_),
        vs_(other.vs_), as_(other.as_), out_(other.out_), flipped_(other.flipped_) {}
  Dynamics &operator=(const Dynamics &) = delete;

  int nv() const { return model_.nv; }
  int nq() const { return model_.nq; }

  // τ = H a + C(q, v) v + G  (with the signs: S rnea(S q, S v, S a))
  const Vec &rnea(const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v, const Eigen::Ref<const Vec> &a) {
    if (!flipped_) return pin::rnea(model_, *data_, q, v, a);
    qs_ = sign_.cwiseProduct(q);
    vs_ = sign_.cwiseProduct(v);
    as_ = sign_.cwiseProduct(a);
    out_ = sign_.cwiseProduct(pin::rnea(model_, *data_, qs_, vs_, as_));
    return out_;
  }
  // q̈ = H⁻¹ (τ − C q̇ − G), WORLD convention as pin.abaInParallel (faster than LOCAL)
  const Vec &aba(const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v, const Eigen::Ref<const Vec> &tau) {
    if (!flipped_) return pin::aba(model_, *data_, q, v, tau, pin::Convention::WORLD);
    qs_ = sign_.cwiseProduct(q);
    vs_ = sign_.cwiseProduct(v);
    as_ = sign_.cwiseProduct(tau);
    out_ = sign_.cwiseProduct(pin::aba(model_, *data_, qs_, vs_, as_, pin::Convention::WORLD));
    return out_;
  }
  Mat mass_matrix(const Eigen::Ref<const Vec> &q) {
    qs_ = sign_.cwiseProduct(q);
    pin::crba(model_, *data_, qs_);
    Mat H = data_->M;
    H.triangularView<Eigen::StrictlyLower>() = H.transpose().triangularView<Eigen::StrictlyLower>();
    return sign_.asDiagonal() * H * sign_.asDiagonal();
  }

 private:
  ArmModel model_;
  std::unique_ptr<ArmData> data_;
  Vec sign_, qs_, vs_, as_, out_;
  bool flipped_ = false;
};

// The whole closed loop of one formation; see formation/native.py for the Python side.
class Kernel {
 public:
  enum Status { OK = 0, BAD_TORQUE = 1, BAD_STATE = 2 };

  Kernel(std::vector<std::shared_ptr<Dynamics>> robots, int n, const IndexArray &edge_i, const IndexArray &edge_j,
         const Array &offsets, const Array &edge_gains, const Array &damping, bool tracking, bool delayed,
         const Array &leader_stiffness, const Array &lam, const Array &beta, const IndexArray &parent,
         const IndexArray &parent_edge, const Array &eps_parent, double mu_scale, double control_period, double step,
         int substeps, bool rk4, bool saturate, const Array &effort_limit, double state_limit)
      : robots_(clone(robots)), N_(static_cast<int>(robots_.size())), n_(n), E_(static_cast<int>(edge_i.size())),
        tracking_(tracking), delayed_(delayed), mu_scale_(mu_scale), dt_(control_period), h_(step),
        substeps_(substeps), rk4_(rk4), saturate_(saturate), state_limit_(state_limit) {
    for (const auto &robot : robots_)
      if (robot->nv() != n_ || robot->nq() != n_) throw std::invalid_argument("every robot needs nq = nv = n");
    if (static_cast<int>(edge_j.size()) != E_) throw std::invalid_argument("edge_j: one per edge");
    ei_.assign(edge_i.data(), edge_i.data() + E_);
    ej_.assign(edge_j.data(), edge_j.data() + E_);
    for (int e = 0; e < E_; ++e)
      if (ei_[e] < 0 || ei_[e] >= N_ || ej_[e] < 0 || ej_[e] >= N_) throw std::invalid_argument("edge endpoint out of range");
    offsets_ = CMapM(data_of(offsets, E_ * n_, "offsets (E, n)"), E_, n_);
    const double *K = data_of(edge_gains, E_ * n_ * n_, "edge_gains (E, n, n)");
    const double *B = data_of(damping, N_ * n_ * n_, "damping (N, n, n)");
    const double *lim = data_of(effort_limit, N_ * n_, "effort_limit (N, n)");
    for (int e = 0; e < E_; ++e) K_.emplace_back(CMapM(K + e * n_ * n_, n_, n_));
    for (int i = 0; i < N_; ++i) {
      B_.emplace_back(CMapM(B + i * n_ * n_, n_, n_));
      limit_.emplace_back(CMapV(lim + i * n_, n_));
    }
    // Each robot's edges in edge order (the reference sums them in that order): (edge, ±1).
    incidence_.resize(N_);
    for (int e = 0; e < E_; ++e) {
      incidence_[ei_[e]].push_back({e, 1.0});
      incidence_[ej_[e]].push_back({e, -1.0});
    }
    if (tracking_) {
      lam_ = CMapM(data_of(lam, n_ * n_, "lam (n, n)"), n_, n_);
      beta_ = CMapV(data_of(beta, N_, "beta (N,)"), N_);
      if (parent.size() != N_ - 1 || parent_edge.size() != N_ - 1) throw std::invalid_argument("parent: one per follower");
      parent_.assign(parent.data(), parent.data() + N_ - 1);
      parent_edge_.assign(parent_edge.data(), parent_edge.data() + N_ - 1);
      for (int f = 0; f < N_ - 1; ++f)  // breadth-first order: a parent comes before its child
        if (parent_[f] < 0 || parent_[f] > f || parent_edge_[f] < 0 || parent_edge_[f] >= E_)
          throw std::invalid_argument("parent: robots must be in breadth-first order");
      eps_parent_ = CMapV(data_of(eps_parent, N_ - 1, "eps_parent (N-1,)"), N_ - 1);
    } else {
      stiffness_ = CMapM(data_of(leader_stiffness, n_ * n_, "leader_stiffness (n, n)"), n_, n_);
    }
    const int M = N_ * n_;
    df_ = Mat::Zero(n_, E_);
    dfdot_ = Mat::Zero(n_, E_);
    kdf_ = Mat::Zero(n_, E_);
    sums_ = Mat::Zero(n_, 3 * N_);
    message_ = Mat::Zero(n_, 2 * N_);
    previous_ = Mat::Zero(n_, 2 * N_);
    (void)M;
    for (Vec *w : {&q0_, &v0_, &qs_, &v2_, &v3_, &v4_, &a1_, &a2_, &a3_, &a4_, &tmp_, &tmp2_, &tau_, &zero_,
                   &vel_, &acc_, &gravity_})
      w->setZero(n_);
  }

  // Bind the run's arrays (owned by Python, kept alive here): state, torques, residuals,
  // the leader's sampled reference (samples + 1, n) and the recording arrays.
  void start(Array X, Array U, Array R, Array ref_p, Array ref_v, Array ref_a, IndexArray rec_k, Array rec_X,
             Array rec_U, Array rec_R, Array rec_V, int record_every) {
    const int M = N_ * n_;
    X_ = mutable_data_of(X, 2 * M, "X (2, N, n)");
    U_ = mutable_data_of(U, M, "U (N, n)");
    R_ = mutable_data_of(R, E_ * n_, "R (E, n)");
    if (ref_p.size() % n_ != 0 || ref_v.size() != ref_p.size() || ref_a.size() != ref_p.size())
      throw std::invalid_argument("references: (samples + 1, n) each");
    ref_rows_ = ref_p.size() / n_;
    capacity_ = rec_k.size();
    ref_p_ = ref_p.data();
    ref_v_ = ref_v.data();
    ref_a_ = ref_a.data();
    rec_k_ = rec_k.mutable_data();
    rec_X_ = mutable_data_of(rec_X, capacity_ * 2 * M, "rec_X (capacity, 2, N, n)");
    rec_U_ = mutable_data_of(rec_U, capacity_ * M, "rec_U (capacity, N, n)");
    rec_R_ = mutable_data_of(rec_R, capacity_ * E_ * n_, "rec_R (capacity, E, n)");
    rec_V_ = tracking_ ? nullptr : mutable_data_of(rec_V, capacity_, "rec_V (capacity,)");
    every_ = record_every;
    count_ = 0;
    keep_ = py::make_tuple(X, U, R, ref_p, ref_v, ref_a, rec_k, rec_X, rec_U, rec_R, rec_V);
  }

  // Samples k_begin .. k_end-1: integrate into each sample (the first one only if
  // integrate_first), then compute and hold its torques and record it. Returns
  // (status, k): k is the last sample computed, or the one where the run diverged.
  // The GIL is released (other Python threads run meanwhile) and taken back every
  // 1024 samples to look for Ctrl-C, which raises KeyboardInterrupt with `count` samples kept.
  std::pair<int, long> run(long k_begin, long k_end, bool integrate_first) {
    if (X_ == nullptr) throw std::logic_error("Kernel.run before Kernel.start");
    if (k_begin < 0 || k_end > ref_rows_ || k_begin >= k_end) throw std::invalid_argument("run: bad sample range");
    py::gil_scoped_release release;
    for (long k = k_begin; k < k_end; ++k) {
      if (k > k_begin || integrate_first) {
        integrate();
        if (!state_ok()) return {BAD_STATE, k};
      }
      if (tracking_) control_tracking(k); else control_regulation(k);
      if (!hold()) return {BAD_TORQUE, k};
      if (k % every_ == 0) record(k);
      if ((k & 1023) == 1023) {
        py::gil_scoped_acquire acquire;
        if (PyErr_CheckSignals() != 0) throw py::error_already_set();
      }
    }
    return {OK, k_end - 1};
  }

  long count() const { return count_; }

 private:
  // This kernel's own copies of the models (robots that shared one still share one copy).
  static std::vector<std::shared_ptr<Dynamics>> clone(const std::vector<std::shared_ptr<Dynamics>> &robots) {
    std::vector<std::shared_ptr<Dynamics>> copies;
    std::vector<std::pair<const Dynamics *, std::shared_ptr<Dynamics>>> made;
    for (const auto &robot : robots) {
      if (!robot) throw std::invalid_argument("robots: None is not a model");
      std::shared_ptr<Dynamics> copy;
      for (const auto &[original, existing] : made)
        if (original == robot.get()) copy = existing;
      if (!copy) {
        copy = std::make_shared<Dynamics>(*robot);
        made.emplace_back(robot.get(), copy);
      }
      copies.push_back(copy);
    }
    return copies;
  }

  MapV q(int i) { return MapV(X_ + i * n_, n_); }
  MapV v(int i) { return MapV(X_ + N_ * n_ + i * n_, n_); }
  MapV u(int i) { return MapV(U_ + i * n_, n_); }

  // Δf_e = q_i − q_j − c_e (and ḟ_e = q̇_i − q̇_j, K_e Δf_e): joint synchronisation, J_ij = I, J_ji = −I.
  void edge_terms(bool rates) {
    for (int e = 0; e < E_; ++e) {
      df_.col(e) = q(ei_[e]) - q(ej_[e]) - offsets_.row(e).transpose();
      if (rates) dfdot_.col(e) = v(ei_[e]) - v(ej_[e]);
      kdf_.col(e).noalias() = K_[e] * df_.col(e);
      MapV(R_ + e * n_, n_) = df_.col(e);
    }
  }

  // Eq. 11: u_i = G_i − B_i q̇_i − Σ_j J_ijᵀ K_ij Δf_ij (− A_L Δq_L at the leader).
  void control_regulation(long k) {
    edge_terms(false);
    for (int i = 0; i < N_; ++i) {
      tmp_.setZero();
      for (const auto &[e, sign] : incidence_[i]) tmp_ += sign * kdf_.col(e);
      tau_ = robots_[i]->rnea(q(i), zero_, zero_);  // G(q)
      u(i).noalias() = tau_ - B_[i] * v(i);
      u(i) -= tmp_;
    }
    tmp2_ = q(0) - CMapV(ref_p_ + k * n_, n_);
    u(0).noalias() -= stiffness_ * tmp2_;
  }

  // Eqs. 28-35 (instant) and 46 (delayed), reduced for synchronisation edges as in fast.py.
  void control_tracking(long k) {
    edge_terms(true);
    for (int i = 0; i < N_; ++i) {
      auto S0 = sums_.col(3 * i), S1 = sums_.col(3 * i + 1), S2 = sums_.col(3 * i + 2);
      S0.setZero();
      S1.setZero();
      S2.setZero();
      for (const auto &[e, sign] : incidence_[i]) {
        S0 += sign * df_.col(e);
        S1 += sign * dfdot_.col(e);
        S2 += sign * kdf_.col(e);
      }
    }
    // The leader's message (eq. 28): [q̇_Lp, q̈_Lp] = [q̇_Ld, q̈_Ld] − λ [Δq_L, Δq̇_L].
    tmp_ = q(0) - CMapV(ref_p_ + k * n_, n_);
    tmp2_ = v(0) - CMapV(ref_v_ + k * n_, n_);
    message_.col(0) = CMapV(ref_v_ + k * n_, n_);
    message_.col(0).noalias() -= lam_ * tmp_;
    message_.col(1) = CMapV(ref_a_ + k * n_, n_);
    message_.col(1).noalias() -= lam_ * tmp2_;
    // Followers (eq. 32/46): q̇_ip = (q̇_lp + ε_i J_liᵀ Δf_il) / (1 + μ²), and its derivative.
    const Mat &source = (delayed_ && k > 0) ? previous_ : message_;
    for (int f = 0; f < N_ - 1; ++f) {
      const int i = f + 1, l = static_cast<int>(parent_[f]), e = static_cast<int>(parent_edge_[f]);
      message_.col(2 * i) = (source.col(2 * l) + eps_parent_[f] * df_.col(e)) * mu_scale_;
      message_.col(2 * i + 1) = (source.col(2 * l + 1) + eps_parent_[f] * dfdot_.col(e)) * mu_scale_;
    }
    constexpr double c1 = 1.25, c2 = -0.25;
    const double alpha = 1.0 / std::sqrt(5.0);
    for (int i = 0; i < N_; ++i) {
      // Nominal reference (eqs. 29, 33): [q̇_r, q̈_r] = [q̇_p, q̈_p] − β_i [J_iᵀΔf_i, d/dt J_iᵀΔf_i].
      vel_ = message_.col(2 * i) - beta_[i] * sums_.col(3 * i);
      acc_ = (message_.col(2 * i + 1) - beta_[i] * sums_.col(3 * i + 1)) / c1;  // q̈_r / c₁
      // u = H q̈_r + C(q, q̇) q̇_r + G − B s − K J_iᵀΔf_i (eqs. 30, 35); the first three
      // terms by polarisation: 5/4 rnea(q, (q̇ + q̇_r)/√5, 4 q̈_r/5) − 1/4 rnea(q, s, 0).
      tmp_ = v(i) - vel_;  // s
      tmp2_ = alpha * (v(i) + vel_);
      tau_ = c1 * robots_[i]->rnea(q(i), tmp2_, acc_);
      tau_ += c2 * robots_[i]->rnea(q(i), tmp_, zero_);
      u(i).noalias() = tau_ - B_[i] * tmp_;
      u(i) -= sums_.col(3 * i + 2);
    }
    previous_.swap(message_);
  }

  // Saturate every robot's torques at the effort limits (if asked), then check they are
  // all finite: Python then names the robot from the saturated torques, as the other paths.
  bool hold() {
    bool finite = true;
    for (int i = 0; i < N_; ++i) {
      auto ui = u(i);
      if (saturate_)  // comparisons keep NaN (as NumPy's minimum/maximum), so it is caught below
        for (int c = 0; c < n_; ++c) {
          const double lim = limit_[i][c];
          if (ui[c] > lim) ui[c] = lim; else if (ui[c] < -lim) ui[c] = -lim;
        }
      finite = finite && ui.allFinite();
    }
    return finite;
  }

  bool state_ok() {
    const MapV x(X_, 2 * N_ * n_);
    if (!x.allFinite()) return false;
    return state_limit_ < 0.0 || x.cwiseAbs().maxCoeff() <= state_limit_;
  }

  void record(long k) {
    const int M = N_ * n_;
    if (count_ >= capacity_) throw std::logic_error("recording arrays are full");
    rec_k_[count_] = k;
    MapV(rec_X_ + count_ * 2 * M, 2 * M) = MapV(X_, 2 * M);
    MapV(rec_U_ + count_ * M, M) = MapV(U_, M);
    MapV(rec_R_ + count_ * E_ * n_, E_ * n_) = MapV(R_, E_ * n_);
    if (!tracking_) {  // V = ½ Δq_Lᵀ A_L Δq_L + ½ Σ q̇ᵀ H q̇ + ½ Σ Δfᵀ K Δf (each edge once)
      double value = 0.5 * tmp2_.dot(stiffness_ * tmp2_);
      for (int i = 0; i < N_; ++i) {
        gravity_ = robots_[i]->rnea(q(i), zero_, zero_);
        tau_ = robots_[i]->rnea(q(i), zero_, v(i)) - gravity_;  // H q̇
        value += 0.5 * v(i).dot(tau_);
      }
      for (int e = 0; e < E_; ++e) value += 0.5 * df_.col(e).dot(kdf_.col(e));
      rec_V_[count_] = value;
    }
    ++count_;
  }

  // One control period with the torques held: RK4 or semi-implicit Euler, each robot on its own.
  void integrate() {
    const double h = h_, half = 0.5 * h_, sixth = h_ / 6.0, third = h_ / 3.0;
    for (int i = 0; i < N_; ++i) {
      Dynamics &robot = *robots_[i];
      auto qi = q(i), vi = v(i);
      const MapV ui = u(i);
      for (int s = 0; s < substeps_; ++s) {
        if (!rk4_) {
          vi += h * robot.aba(qi, vi, ui);
          qi += h * vi;
          continue;
        }
        // Stage velocities are the q-derivatives: k1 = (v0, a1), k2 = (v2, a2), k3 = (v3, a3), k4 = (v4, a4).
        q0_ = qi;
        v0_ = vi;
        a1_ = robot.aba(q0_, v0_, ui);
        qs_ = q0_ + half * v0_;
        v2_ = v0_ + half * a1_;
        a2_ = robot.aba(qs_, v2_, ui);
        qs_ = q0_ + half * v2_;
        v3_ = v0_ + half * a2_;
        a3_ = robot.aba(qs_, v3_, ui);
        qs_ = q0_ + h * v3_;
        v4_ = v0_ + h * a3_;
        a4_ = robot.aba(qs_, v4_, ui);
        qi = q0_ + sixth * v0_ + third * v2_ + third * v3_ + sixth * v4_;
        vi = v0_ + sixth * a1_ + third * a2_ + third * a3_ + sixth * a4_;
      }
    }
  }

  std::vector<std::shared_ptr<Dynamics>> robots_;
  int N_, n_, E_;
  bool tracking_, delayed_;
  double mu_scale_, dt_, h_;
  int substeps_;
  bool rk4_, saturate_;
  double state_limit_;
  std::vector<std::int64_t> ei_, ej_, parent_, parent_edge_;
  Mat offsets_, lam_, stiffness_;
  std::vector<Mat> K_, B_;
  std::vector<Vec> limit_;
  Vec beta_, eps_parent_;
  std::vector<std::vector<std::pair<int, double>>> incidence_;
  Mat df_, dfdot_, kdf_, sums_, message_, previous_;
  Vec q0_, v0_, qs_, v2_, v3_, v4_, a1_, a2_, a3_, a4_;  // RK4 stages of one robot
  Vec tmp_, tmp2_, tau_, zero_, vel_, acc_, gravity_;     // per-robot scratch, allocated once
  double *X_ = nullptr, *U_ = nullptr, *R_ = nullptr;
  const double *ref_p_ = nullptr, *ref_v_ = nullptr, *ref_a_ = nullptr;
  std::int64_t *rec_k_ = nullptr;
  double *rec_X_ = nullptr, *rec_U_ = nullptr, *rec_R_ = nullptr, *rec_V_ = nullptr;
  py::ssize_t ref_rows_ = 0, capacity_ = 0;
  long count_ = 0;
  int every_ = 1;
  py::tuple keep_;
};

// The floor of the compiled loop, for benchmarks/: ``steps`` times, for every robot,
// ``rnea_calls`` RNEA and ``aba_calls`` ABA calls at the given states and nothing else.
// Returns seconds (steady clock).
double dynamics_floor(const std::vector<std::shared_ptr<Dynamics>> &robots, const Array &q, const Array &v,
                      const Array &tau, long steps, int rnea_calls, int aba_calls) {
  const int N = static_cast<int>(robots.size());
  if (N == 0) return 0.0;
  const int n = robots[0]->nv();
  const double *Q = data_of(q, N * n, "q (N, n)"), *V = data_of(v, N * n, "v (N, n)");
  const double *T = data_of(tau, N * n, "tau (N, n)");
  double sink = 0.0;
  const auto start = std::chrono::steady_clock::now();
  for (long k = 0; k < steps; ++k)
    for (int i = 0; i < N; ++i) {
      const CMapV qi(Q + i * n, n), vi(V + i * n, n), ti(T + i * n, n);
      for (int c = 0; c < rnea_calls; ++c) sink += robots[i]->rnea(qi, vi, ti)[0];
      for (int c = 0; c < aba_calls; ++c) sink += robots[i]->aba(qi, vi, ti)[0];
    }
  const std::chrono::duration<double> elapsed = std::chrono::steady_clock::now() - start;
  if (sink == 0.123456789) py::print("");  // keeps the calls from being optimised away
  return elapsed.count();
}

PYBIND11_MODULE(_native, m) {
  m.doc() = "formation's compiled sample loop (see formation/native.py)";
  m.attr("PINOCCHIO_VERSION") = PINOCCHIO_VERSION;
  py::class_<Dynamics, std::shared_ptr<Dynamics>>(m, "Dynamics")
      .def(py::init<const std::vector<int> &, const std::vector<int> &, const Array &, const Array &, const Array &,
                    const Array &, const Array &, const Array &, const Array &, const Array &>(),
           py::kw_only(), py::arg("kinds"), py::arg("parents"), py::arg("placements"), py::arg("axes"),
           py::arg("masses"), py::arg("levers"), py::arg("rotational_inertias"), py::arg("armature"),
           py::arg("gravity"), py::arg("signs"))
      .def_property_readonly("nv", &Dynamics::nv)
      .def("rnea", [](Dynamics &d, const Vec &q, const Vec &v, const Vec &a) { return Vec(d.rnea(q, v, a)); },
           py::arg("q"), py::arg("v"), py::arg("a"))
      .def("aba", [](Dynamics &d, const Vec &q, const Vec &v, const Vec &tau) { return Vec(d.aba(q, v, tau)); },
           py::arg("q"), py::arg("v"), py::arg("tau"))
      .def("mass_matrix", &Dynamics::mass_matrix, py::arg("q"));
  py::class_<Kernel>(m, "Kernel")
      .def(py::init<std::vector<std::shared_ptr<Dynamics>>, int, const IndexArray &, const IndexArray &,
                    const Array &, const Array &, const Array &, bool, bool, const Array &, const Array &,
                    const Array &, const IndexArray &, const IndexArray &, const Array &, double, double, double, int,
                    bool, bool, const Array &, double>(),
           py::kw_only(), py::arg("robots"), py::arg("n"), py::arg("edge_i"), py::arg("edge_j"), py::arg("offsets"),
           py::arg("edge_gains"), py::arg("damping"), py::arg("tracking"), py::arg("delayed"),
           py::arg("leader_stiffness"), py::arg("lam"), py::arg("beta"), py::arg("parent"), py::arg("parent_edge"),
           py::arg("eps_parent"), py::arg("mu_scale"), py::arg("control_period"), py::arg("step"),
           py::arg("substeps"), py::arg("rk4"), py::arg("saturate"), py::arg("effort_limit"), py::arg("state_limit"))
      // The arrays written in place must not be converted (a converted copy would be written instead).
      .def("start", &Kernel::start, py::kw_only(), py::arg("X").noconvert(), py::arg("U").noconvert(),
           py::arg("R").noconvert(), py::arg("ref_p"), py::arg("ref_v"), py::arg("ref_a"),
           py::arg("rec_k").noconvert(), py::arg("rec_X").noconvert(), py::arg("rec_U").noconvert(),
           py::arg("rec_R").noconvert(), py::arg("rec_V").noconvert(), py::arg("record_every"))
      .def("run", &Kernel::run, py::arg("k_begin"), py::arg("k_end"), py::arg("integrate_first"))
      .def_property_readonly("count", &Kernel::count);
  m.def("dynamics_floor", &dynamics_floor, py::kw_only(), py::arg("robots"), py::arg("q"), py::arg("v"),
        py::arg("tau"), py::arg("steps"), py::arg("rnea_calls"), py::arg("aba_calls"));
}
