"""The simulator's own hysteresis (Bouc-Wen) and creep parameters, fitted by simulating it.

The recorded voltage drives :class:`~piezo_force_control.physics.CantileverPlant` (free
cantilever, no sensor noise) and ``scipy.optimize.least_squares`` adjusts

- Bouc-Wen ``dynamics.dp`` (m/V), ``hysteresis.alpha``, ``hysteresis.beta`` (1/V),
  ``hysteresis.gamma`` (1/V, ``|gamma| <= beta``): from the slow-sine segment;
- ``delay.time`` (s): an input delay (interpolated, so continuous in the fit), as real rigs
  and measurement chains have;
- creep ``creep.gains`` (m/V) and ``creep.time_constants`` (s), two terms when a step is
  held for 10 s or more, one for 1 to 10 s, none (creep off, its effect folded into the
  Bouc-Wen parameters) without such a hold,

so that the simulated deflection matches the measured one (one free sensor offset per
simulated stretch). Hysteresis and creep are slow (rate-independent, seconds), so the
plant runs at ``fit_rate`` (at least 200 Hz, more for short recordings) on the
block-averaged voltage with a quasi-static D(s); the 20 ms after each voltage jump are
left out. Stretches start up to ``warmup`` s before their segment so that the hysteresis
and creep state carry the recorded history.
Uncertainties (1 sigma) from the Jacobian, inflated for correlated residuals; the Bouc-Wen
parameters are strongly correlated, so read them with ``correlation`` in the details.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from scipy.optimize import least_squares

from ..metrics import nrmse_fit
from ..physics import CantileverPlant
from ..recording import Recording
from ..physics.dynamics import CALIBRATED_DP, PAPER_ALPHA_E, PAPER_ALPHA_O
from .elastic_gain import correlation_inflation
from .result import Estimate
from .segments import Segment

DEFAULT_ALPHA = 0.24378013     # the simulator's calibrated default (config/cantilever.yaml)


@dataclass
class SimulatorFit:
    """Fitted simulator parameters (flat dotted names) and how well they fit."""

    params: dict[str, Any]
    estimates: dict[str, Estimate]
    fit_percent: dict[str, float]
    creep_terms: int
    ok: bool
    reason: str = ''
    details: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {'ok': self.ok, 'reason': self.reason, 'params': self.params,
                'fit_percent': self.fit_percent, 'creep_terms': self.creep_terms,
                'estimates': {k: v.as_dict() for k, v in self.estimates.items()},
                **self.details}


@dataclass
class _Stretch:
    start: int                 # grid index where the simulation starts
    stop: int
    regions: list[tuple[int, int, str]]   # (start, stop, name) cost regions (grid idx)


def _linear_lag(u: np.ndarray, y: np.ndarray, period: float, max_delay: float) -> float:
    """Lag (s, >= 0) maximizing the covariance of y(t) and u(t - lag): a start value for
    the delay (a hysteresis loop alone also gives a small lag)."""
    ok = np.isfinite(u) & np.isfinite(y)
    if np.count_nonzero(ok) < 16:
        return 0.0
    uu = np.where(ok, u - np.mean(u[ok]), 0.0)
    yy = np.where(ok, y - np.mean(y[ok]), 0.0)
    n = uu.size
    L = int(min(max_delay / period, n // 2))
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    xc = np.fft.irfft(np.fft.rfft(yy, nfft) * np.conj(np.fft.rfft(uu, nfft)), nfft)[:L + 1]
    return float(np.argmax(xc) * period)


def _block_mean(x: np.ndarray, start: int, q: int, m: int) -> np.ndarray:
    seg = x[start:start + q * m]
    return np.nanmean(seg.reshape(m, q), axis=1) if q > 1 else seg.copy()


def fit_simulator(rec: Recording, sine: Segment | None, steps: list[Segment],
                  base_params: Mapping[str, Any] | None = None,
                  alpha_o: float | None = None, alpha_e: float | None = None,
                  fit_rate: float = 200.0, warmup: float = 30.0,
                  max_nfev: int = 60) -> SimulatorFit:
    """Fit the Bouc-Wen and creep blocks to the sine and step segments of ``rec``.

    Parameters
    ----------
    base_params : mapping, optional
        Other plant parameters (flat), e.g. the identified ``dynamics.sp``; kept as given.
    alpha_o, alpha_e : float, optional
        The quadrilateral slopes (m/V), for the start values.
    """
    base = dict(base_params or {})
    u_all = rec.voltage
    y_all = rec.deflection
    if sine is None:
        return SimulatorFit({}, {}, {}, 0, False, 'no slow-sine segment: the hysteresis '
                            'parameters need one (the simulator keeps its defaults)')
    # at least fit_rate, more for short recordings (about 20000 fitted samples at most)
    span_s = (max(sine.stop, max((s.stop for s in steps), default=0)) - sine.start) * rec.period
    rate = min(1.0 / rec.period, max(fit_rate, 20000.0 / max(span_s, 1e-9)))
    q = max(1, int(round(1.0 / (rate * rec.period))))
    Tf = q * rec.period
    long_steps = [s for s in steps if s.info.get('step_index') is not None
                  and s.info.get('hold_samples', 0) * rec.period >= 1.0]
    long_steps = sorted(long_steps, key=lambda s: -s.info['hold_samples'])[:2]
    hold_max = max((s.info['hold_samples'] * rec.period for s in long_steps), default=0.0)
    n_creep = 2 if hold_max >= 10.0 else (1 if hold_max >= 1.0 else 0)
    skip = int(math.ceil(0.02 / rec.period))
    regions = [(sine.start, sine.stop, 'sine')]
    for s in long_steps:
        regions.append((s.info['step_index'] + skip, s.stop, 'step'))
    regions.sort()
    w = int(warmup / rec.period)
    stretches: list[_Stretch] = []
    for a, b, name in regions:
        start = max(0, a - w)
        if stretches and start <= stretches[-1].stop:
            stretches[-1].stop = max(stretches[-1].stop, b)
            stretches[-1].regions.append((a, b, name))
        else:
            stretches.append(_Stretch(start, b, [(a, b, name)]))
    # block-averaged data per stretch: voltage of block j, deflection over block j-1
    data = []
    for st in stretches:
        m = (st.stop - st.start) // q
        if m < 10:
            continue
        v = _block_mean(u_all, st.start, q, m)
        v = np.where(np.isfinite(v), v, 0.0)
        yb = _block_mean(y_all, st.start, q, m)
        ymeas = np.full(m, np.nan)
        ymeas[1:] = yb[:-1]
        mask = np.zeros(m, dtype=bool)
        names = np.full(m, '', dtype=object)
        for a, b, name in st.regions:
            j0 = int(math.ceil((a - st.start) / q)) + 1
            j1 = (b - st.start) // q
            mask[j0:j1] = True
            names[j0:j1] = name
        # leave out the blocks right after a voltage jump (D(s) transient)
        jumps = np.flatnonzero(np.abs(np.diff(v)) > 0.05 * (np.ptp(v) or 1.0)) + 1
        for jj in jumps:
            mask[jj:jj + int(math.ceil(0.02 / Tf)) + 1] = False
        mask &= np.isfinite(ymeas)
        data.append((v, ymeas, mask, names))
    if not data or sum(int(d[2].sum()) for d in data) < 20:
        return SimulatorFit({}, {}, {}, 0, False, 'segments too short for the simulator fit')

    amp = max(float(sine.info.get('amplitude_v') or 0.0),
              0.5 * float(np.nanmax(u_all[sine.start:sine.stop])
                          - np.nanmin(u_all[sine.start:sine.stop])), 1e-6)
    us, ys = u_all[sine.start:sine.stop], y_all[sine.start:sine.stop]
    fin = np.isfinite(us) & np.isfinite(ys)
    slope = float(np.polyfit(us[fin], ys[fin], 1)[0]) if np.count_nonzero(fin) > 2 else 0.0
    if not slope > 0:
        return SimulatorFit({}, {}, {}, 0, False, 'the sine loop has a negative or zero gain: '
                            'the simulator needs dp > 0 (re-import with the deflection sign '
                            'flipped)')
    ao = alpha_o if alpha_o and alpha_o > 0 else slope
    ae = alpha_e if alpha_e and alpha_e > 0 else 0.1 * ao
    dp0 = ao * CALIBRATED_DP / PAPER_ALPHA_O
    alpha0 = float(np.clip(DEFAULT_ALPHA * (ae / ao) / (PAPER_ALPHA_E / PAPER_ALPHA_O),
                           0.01, 2.0))
    betaA0 = 1.0
    # creep start values from the drift during the longest hold
    k0, tau0 = [], []
    if n_creep:
        s = long_steps[0]
        i_s = s.info['step_index']
        jump = float(s.info['jump_v']) or 1.0
        early = float(np.nanmean(y_all[i_s + skip:i_s + 2 * skip]))
        late = float(np.nanmean(y_all[max(i_s + skip, s.stop - skip):s.stop]))
        ktot = max(abs((late - early) / jump), 1e-3 * dp0)
        k0 = [ktot / n_creep] * n_creep
        tau0 = [hold_max / 8] if n_creep == 1 else [hold_max / 10, hold_max / 1.5]

    period_sine = float(sine.info.get('period_samples') or (sine.stop - sine.start)) * rec.period
    max_delay = min(0.5, 0.2 * period_sine)
    d_lin = _linear_lag(us, ys, rec.period, max_delay)
    names = ['log_dp', 'alpha', 'log_betaA', 'gamma_ratio', 'delay_s'] + \
        [f'log_k{i}' for i in range(n_creep)] + [f'log_tau{i}' for i in range(n_creep)]
    x0 = [math.log(dp0), alpha0, math.log(betaA0), 0.5, 0.0] + \
        [math.log(k) for k in k0] + [math.log(t) for t in tau0]
    lo = [math.log(dp0 / 5), 0.0, math.log(1e-3), -0.999, 0.0] + \
        [math.log(1e-6 * dp0)] * n_creep + [math.log(2 * Tf)] * n_creep
    hi = [math.log(dp0 * 5), 5.0, math.log(50.0), 0.999, max_delay] + \
        [math.log(10 * dp0)] * n_creep + [math.log(max(20 * hold_max, 10 * Tf))] * n_creep
    x0 = np.clip(x0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    NC = 5      # index of the first creep parameter

    fixed = dict(base)
    for key in list(fixed):
        if key.startswith(('hysteresis.', 'creep.')) or key in ('dynamics.dp',):
            fixed.pop(key)
    # the simulator's amplifier always clips: widen it to the recorded voltages
    u_lo, u_hi = float(np.nanmin(u_all)), float(np.nanmax(u_all))
    limits = {}
    vmin = float(base.get('amplifier.voltage_min', -100.0))
    vmax = float(base.get('amplifier.voltage_max', 100.0))
    if u_lo < vmin:
        limits['amplifier.voltage_min'] = math.floor(u_lo * 1.05)
    if u_hi > vmax:
        limits['amplifier.voltage_max'] = math.ceil(u_hi * 1.05)
    fixed.update(limits)
    fixed.update({'object.preset': 'none', 'sample_rate': 1.0 / Tf,
                  'deflection_sensor.noise_std': 0.0, 'deflection_sensor.resolution': 0.0,
                  'force_sensor.noise_std': 0.0, 'force_sensor.resolution': 0.0,
                  # quasi-static D(s): critically damped, 1/20 of a fit period
                  'dynamics.a': (Tf / 20) ** 2, 'dynamics.b': 2 * Tf / 20})
    scale = float(np.nanstd(ys)) or 1.0

    def to_params(x):
        p = dict(fixed)
        beta = math.exp(x[2]) / amp
        p.update({'dynamics.dp': math.exp(x[0]), 'hysteresis.enabled': True,
                  'hysteresis.alpha': float(x[1]), 'hysteresis.beta': beta,
                  'hysteresis.gamma': float(x[3]) * beta})
        if n_creep:
            p.update({'creep.enabled': True,
                      'creep.gains': [math.exp(v) for v in x[NC:NC + n_creep]],
                      'creep.time_constants': [math.exp(v) for v in x[NC + n_creep:]]})
        else:
            p['creep.enabled'] = False
        return p

    def simulate(x):
        p = to_params(x)
        shift = float(x[4]) / Tf
        outs = []
        for v, ymeas, mask, _ in data:
            plant = CantileverPlant(p)
            if shift > 1e-6:
                j = np.arange(v.size, dtype=float)
                v = np.interp(j - shift, j, v)
            outs.append(plant.simulate(v).deflection_true)
        return outs

    def resid(x):
        parts = []
        for (v, ymeas, mask, _), ysim in zip(data, simulate(x)):
            r = (ysim - ymeas)[mask]
            parts.append((r - r.mean()) / scale)
        return np.concatenate(parts)

    starts = [x0]
    if d_lin > 2 * Tf:
        x1 = x0.copy()
        x1[4] = min(d_lin, max_delay * 0.99)
        starts.append(x1)
    sol = None
    for start in starts:
        cand = least_squares(resid, start, bounds=(lo, hi), x_scale='jac', max_nfev=max_nfev,
                             xtol=1e-10, ftol=1e-10)
        if sol is None or cand.cost < sol.cost:
            sol = cand
    x = sol.x
    r = sol.fun * scale
    dof = max(1, r.size - len(x))
    s2 = float(r @ r) / dof
    inflation, r1 = correlation_inflation(r)
    J = sol.jac * scale
    cov = np.linalg.pinv(J.T @ J) * s2 * inflation
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid='ignore', divide='ignore'):
        corr = cov / np.outer(sd, sd)
    # figures per region kind
    fits: dict[str, list] = {}
    for (v, ymeas, mask, rnames), ysim in zip(data, simulate(x)):
        off = float(np.mean((ymeas - ysim)[mask]))
        for kind in ('sine', 'step'):
            sel = mask & (rnames == kind)
            if np.count_nonzero(sel) > 2:
                fits.setdefault(kind, []).append((ymeas[sel], ysim[sel] + off))
    fit_percent = {k: nrmse_fit(np.concatenate([a for a, _ in v]),
                                np.concatenate([b for _, b in v])) for k, v in fits.items()}
    params = to_params(x)
    out_params = {k: params[k] for k in ('dynamics.dp', 'hysteresis.enabled',
                                         'hysteresis.alpha', 'hysteresis.beta',
                                         'hysteresis.gamma', 'creep.enabled')}
    est: dict[str, Estimate] = {}
    beta = params['hysteresis.beta']
    dp = params['dynamics.dp']
    est['dynamics.dp'] = Estimate('dynamics.dp', dp, dp * sd[0], 'm/V', 'simulator fit')
    est['hysteresis.alpha'] = Estimate('hysteresis.alpha', float(x[1]), float(sd[1]), '1',
                                       'simulator fit')
    est['hysteresis.beta'] = Estimate('hysteresis.beta', beta, beta * sd[2], '1/V',
                                      'simulator fit')
    g_sd = math.hypot(x[3] * beta * sd[2], beta * sd[3])
    est['hysteresis.gamma'] = Estimate('hysteresis.gamma', params['hysteresis.gamma'], g_sd,
                                       '1/V', 'simulator fit')
    if n_creep:
        out_params['creep.gains'] = params['creep.gains']
        out_params['creep.time_constants'] = params['creep.time_constants']
        for i in range(n_creep):
            k, tau = params['creep.gains'][i], params['creep.time_constants'][i]
            est[f'creep.gains[{i}]'] = Estimate(f'creep.gains[{i}]', k, k * sd[NC + i], 'm/V',
                                                'simulator fit')
            est[f'creep.time_constants[{i}]'] = Estimate(
                f'creep.time_constants[{i}]', tau, tau * sd[NC + n_creep + i], 's',
                'simulator fit')
        creep_reason = ''
    else:
        creep_reason = ('no step held >= 1 s: creep not identifiable; creep.enabled false, '
                        'its effect on the loop folded into the Bouc-Wen parameters')
        est['creep'] = Estimate.null('creep', creep_reason)
    out_params.update(limits)
    delay = float(x[4])
    est['delay.time'] = Estimate('delay.time', delay, float(sd[4]), 's',
                                 'simulator fit (input delay)')
    plant_period = 1.0 / float(base.get('sample_rate', 10000.0))
    if delay >= 0.5 * plant_period:
        out_params['delay.enabled'] = True
        out_params['delay.time'] = delay
    else:
        out_params['delay.enabled'] = False
    sine_fit = fit_percent.get('sine', float('nan'))
    ok = bool(np.isfinite(sine_fit) and sine_fit >= 80.0)
    reason = creep_reason
    if not ok:
        reason = (f'poor simulator fit on the sine ({sine_fit:.1f} % NRMSE): best-fit '
                  f'parameters given, the model may lack a block. ' + reason).strip()
    details = {'fit_rate_hz': 1.0 / Tf, 'nfev': int(sol.nfev), 'cost': float(sol.cost),
               'residual_rms_m': math.sqrt(s2), 'residual_lag1_corr': r1,
               'parameters': names, 'correlation': np.nan_to_num(corr).round(3).tolist(),
               'stretches_s': [[st.start * rec.period, st.stop * rec.period]
                               for st in stretches]}
    return SimulatorFit(out_params, est, fit_percent, n_creep, ok, reason, details)
