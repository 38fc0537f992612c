// One robot's rigid-body model, rebuilt joint by joint from the Python pin.Model
// (formation/native.py), apart from its Data, after Pinocchio's own split: a Dynamics is fixed once
// the loop starts and shared by every thread and run that uses it; each thread evaluates it in a
// DynamicsData of its own.
//
// Continuous joints (revolute without limits; Pinocchio's RUBX/RUBY/RUBZ and
// RevoluteUnboundedUnaligned, configured by (cos θ, sin θ)) arrive here as the plain revolute joint
// on the same axis: in formation's angle coordinates (one lifted angle θ per joint,
// formation/robot.py) their kinematics and dynamics are exactly a revolute joint's, whose calc forms
// (cos θ, sin θ) itself. Where their angles are compared (wrapped to (−π, π]) is the laws' business.
//
// A planar or free-flyer root (joint 1) is Pinocchio's own JointModelPlanar / JointModelFreeFlyer:
// q has nq = nv + 1 entries ((x, y, cos θ, sin θ) or (x, y, z, quaternion)), and every algorithm
// here takes that q and nv-sized velocities (configuration.hpp moves and compares such q).
#pragma once

#include "common.hpp"
#include "generated.hpp"
#include "polarisation.hpp"

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <initializer_list>
#include <memory>
#include <vector>

