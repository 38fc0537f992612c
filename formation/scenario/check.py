"""What ``formation-run --check`` prints about a built scenario beyond "valid".

Why: what the toolkit computed rather than read (the joints a selection
locks, the offsets of ``offset: initial``, the gains left to ``auto``) is
invisible in the file; ``--check`` shows it before anything runs, with every
gain marked derived or given and the stability pre-check's verdict, so that a
user can see the formation and the gains the run will use, or copy the
numbers into the file. Lines only: the caller prints them.
"""

from __future__ import annotations

from ..errors import list_choices
from .build import BuiltScenario, kind_of
from .edges import _numbers


def selection_lines(built: BuiltScenario) -> list[str]:
    """One line per robot with ``joints:`` or ``locked_joints``: what it controls and what is held, at which value."""
    lines = []
    for spec, robot in zip(built.scenario.robots, built.robots):
        locked = built.locked_joints.get(spec.name) or {}
        if spec.joints is None and not locked:
            continue
        held = ", ".join(f"{name} = {value:g}" for name, value in locked.items())
        kept = len(robot.joint_names)
        total = kept + len(locked)
        lines.append(f"robot {spec.name}: joints {list_choices(robot.joint_names)} ({kept} of {total}); {len(locked)} locked: {held}")
    return lines


def coordinate_lines(built: BuiltScenario) -> list[str]:
    """Every robot's coordinates in order, with their units: its configuration ``q`` and velocity ``v``
    (a root's pose coordinates and body twist first, then the URDF's joints)."""
    lines = ["coordinates (q: the configuration, v: the velocity, in order):"]
    for robot in built.robots:
        q_labels, v_labels = robot.space.labels()
        kind = "fixed base" if robot.root is None else f"{robot.root.kind} root"
        lines.append(f"  robot {robot.name} ({kind}, nq = {robot.nq}, nv = {robot.n})")
        lines.append(f"    q: {', '.join(q_labels)}")
        if robot.root is None:  # v is q's rates, entry for entry
            lines.append("    v: their rates (rad/s, m/s)")
        else:
            lines.append(f"    v: {', '.join(v_labels)}")
    return lines


def offset_lines(built: BuiltScenario) -> list[str]:
    """The offsets ``offset: initial`` computed, one line per edge, with units (rad or m; m and rad for a pose)."""
    if not built.initial_offsets:
        return []
    kinds = {f"{e.i}-{e.j}": kind_of(e) for e in built.scenario.edges}
    width = max(len(name) for name in built.initial_offsets)
    lines = ["offset: initial (the formation the robots start in):"]
    for name, offset in built.initial_offsets.items():
        lines.append(f"  edge {name:<{width}}  {kinds[name].kind:<12}  {kinds[name].offset_text(offset)}")
    return lines


def _value(value) -> str:
    if isinstance(value, list) and value and isinstance(value[0], list):
        return "[" + ", ".join(_numbers(row) for row in value) + "]"
    return _numbers(value) if isinstance(value, list) else f"{float(value):.6g}"


def _mark(derived: bool) -> str:
    return "derived" if derived else "given"


def gain_lines(built: BuiltScenario) -> list[str]:
    """The gains the run will use, per robot (per joint) and per edge, each marked ``derived`` or ``given``."""
    gains = built.gains
    if gains is None:
        return []
    table = gains.table
    rates = ""
    if table.get("inner_rate") is not None:
        rates = f"; the rule's rates: ω_B = {table['inner_rate']:.4g} 1/s, ω_o = {table['outer_rate']:.4g} 1/s"
    lines = [f"gains (derived: from each robot's model at its initial state and Δt = {table['control_period']:g} s, docs/gains.md{rates}):"]
    if "lam" in table:
        lines.append(f"  controller  λ = {_value(table['lam']['value'])} 1/s ({_mark(table['lam']['derived'])})")
    if "posture_gain" in table and (table["posture_gain"]["value"] or table["posture_gain"]["derived"]):
        item = table["posture_gain"]
        lines.append(f"  controller  posture k_n = {_value(item['value'])} 1/s ({_mark(item['derived'])})")
    if "leader_stiffness" in table:
        item = table["leader_stiffness"]
        lines.append(f"  controller  A_L = {_value(item['value'])} N·m/rad ({_mark(item['derived'])})")
    width = max((len(j) for r in table["robots"].values() for j in r["joints"]), default=0)
    for name, robot in table["robots"].items():
        scalars = [f"{key[0].replace('b', 'β').replace('e', 'ε')} = {robot[key]['value']:.6g} ({_mark(robot[key]['derived'])})" for key in ("beta", "epsilon") if key in robot]
        lines.append(f"  robot {name}" + (":  " + ", ".join(scalars) if scalars else ""))
        damping = robot["damping"]
        value, flags = damping["value"], damping["derived"]
        if isinstance(value, list) and value and isinstance(value[0], list):
            lines.append(f"    B = {_value(value)} N·m·s/rad (given, a matrix)")
            continue
        if "inertia_damping" in damping:
            lines.append(f"    B(q) = {damping['inertia_damping']:.6g} H(q) at every sample (derived); at the initial state:")
        per_joint = value if isinstance(value, list) else [value] * len(robot["joints"])
        for joint, b, derived in zip(robot["joints"], per_joint, flags):
            unit = "N·s/m" if ".v_" in joint else "N·m·s/rad"  # a root's translation (resolve_gains.velocity_names)
            lines.append(f"    joint {joint:<{width}}  B = {b:.6g} {unit} ({_mark(derived)})")
    for name, edge in table["edges"].items():
        lines.append(f"  edge {name}  K = {_value(edge['value'])} {edge['unit']} ({_mark(edge['derived'])})")
    return lines


def stability_lines(built: BuiltScenario) -> list[str]:
    """The pre-check's verdict: how many margins are violated at the initial state, one line each."""
    gains = built.gains
    if gains is None:
        return []
    if gains.precheck != "done":
        return [gains.precheck]  # "the stability pre-check could not run: ..."
    if not gains.violations:
        return ["stability pre-check: every sampled-data margin holds at the initial state"]
    count = len(gains.violations)
    return [f"stability pre-check: {count} margin{'s' if count != 1 else ''} violated at the initial state:"] + [
        f"  {violation.message}" for violation in gains.violations
    ]


def imperfection_lines(built: BuiltScenario) -> list[str]:
    """What the run perturbs (network, sensing, model error), and that the pre-check does not see it."""
    world = built.imperfections.effective(built.controller) if built.imperfections is not None else None
    if world is None:
        return []
    from ..imperfections import perturbation_label

    label = perturbation_label(world.describe(built.graph, built.controller.message_delay))
    return [
        f"perturbed: {label}",
        "  (outside the paper's theorems; the stability pre-check above assumes exact messages, states and models: "
        "docs/imperfections.md)",
    ]


def check_lines(built: BuiltScenario) -> list[str]:
    """Every line ``--check`` prints after its "valid" line."""
    return coordinate_lines(built) + selection_lines(built) + offset_lines(built) + gain_lines(built) + stability_lines(built) + imperfection_lines(built)
