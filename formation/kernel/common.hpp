// What every room of the compiled loop shares: Pinocchio's and Eigen's headers, the array types,
// the argument checks, exception-safe sizing, and two small numeric helpers.
#pragma once

// Pinocchio's joint variant needs these (its CMake targets set them). The relaxed get
// lets Pinocchio look for mimic joints in a variant that has none (it finds none).
#define BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS
#define BOOST_MPL_LIMIT_LIST_SIZE 30
#define BOOST_MPL_LIMIT_VECTOR_SIZE 30
#define BOOST_FUSION_INVOKE_MAX_ARITY 12
#define BOOST_VARIANT_USE_RELAXED_GET_BY_DEFAULT

#include <pinocchio/multibody.hpp>

#include <Eigen/Core>

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>

namespace formation {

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
using Matrix6 = Eigen::Matrix<double, 6, 6>;
using Vector6 = Eigen::Matrix<double, 6, 1>;

// A size the loop cannot hold (an integer past its types, or memory that cannot be had): raised
// before anything is allocated where it can be, and in place of std::bad_alloc where it cannot.
// Python sees formation._native.SizeError; formation/compiled.py raises SimulationSizeError.
class SizeError : public std::length_error {
 public:
  using std::length_error::length_error;
};

// `a * b` of sizes, or SizeError naming `what` when it does not fit an Eigen index.
inline Eigen::Index size_product(Eigen::Index a, Eigen::Index b, const char *what) {
  if (a < 0 || b < 0 || (a != 0 && b > std::numeric_limits<Eigen::Index>::max() / a))
    throw SizeError(std::string(what) + ": " + std::to_string(a) + " × " + std::to_string(b) + " entries do not fit");
  return a * b;
}

// x = zeros(rows, cols), with the strong guarantee: on std::bad_alloc x is as it was. (Eigen's own
// resize frees the old block before it allocates the new one, and leaves its pointer at the freed
// block when that allocation throws: the matrix's destructor then frees it a second time. Every
// size the loop takes from its caller goes through here.)
template <typename Dense>
void zeros(Dense &x, Eigen::Index rows, Eigen::Index cols) {
  Dense fresh;
  try {
    fresh = Dense::Zero(rows, cols);  // (an allocation into an empty matrix: nothing to free on failure)
  } catch (const std::bad_alloc &) {
    throw SizeError("cannot allocate " + std::to_string(rows) + " × " + std::to_string(cols) + " doubles");
  }
  x.swap(fresh);
}
template <typename Dense>
void zeros(Dense &x, Eigen::Index size) {
  if constexpr (Dense::ColsAtCompileTime == 1) zeros(x, size, 1); else zeros(x, 1, size);
}

// The array's data, after checking that it holds `size` values (std::invalid_argument naming it).
inline const double *data_of(const Array &a, py::ssize_t size, const char *name) {
  if (a.size() != size)
    throw std::invalid_argument(std::string(name) + ": expected " + std::to_string(size) + " values, got " +
                                std::to_string(a.size()));
  return a.data();
}
inline double *mutable_data_of(Array &a, py::ssize_t size, const char *name) {
  if (a.size() != size)
    throw std::invalid_argument(std::string(name) + ": expected " + std::to_string(size) + " values, got " +
                                std::to_string(a.size()));
  return a.mutable_data();
}
inline const std::int64_t *indices_of(const IndexArray &a, py::ssize_t size, const char *name) {
  if (a.size() != size)
    throw std::invalid_argument(std::string(name) + ": expected " + std::to_string(size) + " values, got " +
                                std::to_string(a.size()));
  return a.data();
}

namespace {  // (internal linkage: each instantiation has one caller and is inlined into it)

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
inline double wrap_angle(double x) {
  constexpr double pi = 3.141592653589793, two_pi = 2.0 * 3.141592653589793;
  double m = std::fmod(pi - x, two_pi);
  if (m != 0.0) {
    if (m < 0.0) m += two_pi;
  } else {
    m = 0.0;
  }
  return pi - m;
}

}  // namespace

// out = K x, K square (m × m, column-major), column by column; out must not overlap x.
// (m: an int, or with_joints' compile-time count; at a few joints a loop costs less than Eigen's GEMV)
template <typename Joints>
inline void product(double *out, const double *K, const double *x, Joints m) {
  for (int r = 0; r < m; ++r) out[r] = 0.0;
  for (int c = 0; c < m; ++c) {
    const double xc = x[c], *column = K + static_cast<std::ptrdiff_t>(int(m)) * c;
    for (int r = 0; r < m; ++r) out[r] += column[r] * xc;
  }
}
// out = a − B x, B square (n × n, column-major), column by column; out must not overlap a or x.
template <typename Joints>
inline void subtract_product(double *out, const double *a, const double *B, const double *x, Joints n) {
  for (int r = 0; r < n; ++r) out[r] = a[r];
  for (int c = 0; c < n; ++c) {
    const double xc = x[c], *column = B + static_cast<std::ptrdiff_t>(int(n)) * c;
    for (int r = 0; r < n; ++r) out[r] -= column[r] * xc;
  }
}

// An SE(3) placement from a row-major 4 × 4 homogeneous matrix.
inline pin::SE3 placement_of(const double *T) {
  const CMapM M(T, 4, 4);
  return pin::SE3(Eigen::Matrix3d(M.topLeftCorner<3, 3>()), Eigen::Vector3d(M.topRightCorner<3, 1>()));
}

}  // namespace formation
