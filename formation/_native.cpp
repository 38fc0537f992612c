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
//
// Continuous joints (revolute without limits; Pinocchio's RUBX/RUBY/RUBZ and
// RevoluteUnboundedUnaligned, configured by (cos θ, sin θ)) arrive here as the plain
// revolute joint on the same axis (formation/native.py): in formation's angle
// coordinates (one lifted angle θ per joint, formation/robot.py) their kinematics and
// dynamics are exactly a revolute joint's, whose calc forms (cos θ, sin θ) itself. What
// differs is where angles are compared: the joint-synchronisation rows, the leader's error
// and the posture error of continuous joints are wrapped to (−π, π] (wrap_angle, as
// formation.robot.wrap_angles), and their lifted angles are not held to the state limit.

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
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <dlfcn.h>

#include "_record_pool.hpp"
#include "_spin_team.hpp"

#include <chrono>
#include <cstdint>
#include <cstring>
#if defined(__x86_64__)
#include <immintrin.h>  // _mm_stream_si64, _mm_sfence (the records' non-temporal stores)
#endif
#include <cmath>
#ifdef _OPENMP
#include <omp.h>
#endif
#include <initializer_list>
#include <memory>
#include <stdexcept>
#include <algorithm>
#include <array>
#include <atomic>
#include <tuple>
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

// Only the joints a fixed-base arm with nq = nv has (continuous joints come as revolute ones, see the
// top of this file): a variant of 8 types instead of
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

// body(n) with n a compile-time constant for the joint counts of arms (1 to 7), else the int
// itself: the sample's per-robot loops over a few joints are then unrolled straight-line code
// (at two joints the loop overhead of a runtime count cost more than its arithmetic).
template <typename Body>
inline void with_joints(int n, Body &&body) {
  switch (n) {
    case 1: body(std::integral_constant<int, 1>{}); return;
    case 2: body(std::integral_constant<int, 2>{}); return;
    case 3: body(std::integral_constant<int, 3>{}); return;
    case 4: body(std::integral_constant<int, 4>{}); return;
    case 5: body(std::integral_constant<int, 5>{}); return;
    case 6: body(std::integral_constant<int, 6>{}); return;
    case 7: body(std::integral_constant<int, 7>{}); return;
    default: body(n);
  }
}

// x wrapped to (−π, π]: π − mod(π − x, 2π) with NumPy's floating mod (formation.robot.wrap_angles).
double wrap_angle(double x) {
  constexpr double pi = 3.141592653589793, two_pi = 2.0 * 3.141592653589793;
  double m = std::fmod(pi - x, two_pi);
  if (m != 0.0) {
    if (m < 0.0) m += two_pi;
  } else {
    m = 0.0;
  }
  return pi - m;
}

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

// -- Jlog6 and its exact rate (formation/log6.py, the same formulas; docs/equations.md 2.5) --------------

using Matrix6 = Eigen::Matrix<double, 6, 6>;
using Vector6 = Eigen::Matrix<double, 6, 1>;

// b_n = |B_2n| / (2n)!, n = 1..14: β(θ) = Σ b_n θ^(2n−2) (formation.log6.BERNOULLI_SERIES)
constexpr double kBernoulliSeries[14] = {
    0.08333333333333333,    0.001388888888888889,   3.306878306878307e-05,  8.267195767195768e-07,
    2.08767569878681e-08,   5.284190138687493e-10,  1.3382536530684679e-11, 3.3896802963225827e-13,
    8.586062056277845e-15,  2.174868698558062e-16,  5.5090028283602295e-18, 1.3954464685812522e-19,
    3.534707039629467e-21,  8.953517427037546e-23};
constexpr double kSeriesBelow = 1.0;  // rad (formation.log6.SERIES_BELOW)

// β(θ) = 1/θ² − cot(θ/2)/(2θ), γ = β'/θ, δ = γ'/θ: series below 1 rad (the closed forms cancel), else closed.
void log6_coefficients(double theta, double &beta, double &gamma, double &delta) {
  if (theta < kSeriesBelow) {
    const double x = theta * theta;
    beta = gamma = delta = 0.0;
    for (int n = 14; n >= 1; --n) {
      const double b = kBernoulliSeries[n - 1];
      beta = beta * x + b;
      if (n >= 2) gamma = gamma * x + (2 * n - 2) * b;
      if (n >= 3) delta = delta * x + (2 * n - 2) * (2 * n - 4) * b;
    }
    return;
  }
  const double t = theta, c = 1.0 / std::tan(0.5 * t), c2 = 1.0 + c * c, t2 = t * t;
  beta = 1.0 / t2 - c / (2.0 * t);
  gamma = -2.0 / (t2 * t2) + c / (2.0 * t2 * t) + c2 / (4.0 * t2);
  delta = 8.0 / (t2 * t2 * t2) - 1.5 * c / (t2 * t2 * t) - 0.75 * c2 / (t2 * t2) - 0.25 * c * c2 / (t2 * t);
}

// What Jlog6(E) = [[A, C A], [0, A]] is made of: w = log3(R_E), θ², β, γ, δ, wᵀp, A, v₃, C.
struct Log6Blocks {
  Eigen::Vector3d w, v3;
  double t2 = 0, beta = 0, gamma = 0, delta = 0, s = 0;
  Eigen::Matrix3d A, C;
  explicit Log6Blocks(const pin::SE3 &E) {
    const Eigen::Vector3d &p = E.translation();
    w = pin::log3(E.rotation());
    t2 = w.squaredNorm();
    log6_coefficients(std::sqrt(t2), beta, gamma, delta);
    A.noalias() = beta * w * w.transpose();
    A.diagonal().array() += 1.0 - t2 * beta;
    pin::addSkew(0.5 * w, A);
    s = w.dot(p);
    v3 = (gamma * s) * w - (t2 * gamma + 2.0 * beta) * p;
    C.noalias() = v3 * w.transpose();
    C.noalias() += beta * w * p.transpose();
    C.diagonal().array() += s * beta;
    pin::addSkew(0.5 * p, C);
  }
  void jlog6(Matrix6 &out) const {
    out.setZero();
    out.topLeftCorner<3, 3>() = A;
    out.bottomRightCorner<3, 3>() = A;
    out.topRightCorner<3, 3>().noalias() = C * A;
  }
  // d/dt Jlog6(E(t)) along Ė = E [ξ] (ξ = [v; ω], E's body twist)
  void rate(const pin::SE3 &E, const Vector6 &xi, Matrix6 &out) const {
    const Eigen::Vector3d &p = E.translation();
    const Eigen::Vector3d wd = A * xi.tail<3>();             // ẇ = Jlog3 ω_ξ
    const Eigen::Vector3d pd = E.rotation() * xi.head<3>();  // ṗ = R v_ξ
    const double r = w.dot(wd), sd = wd.dot(p) + w.dot(pd);  // θ θ̇, d/dt wᵀp
    Eigen::Matrix3d Ad, Cd;
    Ad.noalias() = (gamma * r) * w * w.transpose();
    Ad.noalias() += beta * (wd * w.transpose() + w * wd.transpose());
    Ad.diagonal().array() -= (2.0 * beta + t2 * gamma) * r;
    pin::addSkew(0.5 * wd, Ad);
    const double k = t2 * gamma + 2.0 * beta;
    const Eigen::Vector3d v3d =
        (delta * r * s + gamma * sd) * w + (gamma * s) * wd - ((4.0 * gamma + t2 * delta) * r) * p - k * pd;
    Cd.noalias() = v3d * w.transpose();
    Cd.noalias() += v3 * wd.transpose();
    Cd.noalias() += (gamma * r) * w * p.transpose();
    Cd.noalias() += beta * (wd * p.transpose() + w * pd.transpose());
    Cd.diagonal().array() += sd * beta + s * gamma * r;
    pin::addSkew(0.5 * pd, Cd);
    out.setZero();
    out.topLeftCorner<3, 3>() = Ad;
    out.bottomRightCorner<3, 3>() = Ad;
    out.topRightCorner<3, 3>().noalias() = Cd * A;
    out.topRightCorner<3, 3>().noalias() += C * Ad;
  }
};

// ad(ν) (6 × 6): the motion cross product ν × · for ν = [v; ω] (pin.Motion(ν).action)
Matrix6 motion_cross(const Vector6 &nu) {
  Matrix6 out = Matrix6::Zero();
  pin::addSkew(nu.tail<3>(), out.topLeftCorner<3, 3>());
  pin::addSkew(nu.head<3>(), out.topRightCorner<3, 3>());
  pin::addSkew(nu.tail<3>(), out.bottomRightCorner<3, 3>());
  return out;
}

}  // namespace

// A library of generated straight-line dynamics for one model (formation/codegen: its C ABI),
// shared by every copy of the model; closed with the last one.
struct Generated {
  using Rnea = void (*)(const double *, const double *, const double *, double *);
  using Polarised = void (*)(const double *, const double *, const double *, const double *, double *);
  using Frame = int (*)(int, const double *, const double *, double *, double *, double *);
  using FramePose = int (*)(int, const double *, const double *, double *, double *, double *, double *);
  using Integrate = void (*)(int, int, double, const double *, const double *, const double *, double *, double *);
  void *handle = nullptr;
  Rnea rnea = nullptr, aba = nullptr;
  Polarised polarised = nullptr;
  Frame frame = nullptr;
  FramePose frame_pose = nullptr;
  Integrate integrate = nullptr;
  // four robots per call, lane-minor arrays (formation/codegen/lanes.py); lanes = 4 when this CPU runs them, else 0
  Polarised polarised4 = nullptr;
  Integrate integrate4 = nullptr;
  int lanes = 0;
  explicit Generated(const std::string &path) {
    handle = dlopen(path.c_str(), RTLD_NOW | RTLD_LOCAL);
    if (handle == nullptr) throw std::invalid_argument(std::string("generated dynamics: ") + dlerror());
  }
  ~Generated() {
    if (handle != nullptr) dlclose(handle);
  }
  Generated(const Generated &) = delete;
  Generated &operator=(const Generated &) = delete;
  template <typename F>
  F symbol(const char *name) {
    void *address = dlsym(handle, name);
    if (address == nullptr) throw std::invalid_argument(std::string("generated dynamics: no symbol ") + name);
    return reinterpret_cast<F>(address);
  }
};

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
    J6_.setZero(6, model_.nv);
    dJ6_.setZero(6, model_.nv);
    data_ = std::make_unique<ArmData>(model_);
  }

  // A copy with its own Data: each Kernel clones the models it uses, so that kernels may
  // run at the same time on different threads (the GIL is released while they run).
  Dynamics(const Dynamics &other)
      : model_(other.model_), data_(std::make_unique<ArmData>(other.model_)), sign_(other.sign_), qs_(other.qs_),
        vs_(other.vs_), as_(other.as_), out_(other.out_), J6_(other.J6_), dJ6_(other.dJ6_), flipped_(other.flipped_),
        generated_(other.generated_), first_frame_(other.first_frame_), added_frames_(other.added_frames_) {}
  Dynamics &operator=(const Dynamics &) = delete;

  int nv() const { return model_.nv; }
  int nframes() const { return static_cast<int>(model_.nframes); }

  // Vectors from Python must have nv entries (the loop's own calls always do).
  void check(std::initializer_list<const Vec *> vectors) const {
    for (const Vec *x : vectors)
      if (x->size() != model_.nv) throw std::invalid_argument("expected vectors of nv = " + std::to_string(model_.nv) + " entries");
  }
  int nq() const { return model_.nq; }

  // A frame fixed to joint `parent_joint` at `placement` (4 × 4, in the joint's frame).
  // Returns its index for frame(); call before any kernel copies this model.
  int add_frame(int parent_joint, const Array &placement) {
    if (parent_joint < 0 || parent_joint >= model_.njoints) throw std::invalid_argument("add_frame: no such joint");
    const CMapM T(data_of(placement, 16, "placement (4, 4)"), 4, 4);
    const pin::SE3 M(Eigen::Matrix3d(T.topLeftCorner<3, 3>()), Eigen::Vector3d(T.topRightCorner<3, 1>()));
    if (generated_) throw std::logic_error("add_frame after use_generated: the generated code has no such frame");
    const auto id = model_.addFrame(
        pin::Frame("frame_" + std::to_string(model_.nframes), static_cast<pin::JointIndex>(parent_joint), M, pin::OP_FRAME));
    data_ = std::make_unique<ArmData>(model_);
    if (first_frame_ < 0) first_frame_ = static_cast<int>(id);
    ++added_frames_;
    return static_cast<int>(id);
  }

  // Use the generated code at `path` (formation.codegen.library_path, compiled for this model with
  // the frames added here, in the order added) instead of Pinocchio's generic algorithms.
  void use_generated(const std::string &path) {
    auto library = std::make_shared<Generated>(path);
    const auto version = library->symbol<int (*)()>("formation_abi_version")();
    if (version != 3) throw std::invalid_argument("generated dynamics: ABI version " + std::to_string(version) + ", expected 3");
    if (library->symbol<int (*)()>("formation_nv")() != model_.nv)
      throw std::invalid_argument("generated dynamics: compiled for another joint count");
    if (library->symbol<int (*)()>("formation_nframes")() != added_frames_)
      throw std::invalid_argument("generated dynamics: compiled for another number of frames");
    library->rnea = library->symbol<Generated::Rnea>("formation_rnea");
    library->aba = library->symbol<Generated::Rnea>("formation_aba");
    library->polarised = library->symbol<Generated::Polarised>("formation_rnea_polarised");
    library->frame = library->symbol<Generated::Frame>("formation_frame");
    library->frame_pose = library->symbol<Generated::FramePose>("formation_frame_pose");
    library->integrate = library->symbol<Generated::Integrate>("formation_integrate");
    library->polarised4 = library->symbol<Generated::Polarised>("formation_rnea_polarised_4");
    library->integrate4 = library->symbol<Generated::Integrate>("formation_integrate_4");
    library->lanes = library->symbol<int (*)()>("formation_lanes")();
    generated_ = std::move(library);
  }
  bool generated() const { return static_cast<bool>(generated_); }
  // 4 when four robots of this model can share a generated call (SIMD lanes), else 0.
  int lanes() const { return generated_ ? generated_->lanes : 0; }
  // What the robots of one lane call must share: the generated library (null without one).
  const void *library() const { return generated_.get(); }

  // polarised() and integrate() for the four robots of the lanes: lane-minor arrays, x[4 c + l].
  void polarised4(const double *q, const double *v, const double *w, const double *a, double *out) const {
    generated_->polarised4(q, v, w, a, out);
  }
  void integrate4(bool rk4, int substeps, double h, const double *u, const double *fv, const double *fc, double *q,
                  double *v) const {
    generated_->integrate4(rk4 ? 1 : 0, substeps, h, u, fv, fc, q, v);
  }

  // H a + C(q, v) w + G (generated code only: one call instead of the two polarised RNEA).
  const Vec &polarised(const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v, const Eigen::Ref<const Vec> &w,
                       const Eigen::Ref<const Vec> &a) {
    generated_->polarised(q.data(), v.data(), w.data(), a.data(), out_.data());
    return out_;
  }

  // One control period of this model as a plant with the torque u held (generated code only):
  // `substeps` RK4 (rk4) or semi-implicit Euler steps of h, in place on q and v (contiguous, nv
  // each); with friction (fv, fc: nv each, or null) τ = u − F_v q̇ − F_c sign(q̇) at each stage.
  void integrate(bool rk4, int substeps, double h, const double *u, const double *fv, const double *fc, double *q,
                 double *v) const {
    generated_->integrate(rk4 ? 1 : 0, substeps, h, u, fv, fc, q, v);
  }

  // Joint Jacobians and their time variation at (q, v): once per sample, before frame().
  void kinematics(const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v) {
    if (generated_) {  // the generated frame functions take the state itself
      qs_ = q;
      vs_ = v;
      return;
    }
    qs_ = sign_.cwiseProduct(q);
    vs_ = sign_.cwiseProduct(v);
    pin::computeJointJacobiansTimeVariation(model_, *data_, qs_, vs_);
  }

  // A frame's origin p (3,), its Jacobian J = ∂p/∂q (3, nv) and J̇ (3, nv), in the base frame
  // (as Robot.frame_jacobian / frame_jacobian_time_variation before their base rotation).
  void frame(int id, Eigen::Ref<Eigen::Vector3d> p, Eigen::Ref<Mat> J, Eigen::Ref<Mat> Jdot) {
    if (generated_) {
      generated_->frame(id - first_frame_, qs_.data(), vs_.data(), p.data(), J6_.data(), dJ6_.data());
      // J6_, dJ6_ hold 3 × nv column-major here (their first 3 nv entries)
      J = Eigen::Map<const Mat>(J6_.data(), 3, model_.nv);
      Jdot = Eigen::Map<const Mat>(dJ6_.data(), 3, model_.nv);
      return;
    }
    const auto fid = static_cast<pin::FrameIndex>(id);
    pin::updateFramePlacement(model_, *data_, fid);
    J6_.setZero();
    dJ6_.setZero();
    pin::getFrameJacobian(model_, *data_, fid, pin::LOCAL_WORLD_ALIGNED, J6_);
    pin::getFrameJacobianTimeVariation(model_, *data_, fid, pin::LOCAL_WORLD_ALIGNED, dJ6_);
    p = data_->oMf[fid].translation();
    J = J6_.topRows<3>() * sign_.asDiagonal();  // ∂/∂q = ∂/∂q_internal · S
    Jdot = dJ6_.topRows<3>() * sign_.asDiagonal();
  }

  // A frame's placement (R, p) in the base frame, its LOCAL Jacobian J^L (6, nv: the body twist
  // [v; ω] = J^L q̇ in the frame) and J̇^L (as Pinocchio's LOCAL getFrameJacobianTimeVariation);
  // after kinematics(q, v), like frame().
  void frame_pose(int id, Eigen::Matrix3d &R, Eigen::Vector3d &p, Eigen::Ref<Mat> J, Eigen::Ref<Mat> Jdot) {
    if (generated_) {
      generated_->frame_pose(id - first_frame_, qs_.data(), vs_.data(), R.data(), p.data(), J6_.data(), dJ6_.data());
      J = J6_;
      Jdot = dJ6_;
      return;
    }
    const auto fid = static_cast<pin::FrameIndex>(id);
    pin::updateFramePlacement(model_, *data_, fid);
    J6_.setZero();
    dJ6_.setZero();
    pin::getFrameJacobian(model_, *data_, fid, pin::LOCAL, J6_);
    pin::getFrameJacobianTimeVariation(model_, *data_, fid, pin::LOCAL, dJ6_);
    R = data_->oMf[fid].rotation();
    p = data_->oMf[fid].translation();
    J = J6_ * sign_.asDiagonal();
    Jdot = dJ6_ * sign_.asDiagonal();
  }

  // τ = H a + C(q, v) v + G  (with the signs: S rnea(S q, S v, S a))
  const Vec &rnea(const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v, const Eigen::Ref<const Vec> &a) {
    if (generated_) {
      generated_->rnea(q.data(), v.data(), a.data(), out_.data());
      return out_;
    }
    if (!flipped_) return pin::rnea(model_, *data_, q, v, a);
    qs_ = sign_.cwiseProduct(q);
    vs_ = sign_.cwiseProduct(v);
    as_ = sign_.cwiseProduct(a);
    out_ = sign_.cwiseProduct(pin::rnea(model_, *data_, qs_, vs_, as_));
    return out_;
  }
  // q̈ = H⁻¹ (τ − C q̇ − G), WORLD convention as pin.abaInParallel (faster than LOCAL)
  const Vec &aba(const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v, const Eigen::Ref<const Vec> &tau) {
    if (generated_) {
      generated_->aba(q.data(), v.data(), tau.data(), out_.data());
      return out_;
    }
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
  Eigen::Matrix<double, 6, Eigen::Dynamic> J6_, dJ6_;
  bool flipped_ = false;
  std::shared_ptr<Generated> generated_;  // generated code for this model, or none (Pinocchio's generic algorithms)
  int first_frame_ = -1, added_frames_ = 0;  // add_frame's first id, and how many: the generated frames are 0 .. n-1
};

