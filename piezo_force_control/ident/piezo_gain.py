"""alpha_o and alpha_e from the (U, delta) loop of a slow sine (Section III-A, Eq. 9-10).

The quadrilateral slopes come from :func:`~piezo_force_control.ident.quadrilateral.
quadrilateral_slopes` (the median over the complete branches). Uncertainty (1 sigma): the
branch-to-branch scatter of each branch's (alpha_M + alpha_m)/2 and (alpha_M - alpha_m)/2,
divided by sqrt(branches), combined with the slopes' regression errors. Identifiable only
with at least two complete branches (one full period after the run-in quarter); a loop
whose slope is negative (an inverted deflection axis) is reported with its sign.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .quadrilateral import QuadrilateralFit, quadrilateral_slopes
from .result import DEFAULT_MAX_RELATIVE_UNCERTAINTY, Estimate


@dataclass
class PiezoGainResult:
    """alpha_o, alpha_e (m/V) and the quadrilateral behind them."""

    alpha_o: Estimate
    alpha_e: Estimate
    fit: QuadrilateralFit | None = None
    details: dict = field(default_factory=dict)


def estimate_piezo_gain(voltage, deflection, min_branches: int = 2,
                        max_relative_uncertainty: float = DEFAULT_MAX_RELATIVE_UNCERTAINTY,
                        where: str = 'slow sine') -> PiezoGainResult:
    """Quadrilateral slopes of a slow-sine segment.

    Parameters
    ----------
    voltage, deflection : array_like
        The segment's voltage (V) and deflection (m); NaN pairs are dropped (counted).
    min_branches : int
        Complete monotonic branches needed (2 = one full period).
    """
    u = np.asarray(voltage, dtype=float)
    y = np.asarray(deflection, dtype=float)
    ok = np.isfinite(u) & np.isfinite(y)
    dropped = int(u.size - np.count_nonzero(ok))
    u, y = u[ok], y[ok]
    details = {'samples': int(u.size), 'nan_dropped': dropped}

    def null(reason):
        return PiezoGainResult(Estimate.null('alpha_o', reason, 'm/V', **details),
                               Estimate.null('alpha_e', reason, 'm/V', **details),
                               None, details)

    if u.size < 20 or np.ptp(u) <= 0:
        return null(f'{where}: too short or the voltage does not move ({u.size} samples)')
    # an inverted deflection axis: work on -delta, report the sign
    slope = np.polyfit(u - u.mean(), y - y.mean(), 1)[0]
    sign = -1.0 if slope < 0 else 1.0
    try:
        fit = quadrilateral_slopes(u, sign * y, min_span_fraction=0.8)
    except InputError as exc:
        return null(f'{where}: {exc}')
    nb = len(fit.branches)
    details.update({'branches': nb, 'amplitude_v': float(np.ptp(u) / 2),
                    'alpha_m_m_per_v': sign * fit.alpha_m, 'alpha_M_m_per_v': sign * fit.alpha_M})
    if nb < min_branches:
        return null(f'{where}: {nb} complete branch(es) of the voltage, needs {min_branches} '
                    f'(one full period after the run-in quarter)')
    per_o = np.array([(b['slope_first'] + b['slope_second']) / 2 for b in fit.branches])
    per_e = np.array([abs(b['slope_second'] - b['slope_first']) / 2 for b in fit.branches])
    se = np.array([np.hypot(b['se_first'], b['se_second']) / 2 for b in fit.branches])
    scatter_o = float(np.std(per_o, ddof=1)) if nb > 1 else 0.0
    scatter_e = float(np.std(per_e, ddof=1)) if nb > 1 else 0.0
    unc_o = float(np.sqrt((scatter_o ** 2 + np.mean(se ** 2)) / nb))
    unc_e = float(np.sqrt((scatter_e ** 2 + np.mean(se ** 2)) / nb))
    height = float(np.ptp(y))
    rms = float(np.sqrt(np.mean([b['rms_residual'] ** 2 for b in fit.branches])))
    details.update({'loop_height_m': height, 'quadrilateral_rms_residual_m': rms,
                    'branch_alpha_o_m_per_v': (sign * per_o).tolist(),
                    'branch_alpha_e_m_per_v': per_e.tolist()})
    note = 'quadrilateral slopes (Eq. 10) of %d branches' % nb
    if sign < 0:
        note += '; negative gain: the deflection falls as the voltage rises'
    alpha_o = Estimate('alpha_o', sign * fit.alpha_o, unc_o, 'm/V', note, dict(details))
    alpha_e = Estimate('alpha_e', fit.alpha_e, unc_e, 'm/V', note, dict(details))
    if fit.alpha_e <= 0:
        alpha_e = Estimate.null('alpha_e', f'{where}: no hysteresis width found '
                                f'(alpha_M <= alpha_m)', 'm/V', **details)
    return PiezoGainResult(alpha_o.gated(max_relative_uncertainty),
                           alpha_e.gated(max_relative_uncertainty), fit, details)
