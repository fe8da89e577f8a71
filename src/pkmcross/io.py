"""Files: JSON and CSV writers used by the CLI. The only module (with plotting) that writes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

__all__ = ["write_json", "write_csv", "ensure_dir"]


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def ensure_dir(path) -> Path:
    """Create ``path`` (and parents); raise a clear error if it is not writable."""
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    if not os.access(p, os.W_OK):
        raise PermissionError(f"output directory {p} is not writable")
    return p


def write_json(path, data) -> Path:
    """Write ``data`` as indented JSON; NaN/Inf become null (strict JSON)."""
    def clean(o):
        if isinstance(o, dict):
            return {str(k): clean(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(v) for v in o]
        if isinstance(o, np.ndarray):
            return clean(o.tolist())
        if isinstance(o, (float, np.floating)):
            return float(o) if np.isfinite(o) else None
        return o
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(clean(data), indent=2, default=_default, allow_nan=False))
    tmp.replace(path)
    return path


def write_csv(path, columns: dict) -> Path:
    """Write equal-length 1-D columns with a header row."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], float) for n in names])
    path = Path(path)
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
    return path
