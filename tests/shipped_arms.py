"""Every distinct arm and moving robot of the shipped scenarios, loaded as a run loads it: the
generated-dynamics tests (tests/test_codegen.py) and benchmark (benchmarks/bench_codegen.py) go
through them."""

from __future__ import annotations

from formation.robot import Robot, placement
from formation.scenario import load_scenario
from formation.scenario.selection import selection_locks
from formation.shipped import shipped_scenarios


#: ``(scenario, robot)`` of every distinct arm of the shipped scenarios (model, locked joints and
#: ``joints:`` selection; the other robots of the scenarios are copies of these, placed elsewhere).
SHIPPED_ARMS: tuple[tuple[str, str], ...] = (
    ("paper", "1"),
    ("ur5_pandas", "ur5"),
    ("ur5_pandas", "panda_a"),
    ("z1_row", "left"),
    ("kinova_pair", "leader"),
    ("baxter_arms", "left"),
    ("baxter_arms", "right"),
    ("own_arms", "xarm"),
    ("own_arms", "so"),
    ("own_arms", "ur10"),
)

#: ``(scenario, robot)`` of every distinct robot on a root joint of the shipped scenarios: a planar
#: base, a free flyer and TIAGo (a planar root, its wheels locked, an arm on it).
SHIPPED_MOVING: tuple[tuple[str, str], ...] = (
    ("fleet_v", "leader"),
    ("free_flyers", "a"),
    ("mobile_manipulator", "tiago"),
)


def shipped_arm(scenario_name: str, robot_name: str):
    """Robot ``robot_name`` of shipped scenario ``scenario_name`` as ``formation.scenario.build`` loads it
    (locked joints, ``joints:`` selection, base placement and so gravity), and the frames its scenario's
    edges name on it (none for joint-space edges): ``(Robot, [frame name, ...])``.

    Raises:
        KeyError: no such scenario, or no such robot in it.
    """
    scenario = load_scenario(shipped_scenarios()[scenario_name])
    found = [(k, spec) for k, spec in enumerate(scenario.robots) if spec.name == robot_name]
    if not found:
        raise KeyError(f"no robot {robot_name!r} in the shipped scenario {scenario_name!r}")
    k, spec = found[0]
    robot = Robot.from_urdf(
        spec.name, spec.urdf, placement(spec.xyz, spec.rpy), locked_joints=selection_locks(scenario, k, spec),
        root_joint=spec.root_joint or "urdf",
    )
    frames = [
        edge.constraint.parameters[key]
        for edge in scenario.edges
        for side, key in ((edge.i, "frame_i"), (edge.j, "frame_j"))
        if side == robot_name and edge.constraint.parameters.get(key)
    ]
    return robot, frames
