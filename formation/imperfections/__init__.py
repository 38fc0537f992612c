"""An imperfect world: network delays and losses, sensor noise and model error.

See :mod:`.network`, :mod:`.sensing`, :mod:`.model_error` and
docs/imperfections.md (what the paper's theorems cover and what they do not).
"""

from .model_error import ModelError, Payload, friction_torque
from .network import Delivery, LinkSettings, Network, NetworkDraws
from .sensing import SensorModel, SensorNoise, Sensing
from .world import Imperfections, perturbation_kinds, perturbation_label

__all__ = [
    "Delivery",
    "Imperfections",
    "LinkSettings",
    "ModelError",
    "Network",
    "NetworkDraws",
    "Payload",
    "SensorModel",
    "SensorNoise",
    "Sensing",
    "friction_torque",
    "perturbation_kinds",
    "perturbation_label",
]