// The whole closed loop of one formation; see formation/native.py for the Python side.
//
// Robots are in the graph's breadth-first order, robot i's joints at offset o_i of the flat
// state X = [q_1 … q_N, q̇_1 … q̇_N] (2M) and torques U (M). Edges are joint
// synchronisations (q_i − q_j − c, J = ±I), frame position offsets
// (S (p_i − p_j) − d in the world frame, S the constrained axes) or frame poses
// (log6(T_d⁻¹ T_j⁻¹ T_i), 6 rows, formation.constraints.FramePoseOffset); their residuals are at
// offset r_e of R (Σ m_e). Each law follows formation/control/*.py line for line.
class Kernel {
 public:
  enum Status { OK = 0, BAD_TORQUE = 1, BAD_STATE = 2 };
  enum EdgeKind { SYNC = 0, FRAME = 1, FRAME_POSE = 2 };

  Kernel(std::vector<std::shared_ptr<Dynamics>> robots, const Array &base_rotation, const Array &base_translation,
         const IndexArray &edge_i, const IndexArray &edge_j, const IndexArray &edge_kind, const IndexArray &edge_dim,
         const Array &edge_offset, const IndexArray &edge_rows, const IndexArray &frame_i, const IndexArray &frame_j,
         const Array &edge_gains, const Array &damping, bool tracking, bool delayed, const Array &leader_stiffness,
         const Array &lam, const Array &beta, const Array &epsilon, const IndexArray &parent,
         const IndexArray &parent_edge, double pinv_damping, double posture_gain, const Array &postures,
         double singularity_threshold, double control_period, double step, int substeps, bool rk4, bool saturate,
         const Array &effort_limit, double state_limit, const IndexArray &continuous, const IndexArray &edge_wrap,
         const Array &edge_desired)
      : robots_(clone(robots)), N_(static_cast<int>(robots_.size())), E_(static_cast<int>(edge_i.size())),
        tracking_(tracking), delayed_(delayed), mu_(pinv_damping), posture_gain_(posture_gain),
        singularity_threshold_(singularity_threshold), dt_(control_period), h_(step), substeps_(substeps), rk4_(rk4),
        saturate_(saturate), state_limit_(state_limit) {
    if (N_ == 0) throw std::invalid_argument("robots: at least one");
    // robots: sizes and offsets, base placements
    M_ = 0;
    for (const auto &robot : robots_) {
      if (robot->nq() != robot->nv()) throw std::invalid_argument("every robot needs nq = nv");
      if (robot->nv() < 1) throw std::invalid_argument("every robot needs at least one joint");
      n_.push_back(robot->nv());
      o_.push_back(M_);
      M_ += robot->nv();
    }
    if (continuous.size() != M_) throw std::invalid_argument("continuous: one flag per joint (M,)");
    continuous_.assign(continuous.data(), continuous.data() + M_);
    for (int i = 0; i < N_; ++i) {
      wrap_joints_.emplace_back();
      for (int c = 0; c < n_[i]; ++c)
        if (continuous_[o_[i] + c]) wrap_joints_[i].push_back(c);
    }
    const double *Rb = data_of(base_rotation, 9 * N_, "base_rotation (N, 3, 3)");
    const double *tb = data_of(base_translation, 3 * N_, "base_translation (N, 3)");
    for (int i = 0; i < N_; ++i) {
      Rb_.emplace_back(CMapM(Rb + 9 * i, 3, 3));
      tb_.emplace_back(Eigen::Vector3d(tb[3 * i], tb[3 * i + 1], tb[3 * i + 2]));
    }
    int squares = 0;
    for (int i = 0; i < N_; ++i) squares += n_[i] * n_[i];
    const double *B = data_of(damping, squares, "damping (Σ n_i²)");
    const double *lim = data_of(effort_limit, M_, "effort_limit (M,)");
    damping_all_ = CMapV(B, squares);
    limit_all_ = CMapV(lim, M_);
    for (int i = 0, at = 0; i < N_; at += n_[i] * n_[i], ++i) damping_at_.push_back(at);
    // edges
    if (edge_j.size() != E_ || edge_kind.size() != E_ || edge_dim.size() != E_ || frame_i.size() != E_ ||
        frame_j.size() != E_)
      throw std::invalid_argument("edge_j, edge_kind, edge_dim, frame_i, frame_j: one per edge");
    int rows_total = 0, gains_total = 0;
    for (int e = 0; e < E_; ++e) {
      const auto m = edge_dim.data()[e];
      if (m < 1 || (edge_kind.data()[e] == FRAME && m > 3) || (edge_kind.data()[e] == FRAME_POSE && m != 6))
        throw std::invalid_argument("edge_dim: 1 to n rows (joint synchronisation), 1 to 3 (frame position), 6 (frame pose)");
      rows_total += static_cast<int>(m);
      gains_total += static_cast<int>(edge_dim.data()[e] * edge_dim.data()[e]);
    }
    R_size_ = rows_total;
    const double *c = data_of(edge_offset, rows_total, "edge_offset (Σ m_e)");
    const double *K = data_of(edge_gains, gains_total, "edge_gains (Σ m_e²)");
    if (edge_rows.size() != rows_total) throw std::invalid_argument("edge_rows: Σ m_e entries");
    if (edge_wrap.size() != rows_total) throw std::invalid_argument("edge_wrap: Σ m_e entries");
    const double *desired = edge_desired.size() ? data_of(edge_desired, 16 * E_, "edge_desired (E, 4, 4)") : nullptr;
    // Each edge's residual, rate, K Δf, offset and gain live in flat buffers (contiguous
    // across edges, as R is); the Edge structs map their segments.
    offset_all_ = CMapV(c, rows_total);
    gains_all_ = CMapV(K, gains_total);
    df_all_.setZero(rows_total);
    dfdot_all_.setZero(rows_total);
    kdf_all_.setZero(rows_total);
    edges_.resize(E_);
    for (int e = 0, r = 0, g = 0; e < E_; ++e) {
      Edge &edge = edges_[e];
      edge.i = static_cast<int>(edge_i.data()[e]);
      edge.j = static_cast<int>(edge_j.data()[e]);
      edge.kind = static_cast<int>(edge_kind.data()[e]);
      edge.m = static_cast<int>(edge_dim.data()[e]);
      if (edge.i < 0 || edge.i >= N_ || edge.j < 0 || edge.j >= N_) throw std::invalid_argument("edge endpoint out of range");
      if (edge.kind == SYNC && (edge.m != n_[edge.i] || edge.m != n_[edge.j]))
        throw std::invalid_argument("a joint synchronisation joins robots with m = n_i = n_j joints");
      if (edge.kind != SYNC && edge.kind != FRAME && edge.kind != FRAME_POSE)
        throw std::invalid_argument("edge_kind: 0 (sync), 1 (frame position) or 2 (frame pose)");
      if (edge.kind == FRAME_POSE) {
        if (desired == nullptr) throw std::invalid_argument("edge_desired: T_d⁻¹ (4, 4) of every edge, for frame-pose edges");
        const CMapM T(desired + 16 * e, 4, 4);
        edge.desired_inverse = pin::SE3(Eigen::Matrix3d(T.topLeftCorner<3, 3>()), Eigen::Vector3d(T.topRightCorner<3, 1>()));
      }
      edge.r = r;
      new (&edge.offset) CMapV(offset_all_.data() + r, edge.m);  // (placement new re-points a Map)
      new (&edge.K) CMapM(gains_all_.data() + g, edge.m, edge.m);
      new (&edge.df) MapV(df_all_.data() + r, edge.m);
      new (&edge.dfdot) MapV(dfdot_all_.data() + r, edge.m);
      new (&edge.kdf) MapV(kdf_all_.data() + r, edge.m);
      for (int row = 0; row < edge.m; ++row) edge.rows.push_back(static_cast<int>(edge_rows.data()[r + row]));
      for (int row = 0; row < edge.m; ++row)
        if (edge_wrap.data()[r + row]) {
          if (edge.kind != SYNC) throw std::invalid_argument("edge_wrap: only joint-synchronisation rows wrap");
          edge.wrap.push_back(row);
        }
      edge.frame[0] = static_cast<int>(frame_i.data()[e]);
      edge.frame[1] = static_cast<int>(frame_j.data()[e]);
      if (edge.kind != SYNC)
        for (int side = 0; side < 2; ++side) {
          const int robot = side == 0 ? edge.i : edge.j;
          if (edge.frame[side] < 0 || edge.frame[side] >= robots_[robot]->nframes())
            throw std::invalid_argument("frame_i, frame_j: frames of the robots' models (Dynamics.add_frame)");
          if (edge.kind == FRAME)
            for (int row : edge.rows)
              if (row < 0 || row > 2) throw std::invalid_argument("edge_rows: axes 0, 1, 2");
          edge.J[side].setZero(edge.m, n_[robot]);
          edge.Jdot[side].setZero(edge.m, n_[robot]);
          if (edge.kind == FRAME_POSE) {
            edge.JL[side].setZero(6, n_[robot]);
            edge.JLdot[side].setZero(6, n_[robot]);
          }
          frame_ends_.push_back({robot, e, side});
        }
      if (edge.kind == FRAME_POSE) {
        edge.moved.setZero(6, n_[edge.j]);
        edge.moved_rate.setZero(6, n_[edge.j]);
      }
      r += edge.m;
      g += edge.m * edge.m;
    }
    // each robot's edges in edge order (the reference sums them in that order): (edge, side)
    incidence_.resize(N_);
    for (int e = 0; e < E_; ++e) {
      incidence_[edges_[e].i].push_back({e, 0});
      incidence_[edges_[e].j].push_back({e, 1});
    }
    // The kernel's own order of the edges' Δf, ḟ, K Δf, offsets and gains: by the later robot
    // of each edge (robots are in breadth-first order, so a tree's edges by child). A sample then
    // walks these buffers, the robots' states and their sums in step, and at thousands of robots
    // reads whole cache lines in order instead of one line per edge end (the graph's edge order
    // is any order). R, the network's per-edge arrays and the sums' order stay the graph's.
    std::vector<int> slots(E_);
    for (int e = 0; e < E_; ++e) slots[e] = e;
    std::stable_sort(slots.begin(), slots.end(), [&](int a, int b) {
      const Edge &x = edges_[a], &y = edges_[b];
      return std::make_pair(std::max(x.i, x.j), std::min(x.i, x.j)) < std::make_pair(std::max(y.i, y.j), std::min(y.i, y.j));
    });
    offset_slot_.setZero(rows_total);
    gains_slot_.setZero(gains_total);
    slot_of_edge_.assign(E_, 0);
    for (int t = 0, at = 0, g = 0; t < E_; ++t) {
      Edge &edge = edges_[slots[t]];
      slot_of_edge_[slots[t]] = t;
      edge.s = at;
      new (&edge.df) MapV(df_all_.data() + at, edge.m);
      new (&edge.dfdot) MapV(dfdot_all_.data() + at, edge.m);
      new (&edge.kdf) MapV(kdf_all_.data() + at, edge.m);
      offset_slot_.segment(at, edge.m) = edge.offset;
      gains_slot_.segment(g, edge.m * edge.m) = CMapV(edge.K.data(), edge.m * edge.m);
      hot_.push_back({edge.i, edge.j, edge.kind, edge.m, edge.r, at, g, slots[t], !edge.wrap.empty()});
      at += edge.m;
      g += edge.m * edge.m;
    }
    // robot r's edges as the later robot: hot_[later_at_[r] .. later_at_[r + 1]) (hot_ is sorted so)
    later_at_.assign(N_ + 1, 0);
    for (const EdgeHot &h : hot_) ++later_at_[std::max(h.i, h.j) + 1];
    for (int r = 0; r < N_; ++r) later_at_[r + 1] += later_at_[r];
    for (int i = 0; i < N_; ++i) {
      incidence_at_.push_back(static_cast<int>(incidence_flat_.size()));
      for (const auto &[e, side] : incidence_[i]) incidence_flat_.push_back({e, edges_[e].s, side, edges_[e].kind});
    }
    incidence_at_.push_back(static_cast<int>(incidence_flat_.size()));
    frame_world_.resize(E_);
    std::stable_sort(frame_ends_.begin(), frame_ends_.end(),
                     [](const FrameEnd &a, const FrameEnd &b) { return a.robot < b.robot; });
    for (int at = 0, begin = 0; at <= static_cast<int>(frame_ends_.size()); ++at)
      if (at == static_cast<int>(frame_ends_.size()) || frame_ends_[at].robot != frame_ends_[begin].robot) {
        if (at > begin) frame_groups_.emplace_back(begin, at);
        begin = at;
      }
    kinetic_.assign(N_, 0.0);
    edge_energy_.assign(E_, 0.0);
    const int nL = n_[0];
    if (tracking_) {
      lam_ = CMapM(data_of(lam, nL * nL, "lam (n_L, n_L)"), nL, nL);
      beta_ = CMapV(data_of(beta, N_, "beta (N,)"), N_);
      epsilon_ = CMapV(data_of(epsilon, N_, "epsilon (N,)"), N_);
      if (parent.size() != N_ - 1 || parent_edge.size() != N_ - 1) throw std::invalid_argument("parent: one per follower");
      parent_.assign(parent.data(), parent.data() + N_ - 1);
      parent_edge_.assign(parent_edge.data(), parent_edge.data() + N_ - 1);
      for (int f = 0; f < N_ - 1; ++f) {  // a parent comes before its child (compiled.py: depth-first)
        const int i = f + 1;
        if (parent_[f] < 0 || parent_[f] > f || parent_edge_[f] < 0 || parent_edge_[f] >= E_)
          throw std::invalid_argument("parent: each robot must come after its parent");
        const Edge &edge = edges_[parent_edge_[f]];
        if (!((edge.i == i && edge.j == parent_[f]) || (edge.j == i && edge.i == parent_[f])))
          throw std::invalid_argument("parent_edge: must join the robot and its parent");
        parent_hot_.push_back({edge.i == i ? 0 : 1, edge.s, edge.kind});
      }
      posture_ = CMapV(data_of(postures, M_, "postures (M,)"), M_);
    } else {
      stiffness_ = CMapM(data_of(leader_stiffness, nL * nL, "leader_stiffness (n_L, n_L)"), nL, nL);
    }
    int largest = 0;
    for (int i = 0; i < N_; ++i) largest = std::max(largest, n_[i]);
    // (of the followers with a task-space parent edge: a dynamic one of its own, scratch_at_[i] in scratch_)
    scratch_kind_.assign(N_, DYNAMIC_SCRATCH);
    scratch_at_.assign(N_, -1);
    if (tracking_)
      for (int i = 1; i < N_; ++i) {
        const Edge &edge = edges_[parent_edge_[i - 1]];
        if (edge.kind == SYNC) continue;
        const int nl = n_[parent_[i - 1]];
        const bool small = edge.m <= SMALL && n_[i] <= SMALL && nl <= SMALL;
        if (small && edge.m == 3 && n_[i] >= 3 && nl >= 3) {
          scratch_kind_[i] = ROWS3_SCRATCH;  // (the thread's: Workspace::rows3)
        } else if (small) {
          scratch_kind_[i] = SMALL_SCRATCH;  // (the thread's: Workspace::small)
        } else {
          scratch_at_[i] = static_cast<int>(scratch_.size());
          scratch_.emplace_back().size(edge.m, n_[i], nl);
        }
      }
    sums_.setZero(3 * M_);
    msg_.setZero(2 * M_);
    ref_vel_.setZero(M_);
    ref_acc_.setZero(M_);
    // The ideal world: the plants are the models, reference messages delayed by the law's own
    // delay (0, or 1 for eq. 46) on every edge, neighbour states current, exact sensors.
    plants_ = robots_;
    message_delay_.assign(E_, delayed_ ? 1 : 0);
    state_delay_.assign(E_, 0);
    message_ring_ = delayed_ ? 2 : 1;
    state_ring_ = 1;
    received_.resize(N_);
    for (int i = 1; i < N_ && tracking_; ++i) received_[i].setZero(2 * n_[parent_[i - 1]]);
    msg_hist_.setZero(message_ring_ * 2 * M_);
    Y_.setZero(2 * M_);
    uf_.setZero(largest);
    largest_ = largest;
    all_delayed_ = delayed_;
    build_workspaces();
    warned_.assign(N_, 0);
    for (Vec *w : {&q0_, &v0_, &qs_, &v2_, &v3_, &v4_, &a1_, &a2_, &a3_, &a4_, &tmp_, &tmp2_, &tau_, &zero_, &vel_,
                   &acc_, &gravity_})
      w->setZero(largest);
  }

