"""Run small dense linear algebra on one BLAS thread.

The identification does thousands of tiny matrix operations (expm of 2x2 to 8x8, 3-column
least squares). With OpenBLAS threading on a loaded machine each of those can take
milliseconds instead of microseconds (measured here: scipy ``expm`` of a 5x5, 13.8 ms with
the default threads, 0.013 ms with one). :func:`single_blas_thread` sets every loaded
OpenBLAS (numpy's and scipy's copies) to one thread for a block and restores it after.
Linux only (it reads /proc/self/maps); elsewhere it does nothing.
"""
from __future__ import annotations

import contextlib
import ctypes

_SETTERS = ('scipy_openblas_set_num_threads64_', 'scipy_openblas_set_num_threads',
            'openblas_set_num_threads64_', 'openblas_set_num_threads')
_GETTERS = ('scipy_openblas_get_num_threads64_', 'scipy_openblas_get_num_threads',
            'openblas_get_num_threads64_', 'openblas_get_num_threads')


def _libraries():
    try:
        with open('/proc/self/maps', encoding='utf-8') as maps:
            paths = sorted({line.split()[-1] for line in maps
                            if 'openblas' in line and line.rstrip().endswith('.so')
                            or ('openblas' in line and '.so' in line.split()[-1])})
    except OSError:
        return []
    out = []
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
            out.append((setter, getter))
    return out


@contextlib.contextmanager
def single_blas_thread():
    """Context manager: OpenBLAS on one thread inside the block."""
    libs = _libraries()
    previous = []
    for setter, getter in libs:
        try:
            previous.append((setter, int(getter())))
            setter(1)
        except Exception:      # pragma: no cover - exotic builds
            pass
    try:
        yield
    finally:
        for setter, n in previous:
            try:
                setter(n)
            except Exception:  # pragma: no cover
                pass
