"""Helpers shared by the subcommands: atomic output files, progress lines."""
from __future__ import annotations

import json
import math
import os
import sys
import time
from typing import Any

import numpy as np


def _jsonable(value: Any) -> Any:
    """numpy scalars/arrays to Python; non-finite floats to None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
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
        json.dump(_jsonable(payload), stream, indent=2)
        stream.write('\n')
    os.replace(tmp, path)


class Progress:
    """Progress lines on stderr (``[name] 40% ...``), at most one every ``interval`` s."""

    def __init__(self, name: str, interval: float = 1.0, stream=None):
        self.name = name
        self.interval = interval
        self.stream = stream or sys.stderr
        self._last = -math.inf

    def __call__(self, fraction: float, message: str = '', force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last >= self.interval or fraction >= 1.0:
            self._last = now
            print(f'[{self.name}] {100 * fraction:5.1f}% {message}'.rstrip(),
                  file=self.stream, flush=True)
