"""Plain JSON values: what ``summary.json`` and a study's ``study.json`` hold."""

from __future__ import annotations

import math
from typing import Any


def strict_json(value: Any) -> Any:
    """Non-finite floats become ``None`` (``null``), recursively, so that the file is strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value
