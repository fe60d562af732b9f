"""JSON-ready copies of results, in one place, with one rule for numbers that are not finite."""

import math
from pathlib import PurePath


def json_ready(value):
    """A copy of `value` that `json.dumps(..., allow_nan=False)` accepts: dicts (keys as text),
    lists and tuples (as lists), numpy arrays and scalars (as Python numbers and lists), paths
    (as text); a float that is NaN or infinite becomes None (JSON null), since strict JSON has
    no NaN and readers such as browsers and `jq` reject it. Readers that want NaN back map null
    to NaN for the numeric fields they know."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, str):  # numpy array or scalar
        return json_ready(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, PurePath):
        return str(value)
    return value
