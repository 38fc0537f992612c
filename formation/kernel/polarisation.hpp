// The polarisation identity of the tracking law's dynamics term (formation/polarisation.py, where it
// is derived): with rnea(q, x, a) = H a + b(x, x) + G and b(v, w) = C(q, v) w symmetric and bilinear,
//
//     H a + C(q, v) w + G = c1 rnea(q, α (v + w), a / c1) + c2 rnea(q, γ (v − w), 0),
//
// c1 α² = 1/4, c2 γ² = −1/4, c1 + c2 = 1. The loop (Dynamics::polarised) relies on γ = 1; the
// generated code folds formation.polarisation.POLARISATION, which tests/test_native.py holds equal
// to these (formation._native.POLARISATION).
#pragma once

#include <cmath>

namespace formation::polarisation {

constexpr double c1 = 1.25, c2 = -0.25, gamma = 1.0;
inline double alpha() { return 1.0 / std::sqrt(5.0); }

}  // namespace formation::polarisation
