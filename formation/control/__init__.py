"""The paper's three distributed controllers, one module each."""

from .base import (
    ControlOutput,
    FormationController,
    LocalView,
    NeighbourLink,
    ReferenceMessage,
    RobotState,
    local_view,
)
from .delayed import DelayedFormationTracking
from .regulation import FormationRegulation, virtual_force_feedback
from .tracking import FormationTracking

__all__ = [
    "ControlOutput",
    "DelayedFormationTracking",
    "FormationController",
    "FormationRegulation",
    "FormationTracking",
    "LocalView",
    "NeighbourLink",
    "ReferenceMessage",
    "RobotState",
    "local_view",
    "virtual_force_feedback",
]
