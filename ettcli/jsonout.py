"""JSON for results: numpy values become Python ones, non-finite numbers become null."""

from __future__ import annotations

import json
import math


def jsonable(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if hasattr(x, "tolist"):  # numpy arrays and scalars
        return jsonable(x.tolist())
    return x


def dumps(obj) -> str:
    return json.dumps(jsonable(obj), indent=2, allow_nan=False)
