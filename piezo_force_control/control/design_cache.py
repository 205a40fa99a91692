"""Finished designs kept on disk between runs, keyed by their parameters and the design code.

A controller node starting with the parameters of an earlier run loads its
:class:`~piezo_force_control.control.designer.DesignResult` (plain numpy matrices) instead
of designing again: no python-control import (~2 s of a cold start, measured in
``bench/bench_graph.py``'s start-up rows) and no synthesis. The key holds every
parameter's ``repr`` and a digest of every module of this package
(``piezo_force_control/control/*.py``): a changed parameter or a changed line of design
code is a miss, never a stale design. Only designs that succeeded are kept.

Folder: ``$PIEZO_FORCE_CACHE``, else ``$XDG_CACHE_HOME/piezo_force_control``, else
``~/.cache/piezo_force_control``. A cache that cannot be read or written is only a miss.

No rclpy here.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
from typing import Any, Mapping

__all__ = ['CACHE_ENV', 'cache_folder', 'cache_path', 'load', 'store', 'cached_design']

#: environment variable naming the cache folder
CACHE_ENV = 'PIEZO_FORCE_CACHE'
#: bumped when the layout of what is stored changes
_CACHE_VERSION = 2


def cache_folder(cache_dir: str | None = None) -> str:
    """The cache folder (``cache_dir``, else the environment's, see the module docstring)."""
    return cache_dir or os.environ.get(CACHE_ENV) or os.path.join(
        os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache'),
        'piezo_force_control')


@functools.lru_cache(maxsize=1)
def _code_digest() -> str:
    """sha256 of the design code (every ``.py`` file of this package), once per process."""
    here = os.path.dirname(os.path.abspath(__file__))
    code = hashlib.sha256()
    for name in sorted(os.listdir(here)):
        if name.endswith('.py'):
            with open(os.path.join(here, name), 'rb') as stream:
                code.update(stream.read())
    return code.hexdigest()


def cache_path(kind: str, params: Mapping[str, Any], extra: Any = None,
               cache_dir: str | None = None) -> str:
    """The file of a ``kind`` of entry (``design``, ``object_bank``) for ``params`` (and
    any ``extra`` JSON-able key, e.g. a stiffness grid)."""
    key = json.dumps([_CACHE_VERSION, _code_digest(), kind,
                      sorted((k, repr(v)) for k, v in params.items()), extra])
    digest = hashlib.sha256(key.encode()).hexdigest()[:24]
    return os.path.join(cache_folder(cache_dir), f'{kind}_{digest}.pickle')


def load(path: str):
    """The cached object, or None (none, unreadable or of another version)."""
    try:
        with open(path, 'rb') as stream:
            return pickle.load(stream)
    except Exception:  # noqa: BLE001 - a bad cache is only a miss
        return None


def store(path: str, value: Any) -> None:
    """Write ``value`` atomically (a temporary file renamed); an error is only a miss."""
    tmp = f'{path}.tmp{os.getpid()}'
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(tmp, 'wb') as stream:
            pickle.dump(value, stream, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except OSError:
        try:
            os.unlink(tmp)
        except OSError:
            pass


def cached_design(params: Mapping[str, Any], where: str = '',
                  cache_dir: str | None = None):
    """:func:`~piezo_force_control.control.designer.design_in_process` for ``params``,
    from the cache when an earlier run designed the same (InputError / SynthesisError as
    it raises them; a failed design is not kept). Returns a
    :class:`~piezo_force_control.control.designer.DesignResult` with ``from_cache`` set."""
    from .designer import design_in_process
    path = cache_path('design', params, cache_dir=cache_dir)
    result = load(path)
    if result is not None and hasattr(result, 'A'):
        result.from_cache = True
        return result
    result = design_in_process(params, where)
    store(path, result)
    return result
