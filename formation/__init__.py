"""formation: distributed formation control of robot manipulators (Y.-H. Liu), on Pinocchio.

The core (robots, constraints, graph, controllers, simulation, results)
imports neither YAML, matplotlib nor meshcat; those live at the edges. The
public names below are imported from their modules on first use.
"""

from typing import TYPE_CHECKING

# The public names, imported from their modules on first use (PEP 562): `import formation.viz.figures` (the
# figure process) or `formation.cli --help` need none of them, and formation.constraints alone imports
# Pinocchio (0.2-0.4 s).
_EXPORTS = {
    "CONSTRAINT_KINDS": "constraints", "Constraint": "constraints", "FramePoseOffset": "constraints",
    "FramePositionOffset": "constraints", "JointSynchronization": "constraints",
    "DelayedFormationTracking": "control", "FormationController": "control", "FormationRegulation": "control",
    "FormationTracking": "control", "LocalView": "control", "ReferenceMessage": "control", "RobotState": "control",
    "FormationError": "errors",
    "Edge": "graph", "FormationGraph": "graph",
    "ConstantReference": "reference", "LeaderReference": "reference", "SinusoidReference": "reference",
    "WaypointReference": "reference",
    "SimulationResult": "results",
    "Robot": "robot", "placement": "robot",
    "SimulationSettings": "simulation", "control_step": "simulation", "initial_states": "simulation",
    "simulate": "simulation",
}

if TYPE_CHECKING:  # what static tools see: the names as the eager imports gave them
    from .constraints import CONSTRAINT_KINDS, Constraint, FramePoseOffset, FramePositionOffset, JointSynchronization
    from .control import (
        DelayedFormationTracking,
        FormationController,
        FormationRegulation,
        FormationTracking,
        LocalView,
        ReferenceMessage,
        RobotState,
    )
    from .errors import FormationError
    from .graph import Edge, FormationGraph
    from .reference import ConstantReference, LeaderReference, SinusoidReference, WaypointReference
    from .results import SimulationResult
    from .robot import Robot, placement
    from .simulation import SimulationSettings, control_step, initial_states, simulate


def __getattr__(name: str):
    from importlib import import_module
    from importlib.util import find_spec

    module = _EXPORTS.get(name)
    if module is None:
        if not name.startswith("_") and find_spec(f"{__name__}.{name}") is not None:
            return import_module(f".{name}", __name__)  # a submodule, as the eager imports left them reachable
        raise AttributeError(f"module 'formation' has no attribute {name!r}")
    value = getattr(import_module(f".{module}", __name__), name)
    globals()[name] = value  # once: the next access is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


__version__ = "0.1.0"

__all__ = [
    "CONSTRAINT_KINDS",
    "ConstantReference",
    "Constraint",
    "DelayedFormationTracking",
    "Edge",
    "FormationController",
    "FormationError",
    "FormationGraph",
    "FormationRegulation",
    "FormationTracking",
    "FramePoseOffset",
    "FramePositionOffset",
    "JointSynchronization",
    "LeaderReference",
    "LocalView",
    "ReferenceMessage",
    "Robot",
    "RobotState",
    "SimulationResult",
    "SimulationSettings",
    "SinusoidReference",
    "WaypointReference",
    "control_step",
    "initial_states",
    "placement",
    "simulate",
]
