"""All the imperfections of one run, between the robots and their laws.

The control laws do not change: they still take a local view. What changes is
what goes into it (a measured state, delivered neighbour states and messages)
and which plant integrates the torque. Both simulation paths take one
:class:`Imperfections` and apply it identically (tested to 1e-9).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from ..errors import ImperfectionError
from .model_error import ModelError
from .network import Network
from .sensing import Sensing


@dataclass(frozen=True)
class Imperfections:
    """A run's network, sensors and model errors; each ``None``/empty when ideal.

    Attributes:
        network: per-edge delays and losses (``None``: every message on time,
            reference messages delayed by the controller's own ``message_delay``).
        sensing: the joint sensors (``None``: exact measurements).
        model_errors: by robot name, how its plant differs from its model.
    """

    network: Network | None = None
    sensing: Sensing | None = None
    model_errors: Mapping[str, ModelError] = field(default_factory=dict)

    def effective(self, controller) -> "Imperfections | None":
        """Only what changes the run (ideal parts dropped); ``None`` if nothing does.

        A run with ideal settings written out is then the very same computation as a
        run without them (bit for bit).

        Raises:
            ImperfectionError: a setting names unknown robots or does not fit the graph.
        """
        graph = controller.graph
        network = self.network
        if network is not None:
            if len(network.links) != len(graph.edges):
                raise ImperfectionError(f"the network has {len(network.links)} links for {len(graph.edges)} edges")
            delays = network.message_delays
            if not controller.propagates_reference and delays.any():
                raise ImperfectionError(
                    f"{type(controller).__name__} sends no reference messages: message_delay must be 0"
                )
            if network.ideal_for(controller.message_delay if controller.propagates_reference else 0):
                network = None
        sensing = self.sensing
        if sensing is not None:
            roots = {name: robot.root.nv for name, robot in graph.robots.items() if robot.root is not None}
            sensing.check({name: robot.n for name, robot in graph.robots.items()}, roots)
            if sensing.ideal:
                sensing = None
        unknown = [name for name in self.model_errors if name not in graph.robots]
        if unknown:
            raise ImperfectionError(f"model_errors name unknown robots {unknown}; robots: {list(graph.robot_names)}")
        errors = {name: error for name, error in self.model_errors.items() if not error.ideal}
        if network is None and sensing is None and not errors:
            return None
        return Imperfections(network, sensing, errors)

    def describe(self, graph, message_delay: int) -> dict:
        """What is perturbed, for ``summary.json`` and the figures (empty when nothing is)."""
        out: dict = {}
        if self.network is not None:
            out["network"] = self.network.describe([edge.name for edge in graph.edges], message_delay)
        if self.sensing is not None:
            out["sensing"] = self.sensing.describe()
        if self.model_errors:
            out["model_error"] = {
                name: error.describe(graph.robots[name].n) for name, error in self.model_errors.items()
            }
        return out


def perturbation_label(described: dict) -> str:
    """A short line for titles and the printed summary: ``""`` when nothing is perturbed.

    ``described`` is :meth:`Imperfections.describe`'s (``summary.json``'s ``imperfections``).
    """
    parts = []
    network = described.get("network")
    if network:
        words = [f"message delay {network['message_delay']}", f"state delay {network['state_delay']}"]
        words.append(f"loss {network['loss']:g}")
        if network.get("edges"):
            words.append(f"{len(network['edges'])} edge(s) differ")
        parts.append("network: " + ", ".join(words))
    sensing = described.get("sensing")
    if sensing:
        parts.append(f"sensing on {len(sensing['robots'])} robot(s)")
    model = described.get("model_error")
    if model:
        parts.append("model error on " + ", ".join(model))
    return "; ".join(parts)


def perturbation_kinds(described: dict) -> str:
    """The kinds perturbed, ``"network, sensing, model error"``, short enough for a figure's title."""
    names = {"network": "network", "sensing": "sensing", "model_error": "model error"}
    return ", ".join(names[key] for key in names if described.get(key))