  Kernel(const Kernel &) = delete;  // the edges map this kernel's own buffers
  Kernel &operator=(const Kernel &) = delete;

  void start(Array X, Array U, Array R, Array ref_p, Array ref_v, Array ref_a, IndexArray rec_k, Array rec_X,
             Array rec_U, Array rec_R, Array rec_V, int record_every, IndexArray message_lost, IndexArray state_lost,
             Array noise_q, Array noise_v, Array rec_Y) {
    faults_.clear();
    X_ = mutable_data_of(X, 2 * M_, "X (2 M)");
    U_ = mutable_data_of(U, M_, "U (M)");
    R_ = mutable_data_of(R, R_size_, "R (Σ m_e)");
    const int nL = n_[0];
    if (ref_p.size() % nL != 0 || ref_v.size() != ref_p.size() || ref_a.size() != ref_p.size())
      throw std::invalid_argument("references: (samples + 1, n_L) each");
    ref_rows_ = ref_p.size() / nL;
    capacity_ = rec_k.size();
    ref_p_ = ref_p.data();
    ref_v_ = ref_v.data();
    ref_a_ = ref_a.data();
    rec_k_ = rec_k.mutable_data();
    // (sample-major rows, see record_robot())
    rec_X_ = mutable_data_of(rec_X, capacity_ * 2 * M_, "rec_X (capacity · 2 M)");
    rec_U_ = mutable_data_of(rec_U, capacity_ * M_, "rec_U (capacity · M)");
    rec_R_ = mutable_data_of(rec_R, capacity_ * R_size_, "rec_R (capacity · Σ m_e)");
    rec_V_ = tracking_ ? nullptr : mutable_data_of(rec_V, capacity_, "rec_V (capacity,)");
    if (record_every < 1) throw std::invalid_argument("record_every: at least 1");
    every_ = record_every;
    count_ = 0;
    rows_now_ = false;
    // a new run: no message from a previous sample, no robot warned yet
    msg_.setZero();
    warned_.assign(N_, 0);
    singular_.clear();
    // the network's and the sensors' draws of this run (empty: none)
    const py::ssize_t S = ref_rows_;
    if (message_lost.size() != 0 && message_lost.size() != S * E_) throw std::invalid_argument("message_lost: (samples + 1, E) or empty");
    if (state_lost.size() != 0 && state_lost.size() != S * E_ * 2) throw std::invalid_argument("state_lost: (samples + 1, E, 2) or empty");
    message_lost_ = message_lost.size() ? message_lost.data() : nullptr;
    state_lost_ = state_lost.size() ? state_lost.data() : nullptr;
    if (sensing_) {
      noise_q_ = data_of(noise_q, S * M_, "noise_q (samples + 1, M)");
      noise_v_ = data_of(noise_v, S * M_, "noise_v (samples + 1, M)");
      rec_Y_ = mutable_data_of(rec_Y, capacity_ * 2 * M_, "rec_Y (capacity · 2 M)");
    } else {
      noise_q_ = noise_v_ = nullptr;
      rec_Y_ = nullptr;
    }
    msg_hist_.setZero();
    for (Vec &r : received_) r.setZero();
    for (Vec &d : delivered_) d.setZero();
    state_hist_.setZero();
    view_ = X_;
    keep_ = py::make_tuple(X, U, R, ref_p, ref_v, ref_a, rec_k, rec_X, rec_U, rec_R, rec_V,
                           py::make_tuple(message_lost, state_lost, noise_q, noise_v, rec_Y));
  }

  // The imperfect world (formation/imperfections/, set once before start): the plants'
  // models (empty: the controllers' own), viscous and Coulomb friction per joint (M, or
  // empty), the per-edge message and state delays (E each, samples), the encoders'
  // resolution (M; sensing on) and whether neighbour states travel over the network.
  void set_world(std::vector<std::shared_ptr<Dynamics>> plants, const Array &viscous, const Array &coulomb,
                 const IndexArray &message_delay, const IndexArray &state_delay, const Array &q_resolution,
                 bool sensing, bool networked) {
    if (!plants.empty()) {
      if (static_cast<int>(plants.size()) != N_) throw std::invalid_argument("plants: one per robot, or none");
      plants_ = clone(plants);
      for (int i = 0; i < N_; ++i)
        if (plants_[i]->nv() != n_[i]) throw std::invalid_argument("plants: each with its robot's nv");
    }
    friction_ = viscous.size() != 0;
    if (friction_) {
      Fv_ = CMapV(data_of(viscous, M_, "viscous (M,)"), M_);
      Fc_ = CMapV(data_of(coulomb, M_, "coulomb (M,)"), M_);
    }
    if (message_delay.size() != E_ || state_delay.size() != E_) throw std::invalid_argument("message_delay, state_delay: one per edge");
    message_delay_.assign(message_delay.data(), message_delay.data() + E_);
    state_delay_.assign(state_delay.data(), state_delay.data() + E_);
    long dm = 0, ds = 0;
    for (int e = 0; e < E_; ++e) {
      if (message_delay_[e] < 0 || state_delay_[e] < 0) throw std::invalid_argument("delays: >= 0 samples");
      dm = std::max(dm, static_cast<long>(message_delay_[e]));
      ds = std::max(ds, static_cast<long>(state_delay_[e]));
    }
    message_ring_ = dm + 1;
    state_ring_ = ds + 1;
    all_delayed_ = E_ > 0;
    for (int e = 0; e < E_; ++e) all_delayed_ = all_delayed_ && message_delay_[e] >= 1;
    msg_hist_.setZero(message_ring_ * 2 * M_);
    sensing_ = sensing;
    if (sensing_) q_resolution_ = CMapV(data_of(q_resolution, M_, "q_resolution (M,)"), M_);
    networked_ = networked;
    build_workspaces();
    if (networked_) {
      state_hist_.setZero(state_ring_ * 2 * M_);
      delivered_.assign(2 * E_, Vec());
      side_edges_.clear();
      side_edges_.resize(2 * E_);
      const int rows = R_size_;
      side_df_.setZero(2 * rows);
      side_dfdot_.setZero(2 * rows);
      side_kdf_.setZero(2 * rows);
      for (int e = 0; e < E_; ++e) {
        const Edge &spec = edges_[e];
        for (int side = 0; side < 2; ++side) {
          delivered_[2 * e + side].setZero(2 * n_[side == 0 ? spec.j : spec.i]);
          Edge &t = side_edges_[2 * e + side];
          t.i = spec.i;
          t.j = spec.j;
          t.kind = spec.kind;
          t.m = spec.m;
          t.r = spec.r;
          t.s = spec.s;
          t.frame[0] = spec.frame[0];
          t.frame[1] = spec.frame[1];
          t.rows = spec.rows;
          t.wrap = spec.wrap;
          const int at = side * rows + spec.s;
          new (&t.offset) CMapV(spec.offset.data(), spec.m);
          new (&t.K) CMapM(spec.K.data(), spec.m, spec.m);
          new (&t.df) MapV(side_df_.data() + at, spec.m);
          new (&t.dfdot) MapV(side_dfdot_.data() + at, spec.m);
          new (&t.kdf) MapV(side_kdf_.data() + at, spec.m);
          for (int end = 0; end < 2; ++end) {
            t.J[end] = spec.J[end];
            t.Jdot[end] = spec.Jdot[end];
            t.JL[end] = spec.JL[end];
            t.JLdot[end] = spec.JLdot[end];
          }
          t.desired_inverse = spec.desired_inverse;
          t.moved = spec.moved;
          t.moved_rate = spec.moved_rate;
        }
      }
    }
  }

  // Threads for the per-robot work of each sample (integration, the laws): 1 (the default) or
  // more; the results are the same bit for bit (each robot's arithmetic does not depend on
  // which thread does it). Needs a build with OpenMP for more than 1.
  void set_threads(int threads) {
    if (threads < 1) throw std::invalid_argument("threads: at least 1");
#ifndef _OPENMP
    if (threads > 1) throw std::invalid_argument("threads: this build of formation._native has no OpenMP; only 1");
#endif
    threads_ = threads;
    build_workspaces();
  }
  int threads() const { return threads_; }
  // On more than one thread, each on a core of its own during run() (the default; _spin_team.hpp).
  void set_pin_threads(bool on) { team_.set_pinning(on); }
  // Four robots of one model per generated call where the library has lanes (the default), or each alone.
  void set_lanes(bool on) {
    use_lanes_ = on;
    build_workspaces();
  }
  // (chunks, robots alone) of the plant's step, for tests and benchmarks.
  std::pair<int, int> plant_lane_plan() const {
    return {static_cast<int>(plant_lanes_.chunks.size()), static_cast<int>(plant_lanes_.single.size())};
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
    struct Fence {
      Kernel &kernel;
      ~Fence() {
        kernel.fence_records();
        kernel.publish_residuals();
      }
    } fence{*this};
    // In blocks that end after each sample k with k % 1024 = 1023, where Python's signals are
    // looked at; on more than one thread each block is one OpenMP region (_spin_team.hpp).
    for (long k = k_begin; k < k_end;) {
      const long stop = std::min(k_end, (k | 1023) + 1);
      const bool integrate_at_k = k > k_begin || integrate_first;
      std::pair<int, long> status;
      if (threads_ > 1) team_.serve(threads_, [&] { status = samples(k, stop, integrate_at_k); });
      else status = samples(k, stop, integrate_at_k);
      if (status.first != OK) return status;
      if (((stop - 1) & 1023) == 1023) {
        py::gil_scoped_acquire acquire;
        if (PyErr_CheckSignals() != 0) throw py::error_already_set();
      }
      k = stop;
    }
    return {OK, k_end - 1};
  }
  // Samples k_begin .. k_end-1 of run (integrating into the first only if integrate_first).
  std::pair<int, long> samples(long k_begin, long k_end, bool integrate_first) {
    for (long k = k_begin; k < k_end; ++k) {
      if (k > k_begin || integrate_first) {
        integrate();
        if (!state_ok()) return {BAD_STATE, k};
      }
      measure(k);
      if (networked_) deliver_states(k);
      if (tracking_) control_tracking(k); else control_regulation(k);
      if (!hold()) return {BAD_TORQUE, k};
      if (k % every_ == 0) {
        if (rows_now_) finish_record(k); else record(k);  // (tracking wrote the rows with the torques)
      }
    }
    return {OK, k_end - 1};
  }
  // R (graph order) from the edges' Δf (slot order), on every way out of run(). The loop itself
  // works in slot order only: R's graph order put edges of both threads into most of its cache
  // lines, written by both every sample (5000 arms, 2 threads, a window where a cache line took
  // 430 ns between the cores: edge_terms 39-43 ms per thread of a 240 ms loop).
  void publish_residuals() {
    for (const EdgeHot &h : hot_)
      for (int c = 0; c < h.m; ++c) R_[h.r + c] = df_all_[h.s + c];
  }
  // The records' non-temporal stores (record_robot) made visible before Python reads them, on every
  // way out of run(): this thread drains its write-combining buffers. (On more than one thread the
  // records are written only inside the team's regions, and every thread of a team fences its
  // own stores before its region ends: spin_team::Team::serve.)
  void fence_records() const {
#if defined(__x86_64__)
    _mm_sfence();
#endif
  }

  long count() const { return count_; }

