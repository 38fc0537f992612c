"""The fast simulation path: the compiled loop behind the call of :func:`formation.simulation.simulate`.

Two engines, one semantics. The per-robot path (:mod:`formation.simulation`,
the laws of :mod:`formation.control` evaluated one local view at a time) is the
readable specification, and the fallback where nothing can be compiled. The
compiled path (:mod:`formation.compiled`, ``formation/kernel/``, with the
straight-line dynamics of :mod:`formation.codegen` and OpenMP threads) is the
fast one, held equal to it to 1e-9 by ``tests/test_fast_path.py``,
``tests/test_native.py``, ``tests/test_compiled.py`` and
``tests/test_imperfections.py``. This module is the fast path's front door:
:func:`simulate_fast` and :class:`FastFormation` take the same arguments as the
per-robot path and raise :class:`FastPathUnsupportedError` (a
:class:`~formation.errors.FormationError`) for what the compiled loop does not
compute (its extension not built, a controller subclass, a joint type it does
not rebuild); ``formation-run --engine auto`` then takes the per-robot path.

There is no third engine: without a compiler the per-robot path runs everything.

The tracking torque's ``H q̈_r + C(q, q̇) q̇_r + G`` is computed on the
compiled path by the polarisation identity of :mod:`formation.polarisation`
(:data:`POLARISATION`, :func:`rnea_polarised`, re-exported here).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from .compiled import CompiledFormation
from .control.base import FormationController, RobotState
from .errors import FastPathUnsupportedError, list_choices
from .polarisation import POLARISATION, rnea_polarised
from .results import SimulationResult
from .simulation import Observer, SimulationSettings

__all__ = ["BACKENDS", "FastPathUnsupportedError", "FastFormation", "POLARISATION", "rnea_polarised", "simulate_fast"]

#: Fast-path backends (:class:`FastFormation`'s ``backend``): the compiled loop, by either name.
BACKENDS = ("auto", "native")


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

    def run_reduced(self, settings: SimulationSettings, initial=None, imperfections=None, *, final_window: float):
        """:meth:`run`, keeping no time series (:meth:`formation.compiled.CompiledFormation.run_reduced`)."""
        return self._compiled.run_reduced(settings, initial, imperfections, final_window=final_window)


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
