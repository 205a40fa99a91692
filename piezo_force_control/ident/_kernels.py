"""Sequential scans over long signals, compiled with numba (linear in the length)."""
from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def turning_points(u, threshold):
    """Indices of the reversals of ``u``: an extreme counts once the signal has moved back
    from it by more than ``threshold`` (a zigzag filter, so noise below the threshold makes
    no reversal). With ``threshold`` 0 every change of direction counts. The first index of
    each extreme (plateaus) is returned."""
    n = u.shape[0]
    out = np.empty(n, dtype=np.int64)
    m = 0
    direction = 0
    hi = u[0] if n else 0.0
    lo = hi
    i_hi = 0
    i_lo = 0
    for k in range(1, n):
        x = u[k]
        if direction == 0:
            if x > hi:
                hi = x
                i_hi = k
            if x < lo:
                lo = x
                i_lo = k
            if hi - lo > threshold:
                if i_hi > i_lo:
                    direction = 1
                else:
                    direction = -1
        elif direction == 1:
            if x > hi:
                hi = x
                i_hi = k
            elif hi - x > threshold:
                out[m] = i_hi
                m += 1
                direction = -1
                lo = x
                i_lo = k
        else:
            if x < lo:
                lo = x
                i_lo = k
            elif x - lo > threshold:
                out[m] = i_lo
                m += 1
                direction = 1
                hi = x
                i_hi = k
    return out[:m]


@numba.njit(cache=True)
def run_lengths_within(u, start, tol, forward):
    """Number of samples from ``start`` (forward or backward) that stay within ``tol`` of
    ``u[start]``."""
    n = u.shape[0]
    ref = u[start]
    count = 0
    if forward:
        k = start
        while k < n and abs(u[k] - ref) <= tol:
            count += 1
            k += 1
    else:
        k = start
        while k >= 0 and abs(u[k] - ref) <= tol:
            count += 1
            k -= 1
    return count


@numba.njit(cache=True)
def held_runs(u, tol, min_run):
    """(start, stop) rows of the runs where ``u`` stays within ``tol`` of the run's first
    value for at least ``min_run`` samples (a held, constant voltage)."""
    n = u.shape[0]
    out = np.empty((n // max(min_run, 1) + 1, 2), dtype=np.int64)
    m = 0
    start = 0
    while start < n:
        ref = u[start]
        k = start + 1
        while k < n and abs(u[k] - ref) <= tol:
            k += 1
        if k - start >= min_run:
            out[m, 0] = start
            out[m, 1] = k
            m += 1
        start = k
    return out[:m]
