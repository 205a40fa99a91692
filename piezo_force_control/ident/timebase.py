"""Put the recorded signals on one uniform time grid (what every estimator works on).

Rules (documented in ``piezo-force identify --help``):

1. Each signal arrives as (sample times s, values). NaN or infinite samples are dropped and
   counted; unsorted times are sorted; repeated times keep the last value.
2. Time base: stamped topics (``WrenchStamped``) use ``header.stamp``; ``Float64`` topics only
   have the log time. When the log times are not on the stamp timeline (``ros2 bag record``:
   wall-clock receive times, possibly at another rate than sim time), the Float64 log times
   are mapped onto it through the relation log time -> stamp of a stamped topic or of
   ``/clock`` (linear when it is, else piecewise linear over medians of ~100 samples).
3. Grid period: the median sample interval of the reference signal (deflection, else
   voltage), refined by a least-squares fit of time against sample index.
4. Fixed-rate streams with jitter (every sample within +-0.35 periods of a grid point after
   removing the stream's median sub-sample offset) are *snapped*: each sample goes to its
   grid point. Otherwise (uneven sampling) they are *resampled*. Piecewise-constant inputs
   (voltage, tip load) are held (zero-order hold, the latest value at or before the grid
   time); measurements (deflection, force) are interpolated linearly across holes of at
   most ``max_gap`` grid points and NaN beyond (the estimators skip NaN samples).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ._kernels import snap_max_fraction, snap_place

#: signals that are commands held between samples (zero-order hold when resampled)
HELD = ('voltage', 'tip_load')
#: measured signals (linear interpolation across short holes)
MEASURED = ('deflection', 'force')


@dataclass
class UniformRecording:
    """Signals on one uniform grid ``t0 + period * k``.

    Attributes
    ----------
    t0 : float
        Time of the first grid point, s.
    period : float
        Grid period, s.
    signals : dict of str to ndarray
        ``voltage`` (V), ``deflection`` (m), and when recorded ``force`` (N), ``tip_load`` (N).
    source : str
        Where the data came from (file), for messages.
    notes : list of str
        What was done to the data (NaN dropped, timing mode, mapped time base ...).
    timing : str
        ``uniform``, ``snapped`` (jittered fixed rate) or ``resampled`` (uneven).
    """

    t0: float
    period: float
    signals: dict[str, np.ndarray]
    source: str = ''
    notes: list[str] = field(default_factory=list)
    timing: str = 'uniform'
    nan_dropped: dict[str, int] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(next(iter(self.signals.values())).size) if self.signals else 0

    @property
    def sample_rate(self) -> float:
        return 1.0 / self.period

    @property
    def duration(self) -> float:
        return self.n * self.period

    def time(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Grid times (s) of samples ``start:stop``."""
        stop = self.n if stop is None else stop
        return self.t0 + self.period * np.arange(start, stop)

    def index(self, t: float) -> int:
        """Grid index at or after time ``t`` (s), clipped to the recording."""
        return int(np.clip(np.ceil((t - self.t0) / self.period - 1e-9), 0, self.n))

    def get(self, name: str) -> np.ndarray | None:
        return self.signals.get(name)

    @classmethod
    def from_arrays(cls, period: float, t0: float = 0.0, source: str = '',
                    **signals) -> 'UniformRecording':
        """Already uniform arrays (simulation output, tests)."""
        arrays = {k: np.asarray(v, dtype=float) for k, v in signals.items() if v is not None}
        sizes = {v.size for v in arrays.values()}
        if len(sizes) > 1:
            raise InputError(f'{source or "signals"}: arrays of different lengths {sorted(sizes)}')
        return cls(float(t0), float(period), arrays, source)


def _clean(name: str, t, v, source: str) -> tuple[np.ndarray, np.ndarray, int]:
    t = np.asarray(t, dtype=float).ravel()
    v = np.asarray(v, dtype=float).ravel()
    if t.size != v.size:
        raise InputError(f'{source}: {name}: {t.size} times for {v.size} values')
    ok = np.isfinite(v) & np.isfinite(t)
    dropped = int(t.size - np.count_nonzero(ok))
    if dropped:
        t, v = t[ok], v[ok]
    if t.size > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind='stable')
        t, v = t[order], v[order]
    if t.size > 1:
        last = np.ones(t.size, dtype=bool)
        last[:-1] = np.diff(t) > 0
        if not last.all():
            t, v = t[last], v[last]
    return t, v, dropped


