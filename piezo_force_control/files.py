"""Output files, written so that a reader never sees a partial one: JSON figures.

One JSON helper for the whole package (the subcommands, the identifier node, the
diagnosis report, the benchmarks): numpy values become Python ones, non-finite floats
``null`` (JSON has no NaN), and the file appears complete or not at all (temp + rename).
"""
from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

__all__ = ['jsonable', 'write_json']


def jsonable(value: Any) -> Any:
    """numpy scalars/arrays to Python; non-finite floats to None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: str | os.PathLike, payload: dict) -> None:
    """Write ``payload`` as JSON atomically: a reader never sees a partial file."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    tmp = f'{path}.tmp{os.getpid()}'
    with open(tmp, 'w', encoding='utf-8') as stream:
        json.dump(jsonable(payload), stream, indent=2)
        stream.write('\n')
    os.replace(tmp, path)