  // (robot, sample, σ_min) for each follower whose parent-edge Jacobian first fell below the
  // singularity threshold since the last call (Python warns as the per-robot path does).
  std::vector<std::tuple<int, long, double>> take_singularities() {
    std::vector<std::tuple<int, long, double>> out;
    out.swap(singular_);
    // by sample, then robot: the order of the single-threaded loop, whatever the threads did
    std::sort(out.begin(), out.end(), [](const auto &a, const auto &b) {
      return std::make_pair(std::get<1>(a), std::get<0>(a)) < std::make_pair(std::get<1>(b), std::get<0>(b));
    });
    return out;
  }

 private:
  struct Edge {
    int i = 0, j = 0, kind = SYNC, m = 0, r = 0;  // r: the rows' offset in R (the graph's edge order)
    int s = 0;  // the rows' offset in the kernel's own Δf, ḟ, K Δf buffers (child-robot order: see slots)
    int frame[2] = {-1, -1};
    std::vector<int> rows;
    std::vector<int> wrap;  // rows that are angles of continuous joints (wrapped to (−π, π])
    CMapV offset{nullptr, 0};
    CMapM K{nullptr, 0, 0};
    MapV df{nullptr, 0}, dfdot{nullptr, 0}, kdf{nullptr, 0};  // Δf, ḟ, K Δf
    Mat J[2], Jdot[2];  // ∂f/∂q_i, ∂f/∂q_j (frame edges) and their rates
    // frame-pose edges: T_d⁻¹, both frames' world placements, LOCAL Jacobians and their rates,
    // and Ad(T_i⁻¹ T_j) J_j^L with its rate (scratch of this edge's own)
    pin::SE3 desired_inverse = pin::SE3::Identity(), T[2] = {pin::SE3::Identity(), pin::SE3::Identity()};
    Mat JL[2], JLdot[2], moved, moved_rate;
  };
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
      for (MJ *x : {&J, &Jd}) x->setZero(m, n);
      for (MJ *x : {&Jl, &Jld}) x->setZero(m, nl);
      for (MG *x : {&gram, &gram_rate, &gram_plain, &inverse}) x->setZero(g, g);
      for (VM *x : {&df, &dfdot, &y, &yd}) x->setZero(m);
      for (VN *x : {&w, &wdot}) x->setZero(nl);
      for (VN *x : {&z, &zdot, &posture_v, &posture_a, &p1, &p2}) x->setZero(n);
      for (VG *x : {&g1, &g2, &g3}) x->setZero(g);
      lu = Eigen::PartialPivLU<MG>(g);
      eigen = Eigen::SelfAdjointEigenSolver<MG>(g);
      llt = Eigen::LLT<MG>(g);
    }
  };
  // At most 7 × 7, stored inline: Eigen then multiplies them with coefficient loops (its small-
  // product mode, below 8) instead of its blocked GEMM/GEMV kernels, whose dispatch cost more than
  // the arithmetic at 3 × 7 (a task-space follower's propagation was 44 % of UR5 + 2 Pandas' loop).
  static constexpr int SMALL = 7;
  using SmallMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, SMALL, SMALL>;
  using SmallVec = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, SMALL, 1>;
  using Scratch = ScratchOf<Mat, Mat, Vec, Vec, Vec>;
  using SmallScratch = ScratchOf<SmallMat, SmallMat, SmallVec, SmallVec, SmallVec>;
  // The usual task-space edge: a frame's position (3 rows) on an arm of 3 to 7 joints. With the rows
  // fixed, Eigen unrolls every product's inner loop over them and G, G⁻¹ are 3 × 3 (no loops).
  using Rows3Mat = Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::ColMajor, 3, SMALL>;
  using Rows3Scratch = ScratchOf<Rows3Mat, Eigen::Matrix3d, Eigen::Vector3d, SmallVec, Eigen::Vector3d>;
  enum ScratchKind : char { DYNAMIC_SCRATCH, SMALL_SCRATCH, ROWS3_SCRATCH };
  struct FrameEnd {
    int robot, edge, side;
  };
  // A lane call's robots (see plan_lanes).
  struct Chunk {
    int robot[4];
    int count;  // robots of the chunk's own (the first count lanes)
  };
  struct LanePlan {
    std::vector<Chunk> chunks;
    std::vector<int> single;
  };
  // One thread's scratch: its own copies of the models (their Data are scratch) and vectors.
  struct Workspace {
    std::vector<std::shared_ptr<Dynamics>> robots, plants;
    Vec q0, v0, qs, v2, v3, v4, a1, a2, a3, a4, tmp, tmp2, tau, zero, vel, acc, uf;
    Vec lane;  // a lane call's gathered arrays: 5 of 4 × (largest n)
    Mat fJ, fJdot;  // 3 × (largest n): a frame's Jacobian and its rate
    SmallScratch small;  // a task-space follower's propagation (propagate_task), m, n, n_l ≤ SMALL ...
    Rows3Scratch rows3;  // ... and with m = 3 and 3 ≤ n, n_l ≤ SMALL
  };

  static std::vector<std::shared_ptr<Dynamics>> clone(const std::vector<std::shared_ptr<Dynamics>> &robots) {
    // This kernel's own copies of the models (robots that shared one still share one copy).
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

  // What the laws see (the measured state, view_ = Y_, with sensing; else the true X_) ...
  MapV q(int i) { return MapV(view_ + o_[i], n_[i]); }
  MapV v(int i) { return MapV(view_ + M_ + o_[i], n_[i]); }
  // ... and what the plant is (integration, the state limit, the records).
  MapV xq(int i) { return MapV(X_ + o_[i], n_[i]); }
  MapV xv(int i) { return MapV(X_ + M_ + o_[i], n_[i]); }
  MapV u(int i) { return MapV(U_ + o_[i], n_[i]); }

  // Edge e as the robot at its end `side` sees it: the shared terms, or (neighbour states over
  // the network) that end's own (side_terms).
  const Edge &terms(int e, int side) const { return networked_ ? side_edges_[2 * e + side] : edges_[e]; }

  // The sensors (formation/imperfections/sensing.py): Y = [Q(q + n_q); q̇ + n_v] at sample k, which
  // the laws then see (view_); without sensing they see X itself.
  void measure(long k) {
    if (!sensing_) {
      view_ = X_;
      return;
    }
    const double *nq = noise_q_ + k * M_, *nv = noise_v_ + k * M_;
    for (int c = 0; c < M_; ++c) {
      double y = X_[c] + nq[c];
      const double d = q_resolution_[c];
      if (d > 0.0) y = std::nearbyint(y / d) * d;  // round half to even, as NumPy's round
      Y_[c] = y;
      Y_[M_ + c] = X_[M_ + c] + nv[c];
    }
    view_ = Y_.data();
  }

  // The state messages of sample k (network.py's Delivery): the robot at edge e's end `side`
  // receives the other end's measured state of k − d_e (the first before that), or keeps the
  // last one received when this one is lost.
  void deliver_states(long k) {
    state_hist_.segment((k % state_ring_) * 2 * M_, 2 * M_) = CMapV(view_, 2 * M_);
    for (int e = 0; e < E_; ++e)
      for (int side = 0; side < 2; ++side) {
        if (k != 0 && state_lost_ != nullptr && state_lost_[(k * E_ + e) * 2 + side] != 0) continue;
        const int other = side == 0 ? edges_[e].j : edges_[e].i, n = n_[other];
        const long src = std::max(k - static_cast<long>(state_delay_[e]), 0L);
        const double *from = state_hist_.data() + (src % state_ring_) * 2 * M_;
        Vec &d = delivered_[2 * e + side];
        d.head(n) = CMapV(from + o_[other], n);
        d.tail(n) = CMapV(from + M_ + o_[other], n);
      }
  }

  // Every edge from each end's side: its own measured state and the neighbour state it received.
  void side_terms(bool rates) {
    for_each(0, E_, [&](int e, Workspace &w) {
      Eigen::Vector3d p, world[2];
      const Edge &spec = edges_[e];
      for (int side = 0; side < 2; ++side) {
        Edge &t = side_edges_[2 * e + side];
        const Vec &d = delivered_[2 * e + side];
        const int other = side == 0 ? spec.j : spec.i, no = n_[other];
        const CMapV dq(d.data(), no), dv(d.data() + no, no);
        const int own = side == 0 ? spec.i : spec.j;
        const MapV oq = q(own), ov = v(own);
        const Eigen::Ref<const Vec> qi = side == 0 ? Eigen::Ref<const Vec>(oq) : Eigen::Ref<const Vec>(dq);
        const Eigen::Ref<const Vec> vi = side == 0 ? Eigen::Ref<const Vec>(ov) : Eigen::Ref<const Vec>(dv);
        const Eigen::Ref<const Vec> qj = side == 0 ? Eigen::Ref<const Vec>(dq) : Eigen::Ref<const Vec>(oq);
        const Eigen::Ref<const Vec> vj = side == 0 ? Eigen::Ref<const Vec>(dv) : Eigen::Ref<const Vec>(ov);
        if (spec.kind == SYNC) {
          t.df = qi - qj - spec.offset;
          for (int row : spec.wrap) t.df(row) = wrap_angle(t.df(row));
          if (rates) t.dfdot = vi - vj;
        } else if (spec.kind == FRAME_POSE) {
          for (int end = 0; end < 2; ++end) {
            const int robot = end == 0 ? spec.i : spec.j;
            w.robots[robot]->kinematics(end == 0 ? qi : qj, end == 0 ? vi : vj);
            pose_end(*w.robots[robot], robot, t, end);
          }
          pose_terms(t, vi, vj, rates);
          if (rates) {
            t.dfdot.noalias() = t.J[0] * vi;
            t.dfdot.noalias() += t.J[1] * vj;
          }
        } else {
          for (int end = 0; end < 2; ++end) {
            const int robot = end == 0 ? spec.i : spec.j;
            const int n = n_[robot];
            w.robots[robot]->kinematics(end == 0 ? qi : qj, end == 0 ? vi : vj);
            auto Jp = w.fJ.leftCols(n), Jpdot = w.fJdot.leftCols(n);
            w.robots[robot]->frame(spec.frame[end], p, Jp, Jpdot);
            world[end] = Rb_[robot] * p + tb_[robot];
            const double sign = end == 0 ? 1.0 : -1.0;
            for (int row = 0; row < spec.m; ++row) {
              const int axis = spec.rows[row];
              t.J[end].row(row).noalias() = sign * (Rb_[robot].row(axis) * Jp);
              t.Jdot[end].row(row).noalias() = sign * (Rb_[robot].row(axis) * Jpdot);
            }
          }
          for (int row = 0; row < spec.m; ++row)
            t.df(row) = world[0](spec.rows[row]) - world[1](spec.rows[row]) - spec.offset(row);
          if (rates) {
            t.dfdot.noalias() = t.J[0] * vi;
            t.dfdot.noalias() += t.J[1] * vj;
          }
        }
        t.kdf.noalias() = spec.K * t.df;
      }
    });
  }

  // Δf_e, ḟ_e, K_e Δf_e and (frame edges) the Jacobians of both ends and their rates.
  void edge_terms(bool rates) {
    // frame ends grouped by robot (one kinematics pass per robot; robots in parallel)
    for_each(0, static_cast<int>(frame_groups_.size()), [&](int g, Workspace &w) {
      Eigen::Vector3d p;
      const auto [begin, end_] = frame_groups_[g];
      const int robot = frame_ends_[begin].robot, n = n_[robot];
      Dynamics &model = *w.robots[robot];
      model.kinematics(q(robot), v(robot));
      for (int at = begin; at < end_; ++at) {
        const FrameEnd &end = frame_ends_[at];
        Edge &edge = edges_[end.edge];
        if (edge.kind == FRAME_POSE) {
          pose_end(model, robot, edge, end.side);
          continue;
        }
        auto Jp = w.fJ.leftCols(n), Jpdot = w.fJdot.leftCols(n);  // (no reallocation per robot)
        model.frame(edge.frame[end.side], p, Jp, Jpdot);
        const Eigen::Vector3d world = Rb_[robot] * p + tb_[robot];
        const double sign = end.side == 0 ? 1.0 : -1.0;  // f = S (p_i − p_j) − d
        for (int row = 0; row < edge.m; ++row) {
          const int axis = edge.rows[row];
          edge.J[end.side].row(row).noalias() = sign * (Rb_[robot].row(axis) * Jp);
          edge.Jdot[end.side].row(row).noalias() = sign * (Rb_[robot].row(axis) * Jpdot);
        }
        frame_world_[slot_of_edge_[end.edge]][end.side] = world;
      }
    });
    for_each(0, E_, [&](int t, Workspace &) {  // in slot order
      const EdgeHot &h = hot_[t];
      if (h.kind == SYNC) {  // the flat buffers the Edge struct maps, without touching the struct
        with_joints(h.m, [&](auto N) {
          double *df = df_all_.data() + h.s, *kdf = kdf_all_.data() + h.s;
          const double *qi = view_ + o_[h.i], *qj = view_ + o_[h.j], *offset = offset_slot_.data() + h.s;
          for (int c = 0; c < N; ++c) df[c] = qi[c] - qj[c] - offset[c];
          if (h.wraps)
            for (int row : edges_[h.e].wrap) df[row] = wrap_angle(df[row]);
          if (rates) {
            double *dfdot = dfdot_all_.data() + h.s;
            const double *vi = view_ + M_ + o_[h.i], *vj = view_ + M_ + o_[h.j];
            for (int c = 0; c < N; ++c) dfdot[c] = vi[c] - vj[c];
          }
          product(kdf, gains_slot_.data() + h.g, df, N);
        });
        return;
      }
      const int e = h.e;
      Edge &edge = edges_[e];
      {
        if (edge.kind == FRAME_POSE) {
          pose_terms(edge, v(edge.i), v(edge.j), rates);
        } else {
          const Eigen::Vector3d &pi = frame_world_[t][0], &pj = frame_world_[t][1];
          for (int row = 0; row < edge.m; ++row) edge.df(row) = pi(edge.rows[row]) - pj(edge.rows[row]) - edge.offset(row);
        }
        if (rates) {
          edge.dfdot.noalias() = edge.J[0] * v(edge.i);
          edge.dfdot.noalias() += edge.J[1] * v(edge.j);
        }
      }
      edge.kdf.noalias() = edge.K * edge.df;
    });
  }

  // End `side` of frame-pose edge `edge` from `robot`'s model after its kinematics(q, v): the
  // frame's world placement (base placement applied, as Robot.frame_placement), J^L and J̇^L.
  void pose_end(Dynamics &model, int robot, Edge &edge, int side) {
    Eigen::Matrix3d R;
    Eigen::Vector3d p;
    model.frame_pose(edge.frame[side], R, p, edge.JL[side], edge.JLdot[side]);
    edge.T[side] = pin::SE3(Rb_[robot] * R, Rb_[robot] * p + tb_[robot]);
  }

  // Frame-pose edge t from its ends (pose_end), as formation.constraints.FramePoseOffset:
  // Δf = log6(E), E = T_d⁻¹ T_j⁻¹ T_i; J_ij = Jlog6(E) J_i^L, J_ji = −Jlog6(E) Ad(X) J_j^L with
  // X = T_i⁻¹ T_j; with `rates` their exact derivatives along (q̇_i, q̇_j) = (vi, vj):
  // J̇_ij = J̇log6 J_i^L + Jlog6 J̇_i^L, J̇_ji = −(J̇log6 Ad(X) J_j^L + Jlog6 (Ȧd(X) J_j^L + Ad(X) J̇_j^L)),
  // J̇log6 along E's body twist ξ = ν_i − Ad(X) ν_j, Ȧd(X) = Ad(X) ad(ν_j) − ad(ν_i) Ad(X).
  static void pose_terms(Edge &t, const Eigen::Ref<const Vec> &vi, const Eigen::Ref<const Vec> &vj, bool rates) {
    const pin::SE3 j_T_i = t.T[1].actInv(t.T[0]);
    const pin::SE3 E = t.desired_inverse * j_T_i;
    t.df = pin::log6(E).toVector();
    const Log6Blocks blocks(E);
    Matrix6 jlog;
    blocks.jlog6(jlog);
    const Matrix6 adjoint = j_T_i.inverse().toActionMatrix();
    t.moved.noalias() = adjoint * t.JL[1];
    t.J[0].noalias() = jlog * t.JL[0];
    t.J[1].noalias() = -(jlog * t.moved);
    if (!rates) return;
    const Vector6 twist_i = t.JL[0] * vi, twist_j = t.JL[1] * vj;
    Matrix6 jlog_rate;
    blocks.rate(E, twist_i - adjoint * twist_j, jlog_rate);
    const Matrix6 adjoint_rate = adjoint * motion_cross(twist_j) - motion_cross(twist_i) * adjoint;
    t.Jdot[0].noalias() = jlog_rate * t.JL[0];
    t.Jdot[0].noalias() += jlog * t.JLdot[0];
    t.moved_rate.noalias() = adjoint_rate * t.JL[1];
    t.moved_rate.noalias() += adjoint * t.JLdot[1];
    t.Jdot[1].noalias() = -(jlog_rate * t.moved);
    t.Jdot[1].noalias() -= jlog * t.moved_rate;
  }

  // Robot i's Σ_j J_ijᵀ Δf_ij, d/dt Σ_j J_ijᵀ Δf_ij and Σ_j J_ijᵀ K_ij Δf_ij: three n_i-blocks of
  // sums_, side by side at 3 o_i (one robot's sums contiguous).
  MapV direction(int i) { return MapV(sums_.data() + 3 * o_[i], n_[i]); }
  MapV direction_rate(int i) { return MapV(sums_.data() + 3 * o_[i] + n_[i], n_[i]); }
  MapV feedback(int i) { return MapV(sums_.data() + 3 * o_[i] + 2 * n_[i], n_[i]); }

  // Robot i's message (q̇_ip, q̈_ip) in a message buffer: side by side at 2 o_i.
  MapV message_velocity(double *buffer, int i) { return MapV(buffer + 2 * o_[i], n_[i]); }
  MapV message_acceleration(double *buffer, int i) { return MapV(buffer + 2 * o_[i] + n_[i], n_[i]); }

  // The sums above over robot i's edges (only the feedback one without `rates`). Joint
  // synchronisations (J = ±I) read the flat Δf, ḟ, K Δf buffers directly: S ± x, as Eigen's
  // S += (±1) x, the same to the bit.
  void robot_sums(int i, bool rates) {
    with_joints(n_[i], [&](auto N) { robot_sums_n(i, rates, N); });
  }
  template <typename Joints>
  void robot_sums_n(int i, bool rates, Joints N) {
    const int n = N;
    double *s0 = sums_.data() + 3 * o_[i], *s1 = s0 + n, *s2 = s1 + n;
    for (int k = 0; k < N; ++k) s2[k] = 0.0;
    if (rates)
      for (int k = 0; k < N; ++k) s0[k] = s1[k] = 0.0;
    const double *df_base = (networked_ ? side_df_ : df_all_).data();
    const double *dfdot_base = (networked_ ? side_dfdot_ : dfdot_all_).data();
    const double *kdf_base = (networked_ ? side_kdf_ : kdf_all_).data();
    for (int at = incidence_at_[i]; at < incidence_at_[i + 1]; ++at) {
      const Incidence &c = incidence_flat_[at];
      if (c.kind == SYNC) {
        const int shift = (networked_ ? c.side * R_size_ : 0) + c.s;  // side_terms' per-end copies, or the shared terms
        const double *df = df_base + shift, *dfdot = dfdot_base + shift, *kdf = kdf_base + shift;
        if (c.side == 0) {
          for (int k = 0; k < N; ++k) s2[k] += kdf[k];
          if (rates)
            for (int k = 0; k < N; ++k) {
              s0[k] += df[k];
              s1[k] += dfdot[k];
            }
        } else {
          for (int k = 0; k < N; ++k) s2[k] -= kdf[k];
          if (rates)
            for (int k = 0; k < N; ++k) {
              s0[k] -= df[k];
              s1[k] -= dfdot[k];
            }
        }
        continue;
      }
      const Edge &edge = terms(c.e, c.side);
      auto S0 = direction(i), S1 = direction_rate(i), S2 = feedback(i);
      S2.noalias() += edge.J[c.side].transpose() * edge.kdf;
      if (!rates) continue;
      S0.noalias() += edge.J[c.side].transpose() * edge.df;
      S1.noalias() += edge.Jdot[c.side].transpose() * edge.df;
      S1.noalias() += edge.J[c.side].transpose() * edge.dfdot;
    }
  }

  // Eq. 11: u_i = G_i − B_i q̇_i − Σ_j J_ijᵀ K_ij Δf_ij (− A_L Δq_L at the leader).
  void control_regulation(long k) {
    if (networked_) side_terms(false); else edge_terms(false);
    const int nL = n_[0];
    leader_error_ = q(0) - CMapV(ref_p_ + k * nL, nL);
    for (int c : wrap_joints_[0]) leader_error_(c) = wrap_angle(leader_error_(c));
    for_robots(0, N_, [&](int i, Workspace &w) {
      robot_sums(i, false);
      const int n = n_[i];
      w.tau.head(n) = w.robots[i]->rnea(q(i), w.zero.head(n), w.zero.head(n));  // G(q)
      subtract_product(U_ + o_[i], w.tau.data(), damping_all_.data() + damping_at_[i], v(i).data(), n);  // G − B q̇
      u(i) -= feedback(i);
      if (i == 0) u(0).noalias() -= stiffness_ * leader_error_;  // the leader's A_L Δq_L
      hold_robot(i);
    });
  }

  // Eqs. 28-35 (instant) and 46 (delayed), as formation/control/tracking.py.
  void control_tracking(long k) {
    if (networked_) side_terms(true); else edge_terms(true);
    const int nL = n_[0];
    // This sample's messages go straight into their slot of the ring that later samples read
    // (a copy of all 2 M of them afterwards, on one thread, cost more than their computation at
    // thousands of robots: every line crossed between the cores twice).
    msg_now_ = message_ring_ > 1 ? msg_hist_.data() + (k % message_ring_) * 2 * M_ : msg_.data();
    // The leader's message (eq. 28): [q̇_Lp, q̈_Lp] = [q̇_Ld, q̈_Ld] − λ [Δq_L, Δq̇_L].
    leader_error_ = q(0) - CMapV(ref_p_ + k * nL, nL);
    for (int c : wrap_joints_[0]) leader_error_(c) = wrap_angle(leader_error_(c));
    leader_rate_error_ = v(0) - CMapV(ref_v_ + k * nL, nL);
    message_velocity(msg_now_, 0) = CMapV(ref_v_ + k * nL, nL);
    message_velocity(msg_now_, 0).noalias() -= lam_ * leader_error_;
    message_acceleration(msg_now_, 0) = CMapV(ref_a_ + k * nL, nL);
    message_acceleration(msg_now_, 0).noalias() -= lam_ * leader_rate_error_;
    tracking_reference(0, k, work_[0]);
    // Every message from an earlier sample: the followers' references have no order among them
    // (they go with the torques below). Else parents' messages first: robot order, or each
    // thread its run of the followers (references_on_threads).
    const bool at_once = all_delayed_ && k > 0;
    if (!at_once) {
      if (threads_ > 1 && team_.active()) references_on_threads(k);
      else for (int i = 1; i < N_; ++i) tracking_reference(i, k, work_[0]);  // (parents first)
    }
    // This sample's record rows go with the torques where the records are of what the laws saw
    // (no sensors, no network: else record() recomputes the true residuals).
    rows_now_ = k % every_ == 0 && !sensing_ && !networked_;
    if (rows_now_ && count_ >= capacity_) throw std::logic_error("recording arrays are full");
    // The torques need no message: four robots of one model per generated call (law_lanes_). Each
    // robot's reference (when at_once), torque and record in one pass over its data, not three.
    for_each(0, static_cast<int>(law_lanes_.chunks.size()), [&](int c, Workspace &w) {
      const Chunk &chunk = law_lanes_.chunks[c];
      if (at_once)
        for (int l = 0; l < chunk.count; ++l)
          if (chunk.robot[l] > 0) tracking_reference(chunk.robot[l], k, w);
      tracking_torque_chunk(chunk, w);
      if (rows_now_)
        for (int l = 0; l < chunk.count; ++l) record_robot(chunk.robot[l]);
    });
    for_each(0, static_cast<int>(law_lanes_.single.size()), [&](int at, Workspace &w) {
      const int i = law_lanes_.single[at];
      if (at_once && i > 0) tracking_reference(i, k, w);
      tracking_torque(i, w);
      if (rows_now_) record_robot(i);
    });
  }

  // Robot i's nominal reference q̇_r, q̈_r into ref_vel_, ref_acc_ (and, for a follower, its
  // message) at sample k: eqs. 29, 33 (propagation: 31-32, or 46).
  void tracking_reference(int i, long k, Workspace &w) {
    with_joints(n_[i], [&](auto N) { tracking_reference_n(i, k, w, N); });  // one dispatch on n for the whole robot
  }
  template <typename Joints>
  void tracking_reference_n(int i, long k, Workspace &w, Joints N) {
    const int n = N;
    robot_sums_n(i, true, N);
    Posture posture;
    if (i > 0) {
      const Vec &incoming = receive_message(i, k);
      if (parent_hot_[i - 1].kind == SYNC) propagate_sync_n(i, incoming, N); else posture = propagate_task(i, k, incoming, w);
    }
    // [q̇_r, q̈_r] = [q̇_p, q̈_p] − β_i [J_iᵀΔf_i, d/dt J_iᵀΔf_i]  (loops: at a few joints Eigen's
    // dynamic-size expressions cost more than their arithmetic)
    const double beta = beta_[i];
    const double *__restrict pv = msg_now_ + 2 * o_[i], *__restrict pa = pv + n;
    const double *__restrict d0 = sums_.data() + 3 * o_[i], *__restrict d1 = d0 + n;
    double *__restrict vel = ref_vel_.data() + o_[i], *__restrict acc = ref_acc_.data() + o_[i];
    for (int c = 0; c < N; ++c) {
      vel[c] = pv[c] - beta * d0[c];
      acc[c] = pa[c] - beta * d1[c];
    }
    if (posture.v != nullptr)
      for (int c = 0; c < N; ++c) {
        vel[c] += posture.v[c];
        acc[c] += posture.a[c];
      }
  }

  // u = H q̈_r + C(q, q̇) q̇_r + G − B s − K J_iᵀΔf_i, s = q̇ − q̇_r (eqs. 30, 35); the first three
  // terms by polarisation: 5/4 rnea(q, (q̇ + q̇_r)/√5, 4 q̈_r/5) − 1/4 rnea(q, s, 0) (one
  // generated call).
  void tracking_torque(int i, Workspace &w) {
    constexpr double c1 = 1.25, c2 = -0.25;
    const double alpha = 1.0 / std::sqrt(5.0);
    const int n = n_[i];
    const CMapV vel(ref_vel_.data() + o_[i], n), acc(ref_acc_.data() + o_[i], n);
    auto s = w.tmp.head(n), x1 = w.tmp2.head(n), scaled = w.acc.head(n);
    {
      const double *vi = view_ + M_ + o_[i];
      for (int c = 0; c < n; ++c) s[c] = vi[c] - vel[c];
    }
    Dynamics &robot = *w.robots[i];
    if (robot.generated()) {
      w.tau.head(n) = robot.polarised(q(i), v(i), vel, acc);
    } else {
      x1 = alpha * (v(i) + vel);
      scaled = acc / c1;
      w.tau.head(n) = c1 * robot.rnea(q(i), x1, scaled);
      w.tau.head(n) += c2 * robot.rnea(q(i), s, w.zero.head(n));
    }
    finish_torque(i, w.tau.data(), s.data());
  }

  // tracking_torque for the four robots of chunk c: one formation_rnea_polarised_4 call.
  void tracking_torque_chunk(const Chunk &c, Workspace &w) {
    with_joints(n_[c.robot[0]], [&](auto N) {
      const int n = N;
      double *Q = w.lane.data(), *V = Q + 4 * n, *W = V + 4 * n, *A = W + 4 * n, *out = A + 4 * n;
      for (int l = 0; l < 4; ++l) {
        const int o = o_[c.robot[l]];
        for (int k = 0; k < N; ++k) {
          Q[4 * k + l] = view_[o + k];
          V[4 * k + l] = view_[M_ + o + k];
          W[4 * k + l] = ref_vel_[o + k];
          A[4 * k + l] = ref_acc_[o + k];
        }
      }
      w.robots[c.robot[0]]->polarised4(Q, V, W, A, out);
      double *tau = w.tau.data(), *s = w.tmp.data();
      for (int l = 0; l < c.count; ++l) {
        const int i = c.robot[l], o = o_[i];
        for (int k = 0; k < N; ++k) {
          tau[k] = out[4 * k + l];
          s[k] = view_[M_ + o + k] - ref_vel_[o + k];
        }
        finish_torque_n(i, tau, s, N);
      }
    });
  }

  // u_i = τ − B_i s − Σ_j J_ijᵀ K_ij Δf_ij, from the dynamics' τ and the sliding vector s.
  // (saturated here: the torque pass runs in the threads)
  void finish_torque(int i, const double *tau, const double *s) {
    with_joints(n_[i], [&](auto N) { finish_torque_n(i, tau, s, N); });
  }
  template <typename Joints>
  void finish_torque_n(int i, const double *tau, const double *s, Joints N) {
    double *u = U_ + o_[i];
    subtract_product(u, tau, damping_all_.data() + damping_at_[i], s, N);  // τ − B s
    const double *fb = sums_.data() + 3 * o_[i] + 2 * int(N);
    for (int c = 0; c < N; ++c) u[c] -= fb[c];
    hold_robot(i);
  }

  // out = K x, K square (m × m, column-major), column by column; out must not overlap x.
  // (m: an int, or with_joints' compile-time count; at a few joints a loop costs less than Eigen's GEMV)
  template <typename Joints>
  static void product(double *out, const double *K, const double *x, Joints m) {
    for (int r = 0; r < m; ++r) out[r] = 0.0;
    for (int c = 0; c < m; ++c) {
      const double xc = x[c], *column = K + static_cast<std::ptrdiff_t>(int(m)) * c;
      for (int r = 0; r < m; ++r) out[r] += column[r] * xc;
    }
  }
  // out = a − B x, B square (n × n, column-major), column by column; out must not overlap a or x.
  template <typename Joints>
  static void subtract_product(double *out, const double *a, const double *B, const double *x, Joints n) {
    for (int r = 0; r < n; ++r) out[r] = a[r];
    for (int c = 0; c < n; ++c) {
      const double xc = x[c], *column = B + static_cast<std::ptrdiff_t>(int(n)) * c;
      for (int r = 0; r < n; ++r) out[r] -= column[r] * xc;
    }
  }
  // The parent's message child i uses at sample k: sent d_e samples ago (the first one
  // before that), or the last one received if this one is lost (network.py's Delivery).
  const Vec &receive_message(int i, long k) {
    const int e = static_cast<int>(parent_edge_[i - 1]), l = static_cast<int>(parent_[i - 1]);
    const int nl = n_[l];
    if (k == 0 || message_lost_ == nullptr || message_lost_[k * E_ + e] == 0) {
      const long src = std::max(k - message_delay_[e], 0L);
      const double *from = src == k ? msg_now_ : msg_hist_.data() + (src % message_ring_) * 2 * M_;
      const double *message = from + 2 * o_[l];
      double *to = received_[i].data();
      with_joints(nl, [&](auto N) {
        for (int c = 0; c < 2 * N; ++c) to[c] = message[c];
      });
    }
    return received_[i];
  }

  // A follower's posture terms N z and d/dt (N z) (n each, in its scratch), or none (null).
  struct Posture {
    const double *v = nullptr, *a = nullptr;
  };
  // Follower i's message (eq. 32 bracketed as 46) from its parent's over a task-space parent edge
  // (propagate_sync_n for a joint-synchronisation one), and its posture task, in a scratch: the
  // thread's own where the sizes are at most SMALL (sized anew only when they change), else
  // the follower's. (Every entry is written before it is read, so whose scratch it is changes
  // no result. One scratch per follower was 5.8 KB (3 rows: 2 KB), at 5000 arms 29 MB; the loop
  // waited on memory: 2.0 µs per robot-step against 0.76 at 50 arms, 2-DOF arms, 2-row edges.)
  Posture propagate_task(int i, long k, const Vec &incoming, Workspace &ws) {
    switch (scratch_kind_[i]) {
      case ROWS3_SCRATCH:
        ws.rows3.fit(3, n_[i], n_[parent_[i - 1]]);
        return propagate_task_in(i, k, incoming, ws.rows3);
      case SMALL_SCRATCH:
        ws.small.fit(edges_[parent_edge_[i - 1]].m, n_[i], n_[parent_[i - 1]]);
        return propagate_task_in(i, k, incoming, ws.small);
      default: return propagate_task_in(i, k, incoming, scratch_[scratch_at_[i]]);
    }
  }
  // ... in w: a Scratch, SmallScratch or Rows3Scratch.
  template <typename S>
  Posture propagate_task_in(int i, long k, const Vec &incoming, S &w) {
    const int f = i - 1, l = static_cast<int>(parent_[f]);
    const int own = parent_hot_[f].own, other = 1 - own;
    const int n = n_[i], nl = n_[l];
    const double eps = epsilon_[i];
    const Edge &edge = terms(static_cast<int>(parent_edge_[f]), own);
    auto out_v = message_velocity(msg_now_, i), out_a = message_acceleration(msg_now_, i);
    const auto src_v = incoming.head(nl), src_a = incoming.tail(nl);
    w.J = edge.J[own];  // (copies: a few dozen doubles, into the scratch's own type)
    w.Jd = edge.Jdot[own];
    w.Jl = edge.J[other];
    w.Jld = edge.Jdot[other];
    w.df = edge.df;
    w.dfdot = edge.dfdot;
    // J⁺ and its rate enter only multiplied by vectors, so they are applied, never formed:
    // J⁺ (J_l w), d/dt J⁺ (J_l w), ... (matrix-vector products of m × n, where forming the n × n_l
    // projector and the n × n null-space matrix and their rates took most of the arithmetic).
    const bool wide = edge.m <= n;
    damped_gram(w, wide);
    w.w = src_v;
    w.w.noalias() += eps * (w.Jl.transpose() * w.df);
    w.wdot = src_a;
    w.wdot.noalias() += eps * (w.Jld.transpose() * w.df);
    w.wdot.noalias() += eps * (w.Jl.transpose() * w.dfdot);
    // q̇_ip = −J⁺ J_l w, q̈_ip = −(d/dt J⁺) J_l w − J⁺ (J̇_l w + J_l ẇ)
    w.y.noalias() = w.Jl * w.w;
    w.yd.noalias() = w.Jld * w.w;
    w.yd.noalias() += w.Jl * w.wdot;
    apply_pinv(w, w.y, w.p1, wide);
    out_v = -w.p1;
    apply_pinv_rate(w, w.y, w.p1, wide);
    apply_pinv(w, w.yd, w.p2, wide);
    out_a = -w.p1 - w.p2;
    check_singularity(i, k, w, wide);
    if (posture_gain_ > 0.0 && n > edge.m) {  // q̇_ir += N z, N = I − J⁺J, z = −k_n (q − q_posture)
      w.z = q(i) - posture_.segment(o_[i], n);
      for (int c : wrap_joints_[i]) w.z(c) = wrap_angle(w.z(c));
      w.z *= -posture_gain_;
      w.zdot = -posture_gain_ * v(i);
      // N z = z − J⁺ (J z); d/dt (N z) = ż − (d/dt J⁺)(J z) − J⁺ (J̇ z + J ż)
      w.y.noalias() = w.J * w.z;
      w.yd.noalias() = w.Jd * w.z;
      w.yd.noalias() += w.J * w.zdot;
      apply_pinv(w, w.y, w.p1, wide);
      w.posture_v = w.z - w.p1;
      apply_pinv_rate(w, w.y, w.p1, wide);
      apply_pinv(w, w.yd, w.p2, wide);
      w.posture_a = w.zdot - w.p1 - w.p2;
      return {w.posture_v.data(), w.posture_a.data()};
    }
    return {};
  }

  // propagate for a joint-synchronisation parent edge (n = n_l), from the slot buffers as
  // robot_sums (not the Edge struct): J_il = σ I, J_li = −σ I, so q̇_ip = (q̇_lp − σ ε Δf) / (1 + μ²).
  template <typename Joints>
  void propagate_sync_n(int i, const Vec &incoming, Joints N) {
    const ParentHot &ph = parent_hot_[i - 1];
    const double sigma = ph.own == 0 ? 1.0 : -1.0, scale = 1.0 / (1.0 + mu_ * mu_), se = sigma * epsilon_[i];
    const int shift = (networked_ ? ph.own * R_size_ : 0) + ph.s;
    const double *__restrict df = (networked_ ? side_df_ : df_all_).data() + shift;
    const double *__restrict dfdot = (networked_ ? side_dfdot_ : dfdot_all_).data() + shift;
    const double *__restrict src_v = incoming.data(), *__restrict src_a = src_v + int(N);
    double *__restrict out_v = msg_now_ + 2 * o_[i], *__restrict out_a = out_v + int(N);
    for (int c = 0; c < N; ++c) {
      out_v[c] = (src_v[c] - se * df[c]) * scale;
      out_a[c] = (src_a[c] - se * dfdot[c]) * scale;
    }
  }

  // The damped Gram matrix of J = w.J, its inverse and its rate (formation/linalg.py's damped
  // pseudo-inverse): wide or square J (m ≤ n): G = J Jᵀ + μ² I, J⁺ = Jᵀ G⁻¹; tall: G = Jᵀ J + μ² I,
  // J⁺ = G⁻¹ Jᵀ; Ġ along J̇ = w.Jd.
  template <typename S>
  void damped_gram(S &w, bool wide) {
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
    w.gram.diagonal().array() += mu_ * mu_;
    invert(w);
  }
  // out = J⁺ x (x: m, out: n): Jᵀ (G⁻¹ x) for a wide J, G⁻¹ (Jᵀ x) for a tall one.
  template <typename S, typename X, typename O>
  static void apply_pinv(S &w, const X &x, O &out, bool wide) {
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
  static void apply_pinv_rate(S &w, const X &x, O &out, bool wide) {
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

  // w.inverse = w.gram⁻¹ (symmetric positive definite: damped): closed form up to 4 × 4 (Eigen's
  // fixed-size inverse, no allocation or blocked LU at these sizes), else the LU.
  template <typename S>
  static void invert(S &w) {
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

  // (wide: m ≤ n, as damped_gram)
  template <typename S>
  void check_singularity(int i, long k, S &w, bool wide) {
    if (warned_[i]) return;
    const auto &J = w.J;
    if (wide) w.gram_plain.noalias() = J * J.transpose(); else w.gram_plain.noalias() = J.transpose() * J;
    // σ_min ≥ threshold ⇔ Gram − threshold² I is positive definite: one small Cholesky per sample,
    // the eigenvalue (to report σ_min) only when that fails (near a singularity, once per robot).
    const double t2 = singularity_threshold_ * singularity_threshold_;
    w.gram_plain.diagonal().array() -= t2;
    w.llt.compute(w.gram_plain);
    if (w.llt.info() == Eigen::Success) return;
    w.gram_plain.diagonal().array() += t2;
    const double smallest = w.eigen.compute(w.gram_plain, Eigen::EigenvaluesOnly).eigenvalues()(0);
    const double sigma = std::sqrt(std::max(smallest, 0.0));
    if (sigma < singularity_threshold_) {
      warned_[i] = 1;
#ifdef _OPENMP
#pragma omp critical(formation_singular)
#endif
      singular_.emplace_back(i, k, sigma);
    }
  }

  // Every robot's torques saturated at the effort limits (if asked) and finite: Python then names
  // the robot from the saturated torques, as the other paths. Each robot was saturated and checked
  // where its torque was computed, in the threads (hold_robot), not by one thread over all of U
  // after each sample (regulation's saturation was such a pass too).
  bool hold() const { return !faults_.torque.load(std::memory_order_relaxed); }
  void hold_robot(int i) {
    if (saturate_) saturate_robot(i);
    if (!u(i).allFinite()) faults_.torque.store(true, std::memory_order_relaxed);
  }
  // comparisons keep NaN (as NumPy's minimum/maximum), so hold() catches it
  void saturate_robot(int i) {
    double *ui = U_ + o_[i];
    const double *limit = limit_all_.data() + o_[i];
    for (int c = 0; c < n_[i]; ++c) {
      const double lim = limit[c];
      if (ui[c] > lim) ui[c] = lim; else if (ui[c] < -lim) ui[c] = -lim;
    }
  }

  // Finite, and within the state limit: every |q̇| and every |q| but the lifted angles of continuous joints.
  // (each robot checked by the thread that integrated it: check_state; here its fault flag)
  bool state_ok() const { return !faults_.state.load(std::memory_order_relaxed); }
  // Robot i's state after its integration: a fault (faults_) unless finite and within the limit
  // (x − x is 0 exactly when x is finite; NaN compares false, so the limit tests catch it too).
  void check_state(int i) {
    with_joints(n_[i], [&](auto N) { check_state_n(i, N); });
  }
  template <typename Joints>
  void check_state_n(int i, Joints N) {
    const double *q = X_ + o_[i], *v = X_ + M_ + o_[i];
    const std::int64_t *continuous = continuous_.data() + o_[i];
    bool ok = true;
    if (state_limit_ < 0.0) {
      for (int c = 0; c < N; ++c) ok &= (q[c] - q[c] == 0.0) & (v[c] - v[c] == 0.0);
    } else {
      const double limit = state_limit_;
      for (int c = 0; c < N; ++c)
        ok &= (q[c] - q[c] == 0.0) & (std::abs(v[c]) <= limit) & (continuous[c] != 0 || std::abs(q[c]) <= limit);
    }
    if (!ok) faults_.state.store(true, std::memory_order_relaxed);
  }

  // The record of sample k: the rows of every robot and edge (record_robot), then finish_record.
  void record(long k) {
    if (count_ >= capacity_) throw std::logic_error("recording arrays are full");
    if (sensing_ || networked_) {  // the records are of the true state: its residuals, its V
      view_ = X_;
      edge_terms(false);
      if (!tracking_) {
        const int nL = n_[0];
        leader_error_ = q(0) - CMapV(ref_p_ + k * nL, nL);
        for (int c : wrap_joints_[0]) leader_error_(c) = wrap_angle(leader_error_(c));
      }
    }
    for_robots(0, N_, [&](int i, Workspace &) { record_robot(i); });  // (threads: each robot's columns are its own)
    finish_record(k);
  }
  // Robot i's entries of record row count_, and those of its edges as the later robot (each edge
  // once). Sample-major rows, as the state itself: row count_ of rec_X is X (2 M), of rec_U is U
  // (M), of rec_R is R (Σ m_e), of rec_Y is Y; Python hands out each robot's columns as views.
  // (Robot-major blocks wrote a few doubles into a different cache line per robot, array and
  // sample: at thousands of robots a fifth of the loop went to those scattered partial-line stores.)
  void record_robot(int i) {
    double *to_x = rec_X_ + count_ * 2 * M_, *to_u = rec_U_ + count_ * M_, *to_r = rec_R_ + count_ * R_size_;
    // Non-temporal stores (x86-64): the recording is written once per run and read only by Python
    // afterwards, so its lines go to memory without being read into the cache first (each ordinary
    // store to a fresh line waited for that read). Unrolled: a few doubles each.
    const auto copy = [](const double *from, double *to, auto N) {
#if defined(__x86_64__)
      for (int c = 0; c < N; ++c) {
        long long bits;
        std::memcpy(&bits, from + c, sizeof bits);
        _mm_stream_si64(reinterpret_cast<long long *>(to + c), bits);
      }
#else
      for (int c = 0; c < N; ++c) to[c] = from[c];
#endif
    };
    with_joints(n_[i], [&](auto N) {
      const int o = o_[i];
      copy(X_ + o, to_x + o, N);
      copy(X_ + M_ + o, to_x + M_ + o, N);
      copy(U_ + o, to_u + o, N);
      if (sensing_) {
        double *to_y = rec_Y_ + count_ * 2 * M_;
        copy(Y_.data() + o, to_y + o, N);
        copy(Y_.data() + M_ + o, to_y + M_ + o, N);
      }
    });
    for (int t = later_at_[i]; t < later_at_[i + 1]; ++t) {
      const EdgeHot &h = hot_[t];  // (the compact headers, not the Edge structs)
      with_joints(h.m, [&](auto N) { copy(df_all_.data() + h.s, to_r + h.r, N); });  // (Δf: the residual)
    }
  }
  // Row count_'s sample index (and V for regulation); the row is then kept.
  void finish_record(long k) {
    rec_k_[count_] = k;
    if (!tracking_) {  // V = ½ Δq_Lᵀ A_L Δq_L + ½ Σ q̇ᵀ H q̇ + ½ Σ Δfᵀ K Δf (each edge once)
      double value = 0.5 * leader_error_.dot(stiffness_ * leader_error_);
      for_robots(0, N_, [&](int i, Workspace &w) {
        const int n = n_[i];
        w.tmp.head(n) = w.robots[i]->rnea(q(i), w.zero.head(n), w.zero.head(n));
        w.tau.head(n) = w.robots[i]->rnea(q(i), w.zero.head(n), v(i)) - w.tmp.head(n);  // H q̇
        kinetic_[i] = 0.5 * v(i).dot(w.tau.head(n));
      });
      // (the edges' terms on the threads too: with them summed on one thread, reading every Edge,
      // 32-34 ms of a 5000-arm run of 513-517 ms on two threads were outside its parallel loops)
      // (in slot order, as edge_terms computed them: each edge on the thread that wrote its terms)
      for_each(0, E_, [&](int t, Workspace &) {
        const Edge &edge = edges_[hot_[t].e];
        edge_energy_[t] = 0.5 * edge.df.dot(edge.kdf);
      });
      for (int i = 0; i < N_; ++i) value += kinetic_[i];  // in robot order, then edge order, whatever the threads
      for (int e = 0; e < E_; ++e) value += edge_energy_[slot_of_edge_[e]];
      rec_V_[count_] = value;
    }
    ++count_;
  }

  // One control period with the torques held: RK4 or semi-implicit Euler, four robots of one
  // model per generated call (plant_lanes_), the others each on its own.
  void integrate() {
    for_each(0, static_cast<int>(plant_lanes_.chunks.size()), [&](int c, Workspace &w) {
      integrate_chunk(plant_lanes_.chunks[c], w);
    });
    for_each(0, static_cast<int>(plant_lanes_.single.size()), [&](int s, Workspace &w) {
      integrate_robot(plant_lanes_.single[s], w);
      check_state(plant_lanes_.single[s]);
    });
  }

  // The four robots of chunk c through formation_integrate_4: their q, q̇, u (and friction)
  // gathered lane-minor, stepped, and the chunk's own robots scattered back.
  void integrate_chunk(const Chunk &c, Workspace &w) {
    with_joints(n_[c.robot[0]], [&](auto N) {
      const int n = N;
      double *q = w.lane.data(), *v = q + 4 * n, *u = v + 4 * n, *fv = u + 4 * n, *fc = fv + 4 * n;
      for (int l = 0; l < 4; ++l) {
        const int o = o_[c.robot[l]];
        for (int k = 0; k < N; ++k) {
          q[4 * k + l] = X_[o + k];
          v[4 * k + l] = X_[M_ + o + k];
          u[4 * k + l] = U_[o + k];
        }
        if (friction_)
          for (int k = 0; k < N; ++k) {
            fv[4 * k + l] = Fv_[o + k];
            fc[4 * k + l] = Fc_[o + k];
          }
      }
      w.plants[c.robot[0]]->integrate4(rk4_, substeps_, h_, u, friction_ ? fv : nullptr, friction_ ? fc : nullptr, q, v);
      for (int l = 0; l < c.count; ++l) {
        const int o = o_[c.robot[l]];
        for (int k = 0; k < N; ++k) {
          X_[o + k] = q[4 * k + l];
          X_[M_ + o + k] = v[4 * k + l];
        }
        check_state_n(c.robot[l], N);
      }
    });
  }

  void integrate_robot(int i, Workspace &w) {
    const double h = h_, half = 0.5 * h_, sixth = h_ / 6.0, third = h_ / 3.0;
    {
      Dynamics &robot = *w.plants[i];
      const int n = n_[i];
      auto qi = xq(i), vi = xv(i);
      const MapV u_held = u(i);
      if (robot.generated()) {  // the same steps in the generated code, the ABA inlined (formation/codegen/build.py)
        robot.integrate(rk4_, substeps_, h, u_held.data(), friction_ ? Fv_.data() + o_[i] : nullptr,
                        friction_ ? Fc_.data() + o_[i] : nullptr, qi.data(), vi.data());
        return;
      }
      // With friction (model error, the plant only): τ = u − F_v q̇ − F_c sign(q̇) at each stage's q̇.
      auto ui = [&](const auto &velocity) -> const Eigen::Ref<const Vec> {
        if (!friction_) return u_held;
        auto t = w.uf.head(n);
        t = u_held - (Fv_.segment(o_[i], n).cwiseProduct(velocity) + Fc_.segment(o_[i], n).cwiseProduct(velocity.cwiseSign()));
        return t;
      };
      auto q0 = w.q0.head(n), v0 = w.v0.head(n), qs = w.qs.head(n), v2 = w.v2.head(n), v3 = w.v3.head(n),
           v4 = w.v4.head(n), a1 = w.a1.head(n), a2 = w.a2.head(n), a3 = w.a3.head(n), a4 = w.a4.head(n);
      for (int s = 0; s < substeps_; ++s) {
        if (!rk4_) {
          vi += h * robot.aba(qi, vi, ui(vi));
          qi += h * vi;
          continue;
        }
        // Stage velocities are the q-derivatives: k1 = (v0, a1), k2 = (v2, a2), k3 = (v3, a3), k4 = (v4, a4).
        q0 = qi;
        v0 = vi;
        a1 = robot.aba(q0, v0, ui(v0));
        qs = q0 + half * v0;
        v2 = v0 + half * a1;
        a2 = robot.aba(qs, v2, ui(v2));
        qs = q0 + half * v2;
        v3 = v0 + half * a2;
        a3 = robot.aba(qs, v3, ui(v3));
        qs = q0 + h * v3;
        v4 = v0 + h * a3;
        a4 = robot.aba(qs, v4, ui(v4));
        qi = q0 + sixth * v0 + third * v2 + third * v3 + sixth * v4;
        vi = v0 + sixth * a1 + third * a2 + third * a3 + sixth * a4;
      }
    }
  }

  std::vector<std::shared_ptr<Dynamics>> robots_;
  int N_, E_, M_ = 0, R_size_ = 0;
  bool tracking_, delayed_;
  double mu_, posture_gain_, singularity_threshold_, dt_, h_;
  int substeps_;
  bool rk4_, saturate_;
  double state_limit_;
  std::vector<std::int64_t> continuous_;  // per joint of X's q half (M): 1 for a continuous joint
  std::vector<std::vector<int>> wrap_joints_;  // per robot: its continuous joints (local indices)
  std::vector<int> n_, o_;
  std::vector<Eigen::Matrix3d> Rb_;
  std::vector<Eigen::Vector3d> tb_;
  Vec offset_all_, gains_all_, df_all_, dfdot_all_, kdf_all_;  // what the edges map (see the constructor)
  Vec offset_slot_, gains_slot_;  // the edges' offsets and gains in slot order (hot_)
  std::vector<Edge> edges_;
  std::vector<FrameEnd> frame_ends_;
  std::vector<std::vector<std::pair<int, int>>> incidence_;
  std::vector<std::int64_t> parent_, parent_edge_;
  struct ParentHot {
    int own, s, kind;  // the follower's side of its parent edge, the edge's slot and kind
  };
  std::vector<ParentHot> parent_hot_;  // per follower: what propagate reads of a sync parent edge
  Vec damping_all_, limit_all_;  // B_i (n_i × n_i, column-major) side by side at damping_at_[i]; effort limits (M)
  std::vector<int> damping_at_;
  CMapM damping(int i) const { return CMapM(damping_all_.data() + damping_at_[i], n_[i], n_[i]); }
  // What robot_sums and edge_terms read of an edge, compact (the Edge structs are large: a sample
  // walks these, not them, for joint-synchronisation edges)
  struct EdgeHot {
    int i, j, kind, m, r, s, g;  // r: offset in R; s, g: of its rows and gains in the slot buffers
    int e;  // the edge (graph order)
    bool wraps;
  };
  std::vector<EdgeHot> hot_;
  std::vector<int> later_at_;  // per robot, its range of hot_ (the edges of which it is the later robot)
  // each robot's (edge, side) incidences, flat: robot i's at incidence_at_[i] .. incidence_at_[i + 1]
  struct Incidence {
    int e, s, side, kind;  // s: the edge's slot (Edge::s)
  };
  std::vector<Incidence> incidence_flat_;
  std::vector<int> incidence_at_;
  Mat lam_, stiffness_;
  Vec beta_, epsilon_, posture_;
  Vec sums_;
  Vec msg_;  // messages [q̇_ip, q̈_ip] of this sample, robot i's at 2 o_i, without a ring (no delay)
  double *msg_now_ = nullptr;  // where this sample's messages are written: msg_, or their ring slot
  // -- the imperfect world (set_world, start) --
  std::vector<std::shared_ptr<Dynamics>> plants_;  // what is integrated (the models themselves without model error)
  bool friction_ = false, sensing_ = false, networked_ = false;
  Vec Fv_, Fc_, uf_;  // viscous and Coulomb friction (M), the plant's torque of one robot
  std::vector<std::int64_t> message_delay_, state_delay_;  // per edge, samples
  long message_ring_ = 1, state_ring_ = 1;  // samples kept: the largest delay + 1
  Vec msg_hist_, state_hist_;  // the last messages sent and measured states, ring buffers of 2 M each
  std::vector<Vec> received_;  // per follower: the parent message it has [q̇_lp; q̈_lp]
  std::vector<Vec> delivered_;  // per (edge, side): the neighbour state received [q; q̇]
  std::vector<Edge> side_edges_;  // per (edge, side): the edge as that end sees it
  Vec side_df_, side_dfdot_, side_kdf_;
  Vec q_resolution_, Y_;  // encoders' δ (M), the measured state [q; q̇] (2 M)
  double *view_ = nullptr;  // the state the laws see: Y_ with sensing, else X_
  const std::int64_t *message_lost_ = nullptr, *state_lost_ = nullptr;
  const double *noise_q_ = nullptr, *noise_v_ = nullptr;
  double *rec_Y_ = nullptr;
  Vec leader_error_, leader_rate_error_;
  std::vector<char> warned_;  // (char, not bool: threads write different robots' flags)
  std::vector<std::tuple<int, long, double>> singular_;
  // Robots whose models share one generated library with lanes, four per chunk in robot order
  // (a group's last chunk padded with its last robot, whose extra results are dropped), and the
  // robots called one at a time. The chunks do not depend on the threads, and a lane's result
  // not on the other lanes: threads and padding change no result.
  LanePlan plant_lanes_, law_lanes_;
  Vec ref_vel_, ref_acc_;  // every robot's nominal reference q̇_r, q̈_r of this sample (M each)
  // Set by any thread when a robot's state (after an integration: not finite, or beyond the limit)
  // or its torques (not finite) are at fault; read after the phase by thread 0 (the phase's end
  // orders it). Written only then: one flag per robot, scanned on thread 0 every sample, had half
  // of its lines cross between the cores each sample. A cache line of their own.
  struct alignas(64) Faults {
    std::atomic<bool> state{false}, torque{false};
    void clear() {
      state.store(false);
      torque.store(false);
    }
  } faults_;
  bool use_lanes_ = true;
  LanePlan plan_lanes(const std::vector<std::shared_ptr<Dynamics>> &models, int begin) const {
    LanePlan plan;
    std::vector<std::pair<const void *, std::vector<int>>> groups;
    for (int i = begin; i < N_; ++i) {
      const Dynamics &model = *models[i];
      if (!use_lanes_ || model.lanes() != 4) {
        plan.single.push_back(i);
        continue;
      }
      auto group = std::find_if(groups.begin(), groups.end(), [&](const auto &g) { return g.first == model.library(); });
      if (group == groups.end()) groups.emplace_back(model.library(), std::vector<int>{i}); else group->second.push_back(i);
    }
    for (const auto &[library, robots] : groups)
      for (std::size_t at = 0; at < robots.size(); at += 4) {
        Chunk chunk{};
        chunk.count = static_cast<int>(std::min<std::size_t>(4, robots.size() - at));
        for (int l = 0; l < 4; ++l) chunk.robot[l] = robots[at + std::min(l, chunk.count - 1)];
        plan.chunks.push_back(chunk);
      }
    return plan;
  }
  // -- threads: one workspace each (its own copies of the models, whose Data are scratch) --
  std::vector<Workspace> work_;
  int threads_ = 1, largest_ = 0;
  bool all_delayed_ = false;  // every reference message is from an earlier sample
  spin_team::Team team_;  // run()'s threads, kept for all the phases of up to 1024 samples
  // Instant propagation on more than one thread (references_on_threads): each thread's followers,
  // in the order it computes them, its_refs_[ref_at_[t] .. ref_at_[t + 1]); each follower's thread
  // (ref_thread_); and per robot the last reference phase whose message it has (ready_, release/acquire).
  std::vector<int> its_refs_, ref_at_, ref_thread_;
  std::unique_ptr<std::atomic<long>[]> ready_;
  long reference_phase_ = 0;
  std::vector<std::pair<int, int>> frame_groups_;  // frame_ends_ [begin, end) of one robot each
  std::vector<double> kinetic_;  // per robot: ½ q̇ᵀ H q̇ (regulation's V)
  std::vector<double> edge_energy_;  // per edge slot (hot_'s order): ½ Δfᵀ K Δf (regulation's V)
  std::vector<int> slot_of_edge_;  // per edge (graph order): its slot
  void build_workspaces() {
    work_.clear();
    work_.resize(threads_);
    for (int t = 0; t < threads_; ++t) {
      Workspace &w = work_[t];
      w.robots = t == 0 ? robots_ : clone(robots_);
      w.plants = plants_ == robots_ ? w.robots : (t == 0 ? plants_ : clone(plants_));
      for (Vec *x : {&w.q0, &w.v0, &w.qs, &w.v2, &w.v3, &w.v4, &w.a1, &w.a2, &w.a3, &w.a4, &w.tmp, &w.tmp2, &w.tau,
                     &w.zero, &w.vel, &w.acc, &w.uf})
        x->setZero(largest_);
      w.fJ.setZero(3, largest_);
      w.fJdot.setZero(3, largest_);
      w.lane.setZero(5 * 4 * largest_);
    }
    plant_lanes_ = plan_lanes(plants_, 0);
    law_lanes_ = plan_lanes(robots_, 0);
    plan_references();
  }
  // Instant propagation's references on threads_ threads: thread t takes the t-th of threads_
  // consecutive runs of the followers, of about equal cost (a task-space follower's counted 8
  // times: its propagation costs about that many joint-synchronised ones'). In the kernel's depth-
  // first order (compiled.py) a run is whole subtrees but for the robots on the paths to its
  // first ones, so few parents are in another run. Each thread computes first those of its
  // followers that a later run's robots hang from (and their ancestors in its run), then the
  // rest, each after its parent: a later run waits for those few only.
  void plan_references() {
    its_refs_.clear();
    ref_at_.assign(1, 0);
    ref_thread_.assign(N_, 0);
    ready_.reset();
    if (!tracking_ || threads_ < 2 || N_ < 2) return;
    std::vector<double> cost(N_, 0.0);
    double total = 0.0;
    for (int i = 1; i < N_; ++i) total += cost[i] = (parent_hot_[i - 1].kind == SYNC ? 1.0 : 8.0) * n_[i];
    double before = 0.0;
    for (int i = 1; i < N_; ++i) {  // the run whose share of the cost holds the follower's middle
      ref_thread_[i] = std::min(threads_ - 1, static_cast<int>((before + 0.5 * cost[i]) * threads_ / total));
      before += cost[i];
    }
    std::vector<char> early(N_, 0);  // a parent of a later run's robot, or an ancestor of one in its run
    for (int i = N_ - 1; i >= 1; --i) {  // (children after their parents: each early[i] is final here)
      const int p = static_cast<int>(parent_[i - 1]);
      if (p > 0 && (ref_thread_[p] != ref_thread_[i] || early[i])) early[p] = 1;
    }
    for (int t = 0; t < threads_; ++t) {
      for (int pass = 1; pass >= 0; --pass)
        for (int i = 1; i < N_; ++i)
          if (ref_thread_[i] == t && early[i] == pass) its_refs_.push_back(i);
      ref_at_.push_back(static_cast<int>(its_refs_.size()));
    }
    ready_ = std::make_unique<std::atomic<long>[]>(N_);
    for (int i = 0; i < N_; ++i) ready_[i].store(0, std::memory_order_relaxed);
    reference_phase_ = 0;
  }
  // Eqs. 30-35 for every follower on the team, with this sample's messages (instant propagation):
  // each thread its run (plan_references), each robot after its parent's message; a parent in
  // another thread's run is waited for (ready_). A team short of threads computes them all on
  // thread 0, parents first (a run nobody takes would keep its children's threads waiting).
  void references_on_threads(long k) {
    const long phase = ++reference_phase_;
    ready_[0].store(phase, std::memory_order_release);  // the leader's message: computed above, on this thread
    auto share = [&](int t, int T) {
      Workspace &w = work_[t];
      if (T != threads_) {
        if (t == 0)
          for (int i = 1; i < N_; ++i) tracking_reference(i, k, w);
        return;
      }
      for (int at = ref_at_[t]; at < ref_at_[t + 1]; ++at) {
        const int i = its_refs_[at], p = static_cast<int>(parent_[i - 1]);
        if (ref_thread_[p] != t) {  // (the leader's is thread 0's)
          unsigned spins = 0;
          while (ready_[p].load(std::memory_order_acquire) != phase) spin_team::wait_a_little(spins);
        }
        tracking_reference(i, k, w);
        ready_[i].store(phase, std::memory_order_release);
      }
    };
    team_.run(share);
  }
  // body(i, workspace) for items begin .. end-1 (robots, edges, ...), on threads_ threads
  template <typename Body>
  void for_each(int begin, int end, Body &&body) {
    for_robots(begin, end, std::forward<Body>(body));
  }
  // body(i, workspace) for robots begin .. end-1, on threads_ threads (each robot on one thread):
  // each thread its own segment first, then the ends of the others' (spin_team::Shares). Timers per
  // thread once showed one thread 1.4-1.6x slower than the other on the same share for a whole
  // run (5000 arms): the OS had kept both threads on one core (run()'s team now pins them).
  // The partition changes no result: each item is computed alone, whichever thread takes it.
  // Inside run() the phase goes to run()'s kept team (team_); elsewhere it opens an OpenMP region.
  template <typename Body>
  void for_robots(int begin, int end, Body &&body) {
#ifdef _OPENMP
    if (threads_ > 1 && end - begin > 1) {
      // grains of at least 8 items: robots one cache line of q apart stay on one thread
      spin_team::Shares shares(begin, end, threads_, std::max(8, (end - begin) / (16 * threads_)));
      auto share = [&](int t, int) {
        Workspace &w = work_[t];
        shares.work(t, [&](int i) { body(i, w); });
      };
      if (team_.active()) {  // inside run(): the team that waits for this phase
        team_.run(share);
        return;
      }
#pragma omp parallel num_threads(threads_)
      share(omp_get_thread_num(), omp_get_num_threads());
      return;
    }
#endif
    for (int i = begin; i < end; ++i) body(i, work_[0]);
  }
  std::vector<std::array<Eigen::Vector3d, 2>> frame_world_;  // world positions of both ends, per edge slot
  std::vector<Scratch> scratch_;  // per follower with a frame parent edge of more than SMALL rows or joints, sized once
  std::vector<char> scratch_kind_;  // which scratch (ScratchKind: the thread's SMALL or ROWS3, or the follower's) ...
  std::vector<int> scratch_at_;  // ... and a follower's place in scratch_ (−1: none)
  Vec q0_, v0_, qs_, v2_, v3_, v4_, a1_, a2_, a3_, a4_;  // RK4 stages of one robot
  Vec tmp_, tmp2_, tau_, zero_, vel_, acc_, gravity_;  // per-robot scratch, allocated once
  double *X_ = nullptr, *U_ = nullptr, *R_ = nullptr;
  const double *ref_p_ = nullptr, *ref_v_ = nullptr, *ref_a_ = nullptr;
  std::int64_t *rec_k_ = nullptr;
  double *rec_X_ = nullptr, *rec_U_ = nullptr, *rec_R_ = nullptr, *rec_V_ = nullptr;
  py::ssize_t ref_rows_ = 0, capacity_ = 0;
  long count_ = 0;
  int every_ = 1;
  bool rows_now_ = false;  // this sample's record rows already written (with the torques)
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

// What this machine's cores give a data-parallel loop, for benchmarks/bench_threads.py: `regions`
// times, a[i] = 0.999 a[i] + b[i] over `doubles` entries split statically over `threads` threads
// (one OpenMP parallel region each), or with `compute` a chain of 64 multiply-adds per entry
// instead (no memory traffic). Returns seconds (steady clock). Against threads = 1 it is the
// speed-up the machine itself allows work of this shape, measured beside the loop's.
double threads_probe(long doubles, long regions, int threads, bool compute) {
  if (doubles < 1 || regions < 1 || threads < 1) throw std::invalid_argument("threads_probe: doubles, regions, threads >= 1");
  std::vector<double> a(doubles, 1.0), b(doubles, 0.5);
  const auto start = std::chrono::steady_clock::now();
  for (long r = 0; r < regions; ++r) {
#ifdef _OPENMP
#pragma omp parallel for schedule(static) num_threads(threads)
#endif
    for (long i = 0; i < doubles; ++i) {
      if (compute) {
        double x = a[i];
        for (int c = 0; c < 64; ++c) x = x * 0.999 + b[i];
        a[i] = x;
      } else {
        a[i] = 0.999 * a[i] + b[i];
      }
    }
  }
  const std::chrono::duration<double> elapsed = std::chrono::steady_clock::now() - start;
  if (a[0] == 0.123456789) py::print("");  // keeps the loop from being optimised away
  return elapsed.count();
}

// Nanoseconds per round trip of one cache line between two threads, each on a core of its own
// as the loop's team is (spin_team::Pinning): one thread writes it, the other answers, `rounds`
// times. What each hand-over of data between the loop's threads costs on this machine at this
// moment (benchmarks/bench_threads.py). NaN without OpenMP or a second thread.
double line_round_trip(long rounds) {
  if (rounds < 1) throw std::invalid_argument("line_round_trip: rounds >= 1");
  double seconds = std::nan("");
#ifdef _OPENMP
  struct alignas(64) Line {
    std::atomic<long> ball{0};
  } line;
  const spin_team::Pinning pinning(2, true);
#pragma omp parallel num_threads(2)
  {
    const int t = omp_get_thread_num();
    spin_team::Pinning::Saved saved;
    pinning.pin(t, saved);
    if (omp_get_num_threads() == 2) {
#pragma omp barrier
      if (t == 0) {
        const auto start = std::chrono::steady_clock::now();
        for (long r = 0; r < rounds; ++r) {
          line.ball.store(2 * r + 1, std::memory_order_release);
          unsigned spins = 0;
          while (line.ball.load(std::memory_order_acquire) != 2 * r + 2) spin_team::wait_a_little(spins);
        }
        seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      } else {
        for (long r = 0; r < rounds; ++r) {
          unsigned spins = 0;
          while (line.ball.load(std::memory_order_acquire) != 2 * r + 1) spin_team::wait_a_little(spins);
          line.ball.store(2 * r + 2, std::memory_order_release);
        }
      }
    }
    spin_team::Pinning::restore(saved);
  }
#endif
  return 1e9 * seconds / static_cast<double>(rounds);
}

// For tests of spin_team::Shares: items begin .. end-1 shared among `threads` threads in grains of
// `grain`. Returns (the thread that took each item, the items in the order they were taken). With
// `first` a thread's number, the other threads start only once that one's work is done: it then
// takes every item, its own segment from the front and the others' from their backs.
std::pair<std::vector<int>, std::vector<int>> shares_probe(int begin, int end, int threads, int grain, int first) {
  if (begin > end || threads < 1 || grain < 1 || first >= threads)
    throw std::invalid_argument("shares_probe: begin <= end, threads >= 1, grain >= 1, first < threads");
  const int items = end - begin;
  std::vector<int> taker(items, -1), order(items, -1);
  std::atomic<int> taken{0}, twice{0};
  std::atomic<bool> first_done{false};
  int team = threads;
  spin_team::Shares shares(begin, end, threads, grain);
  auto work = [&](int t) {
    shares.work(t, [&](int i) {
      if (taker[i - begin] != -1) twice.fetch_add(1);
      taker[i - begin] = t;
      order[taken.fetch_add(1)] = i;
    });
  };
#ifdef _OPENMP
#pragma omp parallel num_threads(threads)
  {
    const int t = omp_get_thread_num();
    // (held back only in a full team: in a short one the first might not be there)
    const bool full = omp_get_num_threads() == threads;
    if (t == 0) team = omp_get_num_threads();
    if (first >= 0 && full && t != first) {
      unsigned spins = 0;
      while (!first_done.load(std::memory_order_acquire)) spin_team::wait_a_little(spins);
    }
    work(t);
    if (t == first) first_done.store(true, std::memory_order_release);
  }
#else
  for (int d = 0; d < threads; ++d) work((std::max(first, 0) + d) % threads);  // (one after the other: the first takes them all)
#endif
  if (twice.load() != 0) throw std::logic_error("shares_probe: an item was taken twice");
  if (team != threads)
    throw std::runtime_error("shares_probe: OpenMP gave " + std::to_string(team) + " of " + std::to_string(threads) + " threads");
  return {taker, order};
}

PYBIND11_MODULE(_native, m) {
  m.doc() = "formation's compiled sample loop (see formation/native.py)";
  m.attr("PINOCCHIO_VERSION") = PINOCCHIO_VERSION;
  // the generated lane code needs AVX2 (formation/codegen/lanes.py; each library checks it too)
  m.def("cpu_lanes", [] { return __builtin_cpu_supports("avx2") ? 4 : 0; });
#ifdef _OPENMP
  m.attr("OPENMP") = true;
#else
  m.attr("OPENMP") = false;
#endif
  py::class_<Dynamics, std::shared_ptr<Dynamics>>(m, "Dynamics")
      .def(py::init<const std::vector<int> &, const std::vector<int> &, const Array &, const Array &, const Array &,
                    const Array &, const Array &, const Array &, const Array &, const Array &>(),
           py::kw_only(), py::arg("kinds"), py::arg("parents"), py::arg("placements"), py::arg("axes"),
           py::arg("masses"), py::arg("levers"), py::arg("rotational_inertias"), py::arg("armature"),
           py::arg("gravity"), py::arg("signs"))
      .def_property_readonly("nv", &Dynamics::nv)
      .def("rnea", [](Dynamics &d, const Vec &q, const Vec &v, const Vec &a) { d.check({&q, &v, &a}); return Vec(d.rnea(q, v, a)); },
           py::arg("q"), py::arg("v"), py::arg("a"))
      .def("aba", [](Dynamics &d, const Vec &q, const Vec &v, const Vec &tau) { d.check({&q, &v, &tau}); return Vec(d.aba(q, v, tau)); },
           py::arg("q"), py::arg("v"), py::arg("tau"))
      .def("mass_matrix", [](Dynamics &d, const Vec &q) { d.check({&q}); return d.mass_matrix(q); }, py::arg("q"))
      .def("add_frame", &Dynamics::add_frame, py::arg("parent_joint"), py::arg("placement"))
      .def("use_generated", &Dynamics::use_generated, py::arg("path"))
      .def_property_readonly("generated", &Dynamics::generated)
      .def(
          "frame_terms",
          [](Dynamics &d, const Vec &q, const Vec &v, int frame) {
            Eigen::Vector3d p;
            Mat J(3, d.nv()), Jdot(3, d.nv());
            d.check({&q, &v});
            d.kinematics(q, v);
            d.frame(frame, p, J, Jdot);
            return py::make_tuple(Vec(p), J, Jdot);
          },
          py::arg("q"), py::arg("v"), py::arg("frame"),
          "(p, ∂p/∂q, d/dt ∂p/∂q) of a frame added by add_frame, in the base frame")
      .def(
          "frame_pose_terms",
          [](Dynamics &d, const Vec &q, const Vec &v, int frame) {
            Eigen::Matrix3d R;
            Eigen::Vector3d p;
            Mat J(6, d.nv()), Jdot(6, d.nv());
            d.check({&q, &v});
            d.kinematics(q, v);
            d.frame_pose(frame, R, p, J, Jdot);
            return py::make_tuple(Eigen::Matrix3d(R), Vec(p), J, Jdot);
          },
          py::arg("q"), py::arg("v"), py::arg("frame"),
          "(R, p, J^L, J̇^L) of a frame added by add_frame: placement in the base frame, LOCAL Jacobian and its rate");
  m.def(
      "jlog6_terms",
      [](const Array &placement, const Array &twist) {
        const CMapM T(data_of(placement, 16, "placement (4, 4)"), 4, 4);
        const pin::SE3 E(Eigen::Matrix3d(T.topLeftCorner<3, 3>()), Eigen::Vector3d(T.topRightCorner<3, 1>()));
        const Vector6 xi = CMapV(data_of(twist, 6, "twist (6,)"), 6);
        const Log6Blocks blocks(E);
        Matrix6 jlog, rate;
        blocks.jlog6(jlog);
        blocks.rate(E, xi, rate);
        return py::make_tuple(Mat(jlog), Mat(rate));
      },
      py::arg("placement"), py::arg("twist"),
      "(Jlog6(E), d/dt Jlog6(E) along the body twist ξ) as the kernel computes them (formation.log6)");
  py::class_<Kernel>(m, "Kernel")
      .def(py::init<std::vector<std::shared_ptr<Dynamics>>, const Array &, const Array &, const IndexArray &,
                    const IndexArray &, const IndexArray &, const IndexArray &, const Array &, const IndexArray &,
                    const IndexArray &, const IndexArray &, const Array &, const Array &, bool, bool, const Array &,
                    const Array &, const Array &, const Array &, const IndexArray &, const IndexArray &, double,
                    double, const Array &, double, double, double, int, bool, bool, const Array &, double,
                    const IndexArray &, const IndexArray &, const Array &>(),
           py::kw_only(), py::arg("robots"), py::arg("base_rotation"), py::arg("base_translation"),
           py::arg("edge_i"), py::arg("edge_j"), py::arg("edge_kind"), py::arg("edge_dim"), py::arg("edge_offset"),
           py::arg("edge_rows"), py::arg("frame_i"), py::arg("frame_j"), py::arg("edge_gains"), py::arg("damping"),
           py::arg("tracking"), py::arg("delayed"), py::arg("leader_stiffness"), py::arg("lam"), py::arg("beta"),
           py::arg("epsilon"), py::arg("parent"), py::arg("parent_edge"), py::arg("pinv_damping"),
           py::arg("posture_gain"), py::arg("postures"), py::arg("singularity_threshold"),
           py::arg("control_period"), py::arg("step"), py::arg("substeps"), py::arg("rk4"), py::arg("saturate"),
           py::arg("effort_limit"), py::arg("state_limit"), py::arg("continuous"), py::arg("edge_wrap"),
           py::arg("edge_desired") = Array())
      // The arrays written in place must not be converted (a converted copy would be written instead).
      .def("start", &Kernel::start, py::kw_only(), py::arg("X").noconvert(), py::arg("U").noconvert(),
           py::arg("R").noconvert(), py::arg("ref_p"), py::arg("ref_v"), py::arg("ref_a"),
           py::arg("rec_k").noconvert(), py::arg("rec_X").noconvert(), py::arg("rec_U").noconvert(),
           py::arg("rec_R").noconvert(), py::arg("rec_V").noconvert(), py::arg("record_every"),
           // the imperfect world's draws (formation/compiled.py); empty: none
           py::arg("message_lost") = IndexArray(), py::arg("state_lost") = IndexArray(), py::arg("noise_q") = Array(),
           py::arg("noise_v") = Array(), py::arg("rec_Y").noconvert() = Array())
      .def("set_world", &Kernel::set_world, py::kw_only(), py::arg("plants"), py::arg("viscous"), py::arg("coulomb"),
           py::arg("message_delay"), py::arg("state_delay"), py::arg("q_resolution"), py::arg("sensing"),
           py::arg("networked"))
      .def("run", &Kernel::run, py::arg("k_begin"), py::arg("k_end"), py::arg("integrate_first"))
      .def("take_singularities", &Kernel::take_singularities)
      .def("set_threads", &Kernel::set_threads, py::arg("threads"))
      .def("set_pin_threads", &Kernel::set_pin_threads, py::arg("on"))
      .def("set_lanes", &Kernel::set_lanes, py::arg("on"))
      .def("plant_lane_plan", &Kernel::plant_lane_plan)
      .def_property_readonly("threads", &Kernel::threads)
      .def_property_readonly("count", &Kernel::count);
  // the recording's memory, kept between runs (_record_pool.hpp; formation/native.py: record_block)
  py::class_<record_pool::Block>(m, "RecordBlock", py::buffer_protocol())
      .def(py::init<std::size_t, int>(), py::kw_only(), py::arg("bytes"), py::arg("threads"),
           py::call_guard<py::gil_scoped_release>())
      .def_property_readonly("bytes", &record_pool::Block::bytes)
      .def_buffer([](record_pool::Block &block) {
        return py::buffer_info(block.data(), 1, py::format_descriptor<std::uint8_t>::format(), 1,
                               {static_cast<py::ssize_t>(block.bytes())}, {static_cast<py::ssize_t>(1)});
      });
  m.def(
      "record_pool",
      [](py::object limit) {
        if (!limit.is_none()) record_pool::pool().set_limit(limit.cast<std::size_t>());
        const record_pool::Stats s = record_pool::pool().stats();
        py::dict out;
        out["limit"] = s.limit;
        out["kept_bytes"] = s.kept_bytes;
        out["reused"] = s.reused;
        out["allocated"] = s.allocated;
        return out;
      },
      py::kw_only(), py::arg("limit") = py::none());
  m.def("threads_probe", &threads_probe, py::kw_only(), py::arg("doubles"), py::arg("regions"), py::arg("threads"),
        py::arg("compute") = false, py::call_guard<py::gil_scoped_release>(),
        "seconds of `regions` parallel updates of `doubles` entries on `threads` threads (benchmarks/bench_threads.py)");
  m.def("line_round_trip", &line_round_trip, py::kw_only(), py::arg("rounds"), py::call_guard<py::gil_scoped_release>(),
        "ns per round trip of a cache line between two pinned threads (benchmarks/bench_threads.py)");
  m.def("shares_probe", &shares_probe, py::kw_only(), py::arg("begin"), py::arg("end"), py::arg("threads"),
        py::arg("grain"), py::arg("first") = -1, py::call_guard<py::gil_scoped_release>(),
        "(thread per item, items in the order taken) of spin_team::Shares (tests/test_native.py)");
  m.def("dynamics_floor", &dynamics_floor, py::kw_only(), py::arg("robots"), py::arg("q"), py::arg("v"),
        py::arg("tau"), py::arg("steps"), py::arg("rnea_calls"), py::arg("aba_calls"));
}