def _fit_period(t: np.ndarray, period: float) -> tuple[float, float, np.ndarray]:
    """Least-squares grid (t0, T) for times ``t`` near multiples of ``period``; returns
    (t0, T, residual in periods). The fit grows over windows of 64, 128, 256, ... samples so the
    sample index stays exact even when ``period`` (a median of jittered intervals) is off
    by a fraction of a percent."""
    T = float(period)
    t0 = float(t[0])
    size = 64
    while True:
        w = t[:min(size, t.size)]
        if w.size > 65536:
            w = w[::w.size // 65536]
        k = np.rint((w - t0) / T)
        km, tm = k.mean(), w.mean()
        dk = k - km
        denom = float(np.dot(dk, dk))
        if denom > 0:
            T = float(np.dot(dk, w - tm) / denom)
            t0 = float(tm - T * km)
        if size >= t.size:
            break
        size *= 2
    k = np.rint((t - t0) / T)
    resid = (t - t0) / T - k
    return t0, T, resid


def time_map(log_s: np.ndarray, stamp_s: np.ndarray, period: float):
    """A function mapping log times (s) onto the stamp timeline: linear when the relation
    is linear to a quarter period, else piecewise linear over medians of ~100 samples."""
    log_s = np.asarray(log_s, dtype=float)
    stamp_s = np.asarray(stamp_s, dtype=float)
    order = np.argsort(log_s, kind='stable')
    log_s, stamp_s = log_s[order], stamp_s[order]
    x = log_s - log_s[0]
    A = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(A, stamp_s - stamp_s[0], rcond=None)
    resid = stamp_s - stamp_s[0] - A @ coef
    if np.median(np.abs(resid - np.median(resid))) < 0.25 * period:
        c0, c1 = float(coef[0] + np.median(resid)), float(coef[1])
        base_log, base_stamp = float(log_s[0]), float(stamp_s[0])
        return (lambda q: base_stamp + c0 + c1 * (np.asarray(q, dtype=float) - base_log)), \
            'linear'
    m = max(1, log_s.size // 100)
    nb = log_s.size // m
    lb = np.median(log_s[:nb * m].reshape(nb, m), axis=1)
    sb = np.median(stamp_s[:nb * m].reshape(nb, m), axis=1)
    sb = np.maximum.accumulate(sb)
    return (lambda q: np.interp(q, lb, sb)), 'piecewise'


def _place(name: str, t: np.ndarray, v: np.ndarray, t0: float, T: float, n: int,
           max_gap: int) -> tuple[np.ndarray, str]:
    """Values of one signal on the grid ``t0 + T k``, k < n, and how they were placed."""
    out = np.full(n, np.nan)
    if t.size == 0:
        return out, 'empty'
    held = name in HELD
    head = t[:200_001]
    own = float(np.median(np.diff(head))) if head.size > 1 else T
    stride = max(1, t.size // 100_000)
    r_sub = (t[::stride] - t0) / T
    shift = float(np.median(r_sub - np.rint(r_sub)))
    frac = snap_max_fraction(t, t0, T, shift)
    if own < 1.5 * T and frac < 0.35:
        return snap_place(t, v, t0, T, shift, n, held, max_gap), 'snapped'
    grid_t = t0 + T * np.arange(n)
    if held:
        i = np.searchsorted(t, grid_t, side='right') - 1
        return np.where(i >= 0, v[np.maximum(i, 0)], np.nan), 'held'
    out = np.interp(grid_t, t, v, left=np.nan, right=np.nan)
    if t.size > 1:
        j = np.clip(np.searchsorted(t, grid_t), 1, t.size - 1)
        out[(t[j] - t[j - 1]) > (max_gap + 1) * max(own, T)] = np.nan
    return out, 'interpolated'


def to_uniform(channels: dict[str, tuple[np.ndarray, np.ndarray]], source: str = '',
               period: float | None = None, max_gap: int = 5,
               notes: list[str] | None = None) -> UniformRecording:
    """Signals on their own times -> one :class:`UniformRecording` (rules in the module doc).

    Parameters
    ----------
    channels : dict
        ``name -> (times s, values)``; needs ``voltage`` and ``deflection``.
    period : float, optional
        Grid period (s); default from the deflection's (else voltage's) sample times.
    max_gap : int
        Longest hole (grid points) a measurement is interpolated across.
    """
    notes = list(notes or [])
    cleaned: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    dropped: dict[str, int] = {}
    for name, (t, v) in channels.items():
        t, v, nd = _clean(name, t, v, source)
        if nd:
            dropped[name] = nd
            notes.append(f'{name}: {nd} NaN/inf samples dropped')
        cleaned[name] = (t, v)
    for name in ('voltage', 'deflection'):
        if name not in cleaned:
            raise InputError(f'{source}: no {name} signal')
        if cleaned[name][0].size < 4:
            raise InputError(f'{source}: {name}: only {cleaned[name][0].size} finite samples')
    ref_t = cleaned['deflection'][0]
    dt = np.diff(ref_t)
    nominal = float(np.median(dt)) if period is None else float(period)
    if not nominal > 0:
        raise InputError(f'{source}: deflection: sample times do not increase')
    t0, T, resid = _fit_period(ref_t, nominal)
    if period is not None:
        T = float(period)
        resid = (ref_t - t0) / T - np.rint((ref_t - t0) / T)
    spread = float(np.max(np.abs(resid - np.median(resid)))) if resid.size else 0.0
    snap = spread < 0.35
    uniform = spread < 1e-3
    if not snap:
        # uneven: resample at the median interval from the first sample
        T = nominal
        t0 = float(ref_t[0])
        timing = 'resampled'
        notes.append(f'uneven sampling (sample times off a fixed grid by up to {spread:.2f} '
                     f'periods): resampled onto {1 / T:.6g} Hz')
    else:
        timing = 'uniform' if uniform else 'snapped'
        if not uniform:
            notes.append(f'jittered fixed-rate sampling (up to {spread:.2f} periods off the '
                         f'{1 / T:.6g} Hz grid): samples snapped to the grid')
    start = max(cleaned['voltage'][0][0], ref_t[0])
    end = min(cleaned['voltage'][0][-1], ref_t[-1])
    k0 = int(np.ceil((start - t0) / T - 0.5))
    k1 = int(np.floor((end - t0) / T + 0.5))
    if k1 - k0 + 1 < 4:
        raise InputError(f'{source}: voltage and deflection do not overlap in time')
    g0 = t0 + k0 * T
    n = k1 - k0 + 1
    signals = {}
    for name, (t, v) in cleaned.items():
        signals[name], how = _place(name, t, v, g0, T, n, max_gap)
        if how != 'snapped' and timing != 'resampled':
            notes.append(f'{name}: not on the grid of the deflection: {how}')
    rec = UniformRecording(g0, T, signals, source, notes, timing, dropped)
    return rec
