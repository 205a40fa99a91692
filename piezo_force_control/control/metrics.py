"""Step-response figures: 5 % settling time, overshoot, static error (fractions).

Conventions (used by every test, the CLI and the robustness sweep):

- ``static_error`` = |r - y_inf| / r, with y_inf the steady state (the exact DC gain of
  the closed loop when known, else the mean of the last 5 % of the record);
- ``overshoot``    = max(0, max(y) - y_inf) / y_inf;
- ``settling_time_s`` = first time after which |y - y_inf| stays within 5 % of y_inf
  (sampled signals: the sample instant at which the response entered the band).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ['step_figures', 'closed_loop_step']


def step_figures(t: np.ndarray, y: np.ndarray, reference: float = 1.0,
                 final: float | None = None, band: float = 0.05) -> dict[str, Any]:
    """Figures of one step response ``y(t)`` towards ``reference``.

    Returns
    -------
    dict
        ``settling_time_s``, ``overshoot``, ``static_error`` (fractions), ``final``,
        ``peak`` and ``settled`` (False if the record ends outside the band).
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    if y.size == 0 or not np.all(np.isfinite(y)):
        return {'settling_time_s': math.inf, 'overshoot': math.inf,
                'static_error': math.inf, 'final': math.nan, 'peak': math.nan,
                'settled': False}
    if final is None:
        tail = max(1, y.size // 20)
        final = float(np.mean(y[-tail:]))
    scale = abs(final) if final != 0 else abs(reference)
    outside = np.nonzero(np.abs(y - final) > band * scale)[0]
    if outside.size == 0:
        settling = float(t[0])
    elif outside[-1] + 1 < t.size:
        settling = float(t[outside[-1] + 1])
    else:
        settling = math.inf
    peak = float(np.max(y)) if final >= 0 else float(np.min(y))
    overshoot = max(0.0, (peak - final) / final) if final > 0 else 0.0
    return {'settling_time_s': settling - float(t[0]), 'overshoot': overshoot,
            'static_error': abs(reference - final) / abs(reference),
            'final': final, 'peak': peak, 'settled': bool(math.isfinite(settling))}


def closed_loop_step(T: 'ct.LTI', duration: float = 0.2, points: int = 4001
                     ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Unit-step response of the closed loop ``T`` (continuous or discrete) and its
    figures, with y_inf the exact DC gain. Unstable loops give infinite figures."""
    import control as ct           # (python-control: 1.5 s of imports, here only)
    poles = T.poles()
    stable = bool(np.all(np.abs(poles) < 1.0)) if T.isdtime(strict=True) \
        else bool(np.all(poles.real < 0))
    if not stable:
        figures = step_figures(np.array([0.0]), np.array([math.nan]))
        figures['stable'] = False
        return np.array([]), np.array([]), figures
    if T.isdtime(strict=True):
        n = int(round(duration / T.dt)) + 1
        t = np.arange(n) * T.dt
    else:
        t = np.linspace(0.0, duration, points)
    response = ct.step_response(T, T=t)
    y = np.asarray(response.outputs, float).reshape(-1)
    final = float(np.real(ct.dcgain(T)))
    figures = step_figures(t, y, 1.0, final)
    figures['stable'] = True
    return t, y, figures
