"""What a run says besides its log rows: the ``foxglove.Log`` levels of its events, and nested
metadata flattened into MCAP's map of strings.

Apart from ``hdpt.io.mcap_log`` so that a run without a log (``--no-log``) imports neither that
module nor its encoder's thread pool.
"""

from __future__ import annotations

INFO, WARNING, FATAL = 2, 3, 5  # foxglove.LogLevel


def flatten(d: dict, prefix: str = "") -> dict[str, str]:
    """Nested dict -> flat {"a.b": "value"} of strings (MCAP metadata values are strings)."""
    out: dict[str, str] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, float):
            out[key] = f"{v:.10g}"
        else:
            out[key] = str(v)
    return out
