"""Keep OpenBLAS single-threaded while diagnosing.

The diagnosis runs thousands of small linear-algebra calls (the plant's matrix
exponentials, dot products over one recording); on a loaded 2-core machine OpenBLAS's
thread pool makes each of them 10-15x slower than one thread does (measured: an 8x8
``expm`` 0.12 ms vs 0.013 ms, a 91k-sample dot 0.29 ms vs 0.02 ms). The parallelism
that pays here is over candidate fits, in processes.
"""
from __future__ import annotations

import contextlib
import ctypes

_SETTERS = ('scipy_openblas_set_num_threads64_', 'scipy_openblas_set_num_threads',
            'openblas_set_num_threads64_', 'openblas_set_num_threads')
_GETTERS = ('scipy_openblas_get_num_threads64_', 'scipy_openblas_get_num_threads',
            'openblas_get_num_threads64_', 'openblas_get_num_threads')


def _libraries() -> list[tuple]:
    found = []
    try:
        with open('/proc/self/maps', encoding='utf-8', errors='replace') as maps:
            paths = {line.split()[-1] for line in maps if 'openblas' in line.lower()
                     and line.split()[-1].startswith('/')}
    except OSError:
        return found
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, n) for n in _SETTERS if hasattr(lib, n)), None)
        getter = next((getattr(lib, n) for n in _GETTERS if hasattr(lib, n)), None)
        if setter is not None and getter is not None:
            found.append((setter, getter))
    return found


@contextlib.contextmanager
def single_threaded_blas():
    """Run the block with every loaded OpenBLAS limited to one thread (restored after)."""
    libs = _libraries()
    before = []
    for setter, getter in libs:
        try:
            before.append(int(getter()))
            setter(1)
        except Exception:          # pragma: no cover - a foreign BLAS build
            before.append(None)
    try:
        yield
    finally:
        for (setter, _), n in zip(libs, before):
            if n:
                setter(n)
