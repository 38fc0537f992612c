"""The fast simulation path: the compiled loop behind the call of :func:`formation.simulation.simulate`.

Two engines, one semantics. The per-robot path (:mod:`formation.simulation`,
the laws of :mod:`formation.control` evaluated one local view at a time) is the
readable specification, and the fallback where nothing can be compiled. The
compiled path (:mod:`formation.compiled`, ``formation/_native.cpp``, with the
straight-line dynamics of :mod:`formation.codegen` and OpenMP threads) is the
fast one, held equal to it to 1e-9 by ``tests/test_fast_path.py``,
``tests/test_native.py``, ``tests/test_compiled.py`` and
``tests/test_imperfections.py``. This module is the fast path's front door:
:func:`simulate_fast` and :class:`FastFormation` take the same arguments as the
per-robot path and raise :class:`FastPathUnsupportedError` (a
:class:`~formation.errors.FormationError`) for what the compiled loop does not
compute (its extension not built, a controller subclass, a joint type it does
not rebuild); ``formation-run --engine auto`` then takes the per-robot path.

A third engine, batched Pinocchio calls from NumPy over one ``pin.ModelPool``,
served installs without a C++ compiler until 2026-12. It repeated every law a
third time, covered only identical arms with joint-synchronisation edges, and
was 3-10× slower than the compiled loop; it is gone (issue 14). Without a
compiler the per-robot path runs everything.

The polarisation identity the compiled loop (and the generated code) uses for
``H q̈_r + C(q, q̇) q̇_r + G`` in one pass of RNEA pairs: RNEA gives
``rnea(q, x, a) = H a + b(x, x) + G`` with ``b(v, w) = C(q, v) w`` symmetric and
bilinear (Pinocchio's Christoffel Coriolis matrix), so with
``x₁ = (v + w)/√5`` and ``x₂ = v − w``

    H a + C(q, v) w + G = 5/4 rnea(q, (v + w)/√5, 4a/5) − 1/4 rnea(q, v − w, 0)   (:func:`rnea_polarised`)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import pinocchio as pin

from .compiled import CompiledFormation
from .control.base import FormationController, RobotState
from .errors import FastPathUnsupportedError, list_choices
from .results import SimulationResult
from .simulation import Observer, SimulationSettings

__all__ = ["BACKENDS", "FastPathUnsupportedError", "FastFormation", "POLARISATION", "rnea_polarised", "simulate_fast"]

#: ``(c₁, α, c₂, γ)``: ``H a + C(q,v) w + G = c₁ rnea(q, α(v+w), a/c₁) + c₂ rnea(q, γ(v−w), 0)``
#: (needs ``c₁α² = ¼``, ``c₂γ² = −¼``, ``c₁ + c₂ = 1``; the loop relies on γ = 1).
POLARISATION = (1.25, 1.0 / math.sqrt(5.0), -0.25, 1.0)

#: Fast-path backends (:class:`FastFormation`'s ``backend``): the compiled loop, by either name.
BACKENDS = ("auto", "native")


def rnea_polarised(model: pin.Model, data: pin.Data, q, v, w, a) -> np.ndarray:
    """``H(q) a + C(q, v) w + G(q)`` from two RNEA calls (the polarisation identity above).

    A readable single-robot version of what the compiled loop does; the tests
    check it against ``crba``, ``computeCoriolisMatrix`` and ``computeGeneralizedGravity``.
    """
    c1, alpha, c2, gamma = POLARISATION
    first = pin.rnea(model, data, q, alpha * (v + w), a / c1).copy()
    second = pin.rnea(model, data, q, gamma * (v - w), np.zeros_like(a)).copy()
    return c1 * first + c2 * second


class FastFormation:
    """The compiled loop for one controller; :meth:`run` simulates.

    Args:
        controller: a :class:`~formation.control.FormationRegulation`,
            :class:`~formation.control.FormationTracking` or
            :class:`~formation.control.DelayedFormationTracking` (exactly).
        num_threads: threads of the compiled loop, or ``"auto"``
            (:class:`~formation.compiled.CompiledFormation`).
        backend: ``"auto"`` or ``"native"`` (the same: the compiled loop).

    Raises:
        FastPathUnsupportedError: the compiled loop is not built, or does not
            compute this formation exactly (the message says what and why).
    """

    def __init__(self, controller: FormationController, num_threads: int | str = 1, backend: str = "auto") -> None:
        if backend not in BACKENDS:
            raise FastPathUnsupportedError(
                f"unknown fast-path backend {backend!r}; valid: {list_choices(BACKENDS)} (the NumPy backend is retired: "
                "formation.simulation.simulate runs what the compiled loop does not)"
            )
        self.controller = controller
        self.backend = "native"
        self._compiled = CompiledFormation(controller, num_threads=num_threads)

    @property
    def compiled(self) -> CompiledFormation:
        return self._compiled

    def run(
        self,
        settings: SimulationSettings,
        initial: Mapping[str, RobotState] | None = None,
        observers: Sequence[Observer] = (),
        imperfections=None,
    ) -> SimulationResult:
        """Simulate like :func:`formation.simulation.simulate` (observers: every sample, or their ``observe_every``)."""
        return self._compiled.run(settings, initial, observers, imperfections)


def simulate_fast(
    controller: FormationController,
    settings: SimulationSettings,
    initial: Mapping[str, RobotState] | None = None,
    *,
    observers: Sequence[Observer] = (),
    num_threads: int | str = 1,
    backend: str = "auto",
    imperfections=None,
) -> SimulationResult:
    """:func:`formation.simulation.simulate` on the compiled loop: same arguments, same result.

    Raises:
        FastPathUnsupportedError: the formation or controller is outside the compiled loop.
        SimulationSettingsError: an initial state is missing.
    """
    return FastFormation(controller, num_threads=num_threads, backend=backend).run(settings, initial, observers, imperfections)
