"""What the agents take from the in-process simulator, in one place.

An agent runs the very computation of :func:`formation.simulation.simulate`
for one robot: the same sensors, plant integration, saturation and divergence
checks, and the launcher records with the same recorder, so that a lockstep
run equals the in-process one. Those pieces are private to
:mod:`formation.simulation`; this module is the only one that reaches for
them, so that a change of their signatures is one edit here.
"""

from __future__ import annotations

import numpy as np

from .. import simulation as _simulation
from ..control.base import RobotState
from ..simulation import SimulationSettings, run_settings

__all__ = ["Recorder", "bounded_joints", "divergence", "integrate_plant", "plant_of", "run_settings", "saturate", "sensor_noise", "torque_is_finite"]

#: ``Recorder(graph, controller, capacity, measured)``, ``.record(t, states, torques, measured)``, ``.result(status, reason, settings)``
Recorder = _simulation._Recorder


def integrate_plant(plant, state: RobotState, torque: np.ndarray, settings: SimulationSettings, friction) -> RobotState:
    """One robot's plant over one control period with ``torque`` held (the simulator's integrator)."""
    return RobotState(
        *_simulation._integrate(
            plant, state.q, state.v, torque, settings.step, settings.substeps, settings.integrator, friction
        )
    )


def divergence(name: str, state: RobotState, limit: float | None, bounded: np.ndarray) -> str:
    """``""``, or why robot ``name``'s state stops the run (the simulator's words)."""
    return _simulation._divergence({name: state}, limit, {name: bounded})


def torque_is_finite(torque: np.ndarray) -> bool:
    return _simulation._first_bad_torque({"": torque}) is None


def saturate(torque: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """The simulator's saturation to the URDF's effort limits."""
    return np.clip(torque, -limit, limit)


def bounded_joints(robot) -> np.ndarray:
    """The entries of ``q`` that ``state_limit`` applies to (not continuous joints' lifted angles)."""
    return ~robot.continuous


def sensor_noise(world, graph, samples: int, name: str):
    """Robot ``name``'s sensor noise over the run, drawn as the simulator draws everyone's (``None``: exact sensors)."""
    if world is None or world.sensing is None:
        return None
    sizes = {robot_name: robot.n for robot_name, robot in graph.robots.items()}
    return world.sensing.draw(graph.robot_names, sizes, samples + 1)[name]


def plant_of(world, name: str, robot) -> tuple[object, object]:
    """``(plant, friction)`` of robot ``name``: its model, or its model error's plant (as the simulator builds it)."""
    if world is None or name not in world.model_errors:
        return robot, None
    error = world.model_errors[name]
    friction = error.friction(robot.n)
    return error.plant(robot), friction if any(f.any() for f in friction) else None
