"""formation: distributed formation control of robot manipulators (Y.-H. Liu), on Pinocchio.

The core (robots, constraints, graph, controllers, simulation, results)
imports neither YAML, matplotlib nor meshcat; those live at the edges.
"""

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