namespace formation {

// Only the joints formation's robots have (continuous joints come as revolute ones): the 8 of a
// fixed-base arm with nq = nv, and the planar and free-flyer roots (joint 1 only: formation.native
// checks it). A variant of 10 types instead of Pinocchio's 25 compiles several times faster and
// dispatches a little faster. The models' variant and the data's are the same list, of Pinocchio's
// JointModel*Tpl or of its JointData*Tpl (Pinocchio reads only the two variants of a collection).
template <typename Scalar, int Options, template <typename, int, int> class Revolute,
          template <typename, int> class RevoluteUnaligned, template <typename, int, int> class Prismatic,
          template <typename, int> class PrismaticUnaligned, template <typename, int> class Planar,
          template <typename, int> class FreeFlyer>
using ArmJointVariant =
    boost::variant<Revolute<Scalar, Options, 0>, Revolute<Scalar, Options, 1>, Revolute<Scalar, Options, 2>,
                   RevoluteUnaligned<Scalar, Options>, Prismatic<Scalar, Options, 0>, Prismatic<Scalar, Options, 1>,
                   Prismatic<Scalar, Options, 2>, PrismaticUnaligned<Scalar, Options>, Planar<Scalar, Options>,
                   FreeFlyer<Scalar, Options>>;

template <typename _Scalar, int _Options>
struct JointCollectionArmTpl {
  typedef _Scalar Scalar;
  static constexpr int Options = _Options;
  typedef ArmJointVariant<Scalar, Options, pin::JointModelRevoluteTpl, pin::JointModelRevoluteUnalignedTpl,
                          pin::JointModelPrismaticTpl, pin::JointModelPrismaticUnalignedTpl, pin::JointModelPlanarTpl,
                          pin::JointModelFreeFlyerTpl>
      JointModelVariant;
  typedef ArmJointVariant<Scalar, Options, pin::JointDataRevoluteTpl, pin::JointDataRevoluteUnalignedTpl,
                          pin::JointDataPrismaticTpl, pin::JointDataPrismaticUnalignedTpl, pin::JointDataPlanarTpl,
                          pin::JointDataFreeFlyerTpl>
      JointDataVariant;
};
using ArmModel = pin::ModelTpl<double, 0, JointCollectionArmTpl>;
using ArmData = pin::DataTpl<double, 0, JointCollectionArmTpl>;
using ArmJoint = pin::JointModelTpl<double, 0, JointCollectionArmTpl>;

// Joint kinds, as formation/native.py encodes pin.Model.joints[j].shortname().
enum JointKind { RX = 0, RY, RZ, REVOLUTE_UNALIGNED, PX, PY, PZ, PRISMATIC_UNALIGNED, PLANAR, FREE_FLYER };

// What one evaluation of a model at a time works in: Pinocchio's Data and the vectors around it.
struct DynamicsData {
  std::unique_ptr<ArmData> data;
  Vec qs, vs, as, out;  // the signed state (generated code: the state itself, for frame()), a result
  Eigen::Matrix<double, 6, Eigen::Dynamic> J6, dJ6;
  explicit DynamicsData(const ArmModel &model) : data(std::make_unique<ArmData>(model)) {
    for (Vec *w : {&vs, &as, &out}) w->setZero(model.nv);
    qs.setZero(model.nq);
    J6.setZero(6, model.nv);
    dJ6.setZero(6, model.nv);
  }
};

// ``signs`` (±1 per joint) reparametrises joints exactly: Pinocchio's URDF parser makes an axis
// like (0, -1, 0) a generic RevoluteUnaligned joint; Python passes it as RY with sign −1, i.e.
// q_internal = −q, which is exact in floating point and cheaper to compute.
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
      const pin::SE3 placement = placement_of(T + 16 * j);
      const Eigen::Vector3d axis(ax[3 * j], ax[3 * j + 1], ax[3 * j + 2]);
      const std::string name = "joint_" + std::to_string(j + 1);
      const auto parent = static_cast<pin::JointIndex>(parents[j]);
      if (parents[j] < 0 || parent > static_cast<pin::JointIndex>(j))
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
        case PLANAR: joint = pin::JointModelPlanar(); break;
        case FREE_FLYER: joint = pin::JointModelFreeFlyer(); break;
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
    for (py::ssize_t j = 0; j < J; ++j)
      if (kinds[j] == PLANAR || kinds[j] == FREE_FLYER) {
        if (j != 0 || parents[j] != 0) throw std::invalid_argument("a planar or free-flyer joint must be the root (joint 1)");
        root_ = kinds[j];
        root_nq_ = kinds[j] == PLANAR ? 4 : 7;
        root_nv_ = kinds[j] == PLANAR ? 3 : 6;
      }
    if (root_ >= 0 && flipped_) throw std::invalid_argument("signs: a model with a root keeps its joints' own axes (all +1)");
  }

  int nv() const { return model_.nv; }
  int nq() const { return model_.nq; }
  // The root joint (PLANAR, FREE_FLYER, or −1 for a fixed base) and its coordinates' counts.
  int root() const { return root_; }
  int root_nq() const { return root_nq_; }
  int root_nv() const { return root_nv_; }
  int nframes() const { return static_cast<int>(model_.nframes); }
  const ArmModel &model() const { return model_; }
  DynamicsData make_data() const { return DynamicsData(model_); }

  // A configuration from Python must have nq entries (the loop's own calls always do) ...
  void check_q(const Vec &q) const {
    if (q.size() != model_.nq)
      throw std::invalid_argument("expected a configuration of nq = " + std::to_string(model_.nq) +
                                  " entries (nv = " + std::to_string(model_.nv) + " velocities)");
  }
  // ... and vectors nv.
  void check(std::initializer_list<const Vec *> vectors) const {
    for (const Vec *x : vectors)
      if (x->size() != model_.nv) throw std::invalid_argument("expected vectors of nv = " + std::to_string(model_.nv) + " entries");
  }

  // A frame fixed to joint `parent_joint` at `placement` (4 × 4, in the joint's frame). Returns
  // its index for frame(); a loop copies the model when it starts, so later frames are not its.
  int add_frame(int parent_joint, const Array &placement) {
    if (parent_joint < 0 || parent_joint >= model_.njoints) throw std::invalid_argument("add_frame: no such joint");
    const pin::SE3 M = placement_of(data_of(placement, 16, "placement (4, 4)"));
    if (generated_) throw std::logic_error("add_frame after use_generated: the generated code has no such frame");
    const auto id = model_.addFrame(
        pin::Frame("frame_" + std::to_string(model_.nframes), static_cast<pin::JointIndex>(parent_joint), M, pin::OP_FRAME));
    if (first_frame_ < 0) first_frame_ = static_cast<int>(id);
    ++added_frames_;
    return static_cast<int>(id);
  }

  // Use the generated code at `path` (formation.codegen.library_path, compiled for this model with
  // the frames added here, in the order added) instead of Pinocchio's generic algorithms.
  void use_generated(const std::string &path) {
    auto library = std::make_shared<Generated>(path);
    if (library->nv != model_.nv || library->nq != model_.nq)
      throw std::invalid_argument("generated dynamics: compiled for another joint count");
    if (library->nframes != added_frames_)
      throw std::invalid_argument("generated dynamics: compiled for another number of frames");
    generated_ = std::move(library);
  }
  bool generated() const { return static_cast<bool>(generated_); }
  // 4 when four robots of this model can share a generated call (SIMD lanes), else 0.
  int lanes() const { return generated_ ? generated_->lanes : 0; }
  // The generated library (null without one): what the robots of one lane call must share.
  const Generated *library() const { return generated_.get(); }
  // The generated code's index of frame `id` (added by add_frame).
  int generated_frame(int id) const { return id - first_frame_; }

  // polarised() and integrate() for the four robots of the lanes: lane-minor arrays, x[4 c + l].
  void polarised4(const double *q, const double *v, const double *w, const double *a, double *out) const {
    generated_->polarised4(q, v, w, a, out);
  }
  void integrate4(bool rk4, int substeps, double h, const double *u, const double *fv, const double *fc, double *q,
                  double *v) const {
    generated_->integrate4(rk4 ? 1 : 0, substeps, h, u, fv, fc, q, v);
  }
  // One control period of this model as a plant with the torque u held (generated code of a fixed base
  // only; else integrator.hpp's plant_step_generic or plant_step_on_group): formation/kernel/plant_step.h
  // compiled with the generated ABA.
  void integrate(bool rk4, int substeps, double h, const double *u, const double *fv, const double *fc, double *q,
                 double *v) const {
    generated_->integrate(rk4 ? 1 : 0, substeps, h, u, fv, fc, q, v);
  }

  // Joint Jacobians and their time variation at (q, v): once per sample, before frame().
  void kinematics(DynamicsData &d, const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v) const {
    if (generated_) {  // the generated frame functions take the state itself
      d.qs = q;
      d.vs = v;
      return;
    }
    if (root_ >= 0) {  // (no signs: see the constructor)
      d.qs = q;
      d.vs = v;
    } else {
      d.qs = sign_.cwiseProduct(q);
      d.vs = sign_.cwiseProduct(v);
    }
    pin::computeJointJacobiansTimeVariation(model_, *d.data, d.qs, d.vs);
  }

  // A frame's origin p (3,), its Jacobian J = ∂p/∂q (3, nv) and J̇ (3, nv), in the base frame
  // (as Robot.frame_jacobian / frame_jacobian_time_variation before their base rotation).
  void frame(DynamicsData &d, int id, Eigen::Ref<Eigen::Vector3d> p, Eigen::Ref<Mat> J, Eigen::Ref<Mat> Jdot) const {
    if (generated_) {
      generated_->frame(id - first_frame_, d.qs.data(), d.vs.data(), p.data(), d.J6.data(), d.dJ6.data());
      // J6, dJ6 hold 3 × nv column-major here (their first 3 nv entries)
      J = Eigen::Map<const Mat>(d.J6.data(), 3, model_.nv);
      Jdot = Eigen::Map<const Mat>(d.dJ6.data(), 3, model_.nv);
      return;
    }
    const auto fid = generic_frame(d, id, pin::LOCAL_WORLD_ALIGNED);
    p = d.data->oMf[fid].translation();
    J = d.J6.topRows<3>() * sign_.asDiagonal();  // ∂/∂q = ∂/∂q_internal · S
    Jdot = d.dJ6.topRows<3>() * sign_.asDiagonal();
  }

  // A frame's placement (R, p) in the base frame, its LOCAL Jacobian J^L (6, nv: the body twist
  // [v; ω] = J^L q̇ in the frame) and J̇^L (as Pinocchio's LOCAL getFrameJacobianTimeVariation);
  // after kinematics(q, v), like frame().
  void frame_pose(DynamicsData &d, int id, Eigen::Matrix3d &R, Eigen::Vector3d &p, Eigen::Ref<Mat> J,
                  Eigen::Ref<Mat> Jdot) const {
    if (generated_) {
      generated_->frame_pose(id - first_frame_, d.qs.data(), d.vs.data(), R.data(), p.data(), d.J6.data(), d.dJ6.data());
      J = d.J6;
      Jdot = d.dJ6;
      return;
    }
    const auto fid = generic_frame(d, id, pin::LOCAL);
    R = d.data->oMf[fid].rotation();
    p = d.data->oMf[fid].translation();
    J = d.J6 * sign_.asDiagonal();
    Jdot = d.dJ6 * sign_.asDiagonal();
  }

  // A frame's placement (R, p) in the base frame, its LOCAL_WORLD_ALIGNED Jacobian (6, nv: [ṗ; ω] in
  // the base frame) and its time variation, after kinematics(q, v) on Pinocchio's generic algorithms
  // (Robot.frame_terms and frame_jacobian_time_variation before their base rotation).
  void frame_aligned(DynamicsData &d, int id, Eigen::Matrix3d &R, Eigen::Vector3d &p, Eigen::Ref<Mat> J,
                     Eigen::Ref<Mat> Jdot) const {
    if (generated_) throw std::logic_error("frame_aligned: this model runs generated code, whose kinematics() skips Pinocchio's");
    const auto fid = generic_frame(d, id, pin::LOCAL_WORLD_ALIGNED);
    R = d.data->oMf[fid].rotation();
    p = d.data->oMf[fid].translation();
    J = d.J6 * sign_.asDiagonal();
    Jdot = d.dJ6 * sign_.asDiagonal();
  }

  // τ = H a + C(q, v) v + G  (with the signs: S rnea(S q, S v, S a))
  const Vec &rnea(DynamicsData &d, const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v,
                  const Eigen::Ref<const Vec> &a) const {
    if (generated_) {
      generated_->rnea(q.data(), v.data(), a.data(), d.out.data());
      return d.out;
    }
    if (!flipped_) return pin::rnea(model_, *d.data, q, v, a);
    return signed_call(d, q, v, a, [&]() -> const Vec & { return pin::rnea(model_, *d.data, d.qs, d.vs, d.as); });
  }
  // q̈ = H⁻¹ (τ − C q̇ − G), WORLD convention as pin.abaInParallel (faster than LOCAL)
  const Vec &aba(DynamicsData &d, const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v,
                 const Eigen::Ref<const Vec> &tau) const {
    if (generated_) {
      generated_->aba(q.data(), v.data(), tau.data(), d.out.data());
      return d.out;
    }
    if (!flipped_) return pin::aba(model_, *d.data, q, v, tau, pin::Convention::WORLD);
    return signed_call(d, q, v, tau, [&]() -> const Vec & {
      return pin::aba(model_, *d.data, d.qs, d.vs, d.as, pin::Convention::WORLD);
    });
  }
  // H a + C(q, v) w + G by the polarisation identity (polarisation.hpp): one generated call, else two
  // RNEA (with a root: RNEA and Pinocchio's C); x1, scaled: nv-vector scratch of the caller's.
  template <typename Out, typename X1, typename Scaled, typename Zero>
  void polarised(DynamicsData &d, const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v,
                 const Eigen::Ref<const Vec> &w, const Eigen::Ref<const Vec> &a, const Eigen::Ref<const Vec> &s,
                 Out &&out, X1 &&x1, Scaled &&scaled, const Zero &zero) const {
    if (generated_) {
      generated_->polarised(q.data(), v.data(), w.data(), a.data(), d.out.data());
      out = d.out;
      return;
    }
    if (root_ >= 0) {  // a root's body twist is no time derivative of coordinates: C(q, v) w ≠ C(q, w) v,
      out = rnea(d, q, zero, a);  // so no polarisation; H a + G, and C(q, v) w by Pinocchio's C
      pin::computeCoriolisMatrix(model_, *d.data, q, v);
      out.noalias() += d.data->C * w;
      return;
    }
    const double alpha = polarisation::alpha();
    x1 = alpha * (v + w);
    scaled = a / polarisation::c1;
    out = polarisation::c1 * rnea(d, q, x1, scaled);
    out += polarisation::c2 * rnea(d, q, s, zero);  // (γ = 1: s = v − w itself)
  }
  Mat mass_matrix(DynamicsData &d, const Eigen::Ref<const Vec> &q) const {
    if (root_ >= 0) d.qs = q; else d.qs = sign_.cwiseProduct(q);
    pin::crba(model_, *d.data, d.qs);
    Mat H = d.data->M;
    H.triangularView<Eigen::StrictlyLower>() = H.transpose().triangularView<Eigen::StrictlyLower>();
    return sign_.asDiagonal() * H * sign_.asDiagonal();
  }

 private:
  // S call(S q, S v, S a): an algorithm in the signed coordinates (see `signs`), its result signed back.
  template <typename Call>
  const Vec &signed_call(DynamicsData &d, const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v,
                         const Eigen::Ref<const Vec> &a, Call &&call) const {
    d.qs = sign_.cwiseProduct(q);
    d.vs = sign_.cwiseProduct(v);
    d.as = sign_.cwiseProduct(a);
    d.out = sign_.cwiseProduct(call());
    return d.out;
  }
  // Frame `id`'s placement, Jacobian and its rate in `reference` (into d.J6, d.dJ6), after kinematics().
  pin::FrameIndex generic_frame(DynamicsData &d, int id, pin::ReferenceFrame reference) const {
    const auto fid = static_cast<pin::FrameIndex>(id);
    pin::updateFramePlacement(model_, *d.data, fid);
    d.J6.setZero();
    d.dJ6.setZero();
    pin::getFrameJacobian(model_, *d.data, fid, reference, d.J6);
    pin::getFrameJacobianTimeVariation(model_, *d.data, fid, reference, d.dJ6);
    return fid;
  }

  ArmModel model_;
  Vec sign_;
  int root_ = -1, root_nq_ = 0, root_nv_ = 0;
  bool flipped_ = false;
  std::shared_ptr<Generated> generated_;  // generated code for this model, or none (Pinocchio's generic algorithms)
  int first_frame_ = -1, added_frames_ = 0;  // add_frame's first id, and how many: the generated frames are 0 .. n-1
};

}  // namespace formation
