"""The one exception of the generated-dynamics package."""

from __future__ import annotations

from ..errors import FormationError


class CodegenUnavailable(FormationError):
    """Generated dynamics cannot be had for this model; use Pinocchio's generic algorithms.

    The message says why: a joint type the generator does not write (naming the
    joint and the types it does), a model over the size limit, a generation over
    its time budget, no C compiler, or a compiler error (with its output).
    """
