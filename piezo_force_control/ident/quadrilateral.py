"""The paper's quadrilateral approximation of a hysteresis loop (Eq. 8-10, Fig. 8-b).

Each monotonic branch of the (U, delta) loop is approximated by two straight lines joined
at a breakpoint: one of the minimal slope alpha_m (just after the reversal) and one of the
maximal slope alpha_M, the two branches together forming the quadrilateral. Then
alpha_o = (alpha_M + alpha_m) / 2 is the nominal gain and alpha_e = (alpha_M - alpha_m) / 2
its uncertainty radius (Eq. 10).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ._kernels import turning_points


@dataclass
class QuadrilateralFit:
    """Slopes (m/V) of the quadrilateral approximation and the per-branch fits."""

    alpha_m: float
    alpha_M: float
    branches: list[dict] = field(default_factory=list)

    @property
    def alpha_o(self) -> float:
        return 0.5 * (self.alpha_M + self.alpha_m)

    @property
    def alpha_e(self) -> float:
        return 0.5 * (self.alpha_M - self.alpha_m)


def split_branches(u: np.ndarray, min_span_fraction: float = 0.5,
                   reversal_threshold: float | None = None) -> list[slice]:
    """Monotonic branches of ``u`` between turning points, spanning at least
    ``min_span_fraction`` of the whole range (so partial first/last branches drop out).

    A turning point is an extreme from which the voltage moves back by more than
    ``reversal_threshold`` (V; default 2 % of the range), so measurement noise on the
    voltage makes no spurious reversal. Each slice includes both of its turning points.
    """
    u = np.asarray(u, dtype=float)
    if u.size < 3:
        return []
    du = np.diff(u)
    moving = np.flatnonzero(du != 0.0)
    if moving.size < 2:
        return []
    span = float(np.ptp(u))
    threshold = 0.02 * span if reversal_threshold is None else float(reversal_threshold)
    inner = turning_points(u, threshold)
    turns = np.concatenate(([moving[0]], inner, [moving[-1] + 1]))
    out = []
    for start, stop in zip(turns[:-1], turns[1:]):
        if stop - start >= 8 and np.ptp(u[start:stop + 1]) >= min_span_fraction * span:
            out.append(slice(int(start), int(stop) + 1))
    return out


def _two_segment_fit(v: np.ndarray, y: np.ndarray, grid: int = 60):
    """Continuous two-segment line y = c + s1 v + (s2 - s1) max(0, v - vb), least squares."""
    span = v.max()
    best = None
    for vb in np.linspace(0.08 * span, 0.92 * span, grid):
        basis = np.column_stack([np.ones_like(v), v, np.maximum(0.0, v - vb)])
        coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
        sse = float(np.sum((basis @ coef - y) ** 2))
        if best is None or sse < best[0]:
            best = (sse, vb, coef)
    sse, vb, coef = best
    return float(coef[1]), float(coef[1] + coef[2]), float(vb), sse


def _slope_errors(v: np.ndarray, y: np.ndarray, vb: float) -> tuple[float, float]:
    """Standard errors of the two slopes of the two-segment line at breakpoint ``vb``."""
    basis = np.column_stack([np.ones_like(v), v, np.maximum(0.0, v - vb)])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    dof = max(1, v.size - 3)
    sigma2 = float(np.sum((basis @ coef - y) ** 2)) / dof
    try:
        cov = sigma2 * np.linalg.inv(basis.T @ basis)
    except np.linalg.LinAlgError:
        return float('inf'), float('inf')
    se1 = float(np.sqrt(max(cov[1, 1], 0.0)))
    se2 = float(np.sqrt(max(cov[1, 1] + cov[2, 2] + 2 * cov[1, 2], 0.0)))
    return se1, se2


def quadrilateral_slopes(u, delta, max_points_per_branch: int = 4000, *,
                         min_span_fraction: float = 0.5,
                         reversal_threshold: float | None = None) -> QuadrilateralFit:
    """Quadrilateral slopes alpha_m, alpha_M (m/V) of a (U, delta) hysteresis loop.

    Parameters
    ----------
    u : array_like
        Voltage, V: a slow periodic excitation (the paper uses a 0.1 Hz sine).
    delta : array_like
        Deflection, m, same length.
    max_points_per_branch : int
        Each branch is thinned to at most this many evenly spaced points.
    min_span_fraction, reversal_threshold
        Passed to :func:`split_branches`.

    Raises
    ------
    InputError
        No complete branch (the signal does not reverse over most of its range).
    """
    u = np.asarray(u, dtype=float)
    delta = np.asarray(delta, dtype=float)
    ok = np.isfinite(u) & np.isfinite(delta)
    u, delta = u[ok], delta[ok]
    branches = split_branches(u, min_span_fraction, reversal_threshold)
    if not branches:
        raise InputError('hysteresis loop: no complete monotonic branch of the voltage '
                         '(needs a slow periodic excitation over its whole range)')
    fits = []
    for sl in branches:
        ub, yb = u[sl], delta[sl]
        direction = 1.0 if ub[-1] > ub[0] else -1.0
        v = direction * (ub - ub[0])
        y = direction * (yb - yb[0])
        if v.size > max_points_per_branch:
            idx = np.linspace(0, v.size - 1, max_points_per_branch).astype(int)
            v, y = v[idx], y[idx]
        s1, s2, vb, sse = _two_segment_fit(v, y)
        se1, se2 = _slope_errors(v, y, vb)
        fits.append({'start': sl.start, 'stop': sl.stop, 'direction': direction,
                     'slope_first': s1, 'slope_second': s2,
                     'se_first': se1, 'se_second': se2, 'points': int(v.size),
                     'break_voltage': float(ub[0] + direction * vb),
                     'rms_residual': float(np.sqrt(sse / v.size))})
    shallow = np.median([min(f['slope_first'], f['slope_second']) for f in fits])
    steep = np.median([max(f['slope_first'], f['slope_second']) for f in fits])
    return QuadrilateralFit(alpha_m=float(shallow), alpha_M=float(steep), branches=fits)
