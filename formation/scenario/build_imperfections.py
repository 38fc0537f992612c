"""``network:``, ``sensing:`` and ``robots[k].model_error`` → :class:`formation.imperfections.Imperfections`.

Per-edge and per-robot keys override the global ones key by key. Errors that
need the built robots (a noise vector of the wrong length, a payload frame the
model does not have) name their key path.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ..errors import ImperfectionError
from ..imperfections import Imperfections, LinkSettings, ModelError, Network, Payload, SensorModel, Sensing
from .spec import Scenario


def build_imperfections(scenario: Scenario, graph, guarded: Callable[[str, Callable[[], Any]], Any]) -> Imperfections | None:
    """The scenario's imperfections (``None`` when it writes none of their keys)."""
    network = _network(scenario)
    sensing = _sensing(scenario, graph)
    errors = {}
    for k, spec in enumerate(scenario.robots):
        if spec.model_error is None:
            continue
        where = f"robots[{k}].model_error"
        robot = graph.robots[spec.name]
        me = spec.model_error
        for key in ("viscous_friction", "coulomb_friction"):
            _check_length(scenario, f"{where}.{key}", getattr(me, key), robot)
        payload = None
        if me.payload is not None:
            p = me.payload
            payload = guarded(f"{where}.payload", lambda p=p: Payload(p.frame, p.mass, p.com, p.inertia))
        error = ModelError(me.mass_scale, payload, me.viscous_friction, me.coulomb_friction)
        guarded(f"{where}.payload.frame", lambda error=error, robot=robot: error.plant_model(robot))
        errors[spec.name] = error
    if network is None and sensing is None and not errors:
        return None
    return Imperfections(network, sensing, errors)


def _network(scenario: Scenario) -> Network | None:
    top = scenario.network
    if top is None and not any(edge.network for edge in scenario.edges):
        return None
    tracking = scenario.controller.type == "tracking"
    own_delay = (1 if scenario.controller.propagation == "delayed" else 0) if tracking else 0
    links = []
    for edge in scenario.edges:
        override = edge.network

        def pick(key: str, default):
            for source in (override, top):
                value = getattr(source, key, None) if source is not None else None
                if value is not None:
                    return value
            return default

        links.append(LinkSettings(pick("message_delay", own_delay), pick("state_delay", 0), pick("loss", 0.0)))
    return Network(tuple(links), top.seed if top is not None else 0)


def _sensing(scenario: Scenario, graph) -> Sensing | None:
    top = scenario.sensing
    if top is None and not any(robot.sensing for robot in scenario.robots):
        return None
    sensors = {}
    for k, spec in enumerate(scenario.robots):
        robot = graph.robots[spec.name]
        values = {}
        for key in ("q_noise", "v_noise", "q_resolution"):
            own = getattr(spec.sensing, key) if spec.sensing is not None else None
            value = own if own is not None else (getattr(top, key) if top is not None else 0.0)
            where = f"robots[{k}].sensing.{key}" if own is not None else f"sensing.{key}"
            _check_length(scenario, where, value, robot)
            values[key] = value
        sensors[spec.name] = SensorModel.make(robot.n, **values)
    return Sensing(sensors, top.seed if top is not None else 0)


def _check_length(scenario: Scenario, where: str, value, robot) -> None:
    if isinstance(value, tuple) and len(value) != robot.n:
        raise scenario.error(
            where, f"expected a number or {robot.n} entries (robot {robot.name!r} has {robot.n} joints), got {len(value)}"
        )


__all__ = ["ImperfectionError", "build_imperfections"]
