"""Run small dense linear algebra on one BLAS thread.

Identification and diagnosis do thousands of tiny matrix operations (the plant's matrix
exponentials of 2x2 to 8x8, 3-column least squares, dot products over one recording). On
a loaded 2-core machine OpenBLAS's thread pool makes each of them 10-1000x slower than one
thread does (measured here: scipy ``expm`` of a 5x5, 13.8 ms with the default threads,
0.013 ms with one; a 91k-sample dot 0.29 ms vs 0.02 ms). The parallelism that pays is
over whole fits, in processes. :func:`single_blas_thread` sets every loaded OpenBLAS
(numpy's and scipy's copies) to one thread for a block and restores it after. Linux only
(it reads /proc/self/maps); elsewhere it does nothing.
"""
from __future__ import annotations

import contextlib
import ctypes

__all__ = ['single_blas_thread']

_SETTERS = ('scipy_openblas_set_num_threads64_', 'scipy_openblas_set_num_threads',
            'openblas_set_num_threads64_', 'openblas_set_num_threads')
_GETTERS = ('scipy_openblas_get_num_threads64_', 'scipy_openblas_get_num_threads',
            'openblas_get_num_threads64_', 'openblas_get_num_threads')


def _libraries() -> list[tuple]:
    """(setter, getter) of every OpenBLAS mapped into this process."""
    try:
        with open('/proc/self/maps', encoding='utf-8', errors='replace') as maps:
            paths = sorted({line.split()[-1] for line in maps if 'openblas' in line.lower()
                            and line.split()[-1].startswith('/')})
    except OSError:
        return []
    found = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, n) for n in _SETTERS if hasattr(lib, n)), None)
        getter = next((getattr(lib, n) for n in _GETTERS if hasattr(lib, n)), None)
        if setter is not None and getter is not None:
            setter.argtypes = [ctypes.c_int]
            getter.restype = ctypes.c_int
            found.append((setter, getter))
    return found


@contextlib.contextmanager
def single_blas_thread():
    """Context manager: every loaded OpenBLAS on one thread inside the block."""
    previous = []
    for setter, getter in _libraries():
        try:
            previous.append((setter, int(getter())))
            setter(1)
        except Exception:      # pragma: no cover - a foreign BLAS build
            pass
    try:
        yield
    finally:
        for setter, n in previous:
            try:
                setter(n)
            except Exception:  # pragma: no cover
                pass
