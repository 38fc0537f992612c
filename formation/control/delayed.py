"""Formation tracking with delayed reference propagation (Section V, eq. 46).

The law is that of :mod:`formation.control.tracking`, but each follower uses
the reference message its parent sent one sample earlier:

    q̇_ip(t) = −J_il⁺(t) J_li(t) (q̇_lp(t − Δt) + ε_i J_liᵀ(t) Δf_il(t))    (46)

and likewise ``q̈_lp(t − Δt)`` in the nominal acceleration. A robot then needs
only its own state, its neighbours' states and one message from one sample
ago: the controller is truly distributed. Theorem 3: the steady errors are
bounded by ``c·Δt``.

The one-sample buffer is seeded at the first sample with the parent's first
message (a buffer starting at zero makes q̈_r spike at t = 0).
"""

from __future__ import annotations

from .tracking import FormationTracking


class DelayedFormationTracking(FormationTracking):
    """Eq. 46: :class:`FormationTracking` with each parent's message delayed by one sample.

    >>> from formation.paper import SECTION6_GAINS as g, section6_graph
    >>> from formation.reference import SinusoidReference
    >>> controller = DelayedFormationTracking(section6_graph(), SinusoidReference.paper(), damping=g["damping"],
    ...                                       lam=g["lam"], beta=g["beta"], epsilon=g["epsilon"])
    >>> controller.message_delay  # samples
    1
    """

    message_delay = 1
