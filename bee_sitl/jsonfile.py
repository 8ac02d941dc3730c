"""JSON files the commands write: strict JSON (no NaN or Infinity), so any reader accepts them."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any


def strict_json(obj: Any) -> Any:
    """The same structure with inf/nan as null, so strict JSON readers accept the file."""
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict_json(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented strict JSON (non-finite numbers as null); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(strict_json(obj), indent=2, allow_nan=False))
    return path
