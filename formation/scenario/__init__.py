"""Scenario files: YAML → validated :class:`Scenario` → built robots, graph, controller, settings.

The flow has two steps so that every mistake is reported before anything runs:

1. :func:`load_scenario` (or :func:`parse_scenario` for text) reads the YAML
   with ``yaml.SafeLoader`` *node by node* (``yaml.compose``), so that every
   value keeps its line number, validates it with the pydantic models of
   :mod:`.format` and the checks across keys, and returns plain frozen
   dataclasses. No robot model is loaded yet; the run's sizes are checked
   (:mod:`.sizes`), so that nothing accepted is too large to run.
2. :func:`build` loads the URDFs and makes the core objects (:class:`Robot`,
   :class:`FormationGraph`, the controller, the leader reference, the initial
   states and :class:`SimulationSettings`). Errors the core raises here (a
   URDF that does not parse, a gain of the wrong size, an unknown frame, ...)
   are mapped back to the key path of the item that caused them.

Every error is a :class:`ScenarioError` whose message reads
``<file>: <key path>: <what was expected> (line N)``, e.g.
``paper.yaml: edges[3].gain: expected a positive number, got -1 (line 41)``.

Numbers may be written as simple expressions in strings or plain scalars:
``pi/4``, ``-pi/3``, ``30*deg``, ``2*pi*0.5``, ``sqrt(2)/2``, ``1e-3``
(the names are ``pi``, ``tau``, ``e``, ``deg`` = π/180; the functions
``sqrt``, ``sin``, ``cos``; the operators ``+ - * / **`` and parentheses).
The format is defined once, key by key, in :mod:`.format` (and the constraint
kinds in :mod:`.edges`): the validator, the JSON Schema (:func:`scenario_schema`,
``formation-run --schema``) and the key tables of ``docs/scenarios.md`` all come
from it.
"""


from .build import BuiltScenario, build
from .errors import ScenarioError, format_path
from .expressions import evaluate_expression
from .schema import scenario_schema, schema_json
from .format import CONTROLLER_TYPES, PROPAGATIONS, REFERENCE_KINDS
from .spec import (
    CircleReferenceSpec,
    ConstantReferenceSpec,
    ConstraintSpec,
    ControllerSpec,
    EdgeSpec,
    OutputSpec,
    RobotSpec,
    Scenario,
    SinusoidReferenceSpec,
    WaypointReferenceSpec,
)
from .validate import load_scenario, parse_scenario

__all__ = [
    "CONTROLLER_TYPES",
    "PROPAGATIONS",
    "REFERENCE_KINDS",
    "BuiltScenario",
    "CircleReferenceSpec",
    "ConstantReferenceSpec",
    "ConstraintSpec",
    "ControllerSpec",
    "EdgeSpec",
    "OutputSpec",
    "RobotSpec",
    "Scenario",
    "ScenarioError",
    "SinusoidReferenceSpec",
    "WaypointReferenceSpec",
    "build",
    "evaluate_expression",
    "format_path",
    "load_scenario",
    "parse_scenario",
    "scenario_schema",
    "schema_json",
]

