"""One recording on one uniform time grid: what ``identify``, ``import``, ``diagnose``, the
identifier node and the benchmarks all read.

A :class:`Recording` holds the voltage applied to the force cantilever and what was measured,
sampled on the grid ``t_k = k T`` with the plant's convention (the output sample at t_k is
taken just before the voltage u_k is applied). :func:`load_recording` builds one from a bag
(rosbag2 directory or bare ``.mcap``) with the contract's topics
(:mod:`piezo_force_control.contract`; relative names, so a namespaced bag matches by suffix
or under ``namespace``):

| signal            | topic (contract)  | type                        | unit             |
|-------------------|-------------------|-----------------------------|------------------|
| ``voltage``         | ``VOLTAGE``         | std_msgs/Float64            | V                |
| ``deflection``      | ``DEFLECTION``      | std_msgs/Float64            | m                |
| ``force``           | ``FORCE``           | geometry_msgs/WrenchStamped | N (``force.x``)    |
| ``tip_load``        | ``TIP_LOAD``        | std_msgs/Float64            | N (weight test)  |
| ``finger_position`` | ``FINGER_POSITION`` | std_msgs/Float64            | m                |

The time rule (the same for every reader):

1. Sample time. A stamped message (``WrenchStamped``) is sampled at its ``header.stamp``.
   A ``Float64`` has only its log time. When the log times are on the stamp timeline (the
   package's recorder on sim time, :mod:`~piezo_force_control.sim.recording`, DAQ imports),
   the log time is the sample time. When they are not (``ros2 bag record``: wall-clock
   receive times, with jitter, starting at an arbitrary epoch, at another rate than sim
   time), every log time is mapped onto the stamp timeline through the relation log time ->
   stamp of the stamped force (else of the recorded ``/clock``): linear when it is linear to
   a quarter period, else piecewise linear over medians of ~100 samples. "Not on the
   timeline" means the median |log time - stamp| of that reference exceeds 10 periods.
2. Cleaning. NaN or infinite samples are dropped and counted (``nan_dropped``); unsorted
   times are sorted; repeated times keep the last value.
3. Grid period: the median sample interval of the reference signal, refined by a
   least-squares fit of time against sample index. The reference is the deflection (else
   the force); when the log times were mapped (rule 1), it is the force, whose stamps are
   the sample times themselves.
4. Placement. Fixed-rate streams with jitter (every sample within +-0.35 periods of a grid
   point after removing the stream's median sub-sample offset) are *snapped*: each sample
   goes to its grid point, so a receive latency below a third of a period changes nothing.
   Otherwise (uneven sampling) they are *resampled*. Commands held between samples
   (voltage, tip load) are held (zero-order hold); measurements (deflection, force, finger
   position) are interpolated linearly across holes of at most ``max_gap`` grid points and
   NaN beyond (estimators and :func:`~piezo_force_control.metrics.nrmse_fit` skip NaN).
   ``timing`` says which: ``uniform`` (every signal on the grid), ``snapped`` (some
   jittered) or ``resampled``.
5. Extent: from the later of the first voltage and first reference sample to the earlier of
   their last ones, shortened to the other measured output (deflection or force) where it
   starts or ends at most ``max_gap`` periods inside (receive jitter at the edges: a
   ``ros2 bag record`` deflection's last mapped time falls a period before the force's
   last stamp); a shorter output keeps its NaN there. ``t`` starts at 0; ``start_time`` is where that is on the stamp timeline.
   A signal that lands nowhere on the grid is left out and said so in ``missing``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from .bag import read_bag
from .contract import CLOCK, DEFLECTION, FINGER_POSITION, FORCE, TIP_LOAD, VOLTAGE, Topic
from .errors import InputError

__all__ = ['Recording', 'SIGNAL_TOPICS', 'load_recording', 'to_uniform']

#: signal name -> its contract topic
SIGNAL_TOPICS: dict[str, Topic] = {'voltage': VOLTAGE, 'deflection': DEFLECTION,
                                   'force': FORCE, 'tip_load': TIP_LOAD,
                                   'finger_position': FINGER_POSITION}
#: the measured outputs a model is compared on
OUTPUTS = ('force', 'deflection')
#: signals that are commands held between samples (zero-order hold when resampled)
HELD = ('voltage', 'tip_load')
#: signals other than the voltage and the outputs
OTHERS = ('tip_load', 'finger_position')


@dataclass
class Recording:
    """Signals on one uniform grid.

    Attributes
    ----------
    t : ndarray
        Sample times t_k (s), uniform.
    voltage : ndarray
        Voltage u_k (V) applied over [t_k, t_k + T).
    force : ndarray or None
        Measured manipulation force (N) at t_k, if recorded; NaN where no sample was near.
    deflection : ndarray or None
        Measured tip deflection (m) at t_k, if recorded; NaN where no sample was near.
    others : dict of str to ndarray
        Other recorded signals: ``tip_load`` (N, the weight test), ``finger_position`` (m).
    source : str
        Where the data came from (bag path or a description), for messages.
    notes : list of str
        What was done to the data (NaN dropped, timing mode, mapped time base ...).
    missing : dict of str to str
        Signals looked for and not used -> why (topic absent, no messages, off the grid).
    timing : str
        ``uniform``, ``snapped`` (jittered fixed rate) or ``resampled`` (uneven).
    nan_dropped : dict of str to int
        NaN or infinite samples dropped per signal.
    start_time : float
        Time of t_0 on the recording's stamp timeline (s; sim time for simulated bags).
    """

    t: np.ndarray
    voltage: np.ndarray
    force: np.ndarray | None = None
    deflection: np.ndarray | None = None
    others: dict[str, np.ndarray] = field(default_factory=dict)
    source: str = ''
    notes: list[str] = field(default_factory=list)
    missing: dict[str, str] = field(default_factory=dict)
    timing: str = 'uniform'
    nan_dropped: dict[str, int] = field(default_factory=dict)
    start_time: float = 0.0

    def __post_init__(self):
        where = self.source or 'recording'
        self.t = np.asarray(self.t, dtype=float)
        self.voltage = np.asarray(self.voltage, dtype=float)
        n = self.t.size
        if n < 2:
            raise InputError(f'{where}: only {n} samples')
        if self.voltage.shape != (n,):
            raise InputError(f'{where}: voltage has {self.voltage.size} samples for {n} times')
        for name in OUTPUTS:
            if getattr(self, name) is not None:
                setattr(self, name, self._checked(name, getattr(self, name)))
        self.others = {k: self._checked(k, v) for k, v in self.others.items() if v is not None}
        steps = np.diff(self.t)
        if np.any(steps <= 0):
            raise InputError(f'{where}: time does not increase')
        period = float(np.median(steps))
        if np.max(np.abs(steps - period)) > 0.01 * period:
            raise InputError(f'{where}: time grid is not uniform (resample it first)')

    def _checked(self, name: str, values) -> np.ndarray:
        values = np.asarray(values, dtype=float)
        if values.shape != self.t.shape:
            raise InputError(f'{self.source or "recording"}: {name} has {values.size} samples '
                             f'for {self.t.size} times')
        return values

    @classmethod
    def from_arrays(cls, voltage, sample_rate: float, source: str = '',
                    **signals) -> 'Recording':
        """A recording from arrays sampled at ``sample_rate`` (Hz) from t = 0 (simulation
        output, tests): ``force``, ``deflection``, ``tip_load``, ``finger_position``."""
        voltage = np.asarray(voltage, dtype=float)
        unknown = set(signals) - set(OUTPUTS) - set(OTHERS)
        if unknown:
            raise InputError(f'{source or "recording"}: unknown signal(s) {sorted(unknown)}')
        return cls(t=np.arange(voltage.size) / float(sample_rate), voltage=voltage,
                   force=signals.get('force'), deflection=signals.get('deflection'),
                   others={k: signals[k] for k in OTHERS if signals.get(k) is not None},
                   source=source)

    @property
    def period(self) -> float:
        """T (s)."""
        return float((self.t[-1] - self.t[0]) / (self.t.size - 1))

    @property
    def sample_rate(self) -> float:
        """1/T (Hz)."""
        return 1.0 / self.period

    @property
    def duration(self) -> float:
        """Length (s)."""
        return float(self.t[-1] - self.t[0] + self.period)

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def outputs(self) -> dict[str, np.ndarray]:
        """The measured outputs that were recorded: ``force`` (N), ``deflection`` (m)."""
        return {k: getattr(self, k) for k in OUTPUTS if getattr(self, k) is not None}

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """Every recorded signal by name (voltage, outputs, others)."""
        return {'voltage': self.voltage, **self.outputs, **self.others}

    def get(self, name: str) -> np.ndarray | None:
        """Signal ``name`` (see :data:`SIGNAL_TOPICS`), or None if not recorded."""
        return self.signals.get(name)

    def index(self, t: float) -> int:
        """Grid index at or after time ``t`` (s), clipped to the recording."""
        return int(np.clip(np.ceil((t - self.t[0]) / self.period - 1e-9), 0, len(self)))

    def part(self, start: int, stop: int | None = None) -> 'Recording':
        """Samples ``start:stop`` as a recording of their own (same times, notes, source)."""
        cut = slice(start, stop)
        return Recording(t=self.t[cut], voltage=self.voltage[cut],
                         force=None if self.force is None else self.force[cut],
                         deflection=None if self.deflection is None else self.deflection[cut],
                         others={k: v[cut] for k, v in self.others.items()},
                         source=self.source, notes=list(self.notes),
                         missing=dict(self.missing), timing=self.timing,
                         nan_dropped=dict(self.nan_dropped), start_time=self.start_time)


# ---------------------------------------------------------------- rule 1: sample times

def time_map(log_s: np.ndarray, stamp_s: np.ndarray, period: float):
    """(function mapping log times (s) onto the stamp timeline, ``'linear'`` or
    ``'piecewise'``): linear when the relation is linear to a quarter period, else piecewise
    linear over medians of ~100 samples."""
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


def _log_to_stamp(force, clock, notes: list[str]):
    """The map of rule 1 (None when the log times are the sample times)."""
    if force is not None and force.count >= 4:
        ref_log, ref_stamp, what = force.log_time, force.stamp, 'the force'
    elif clock is not None and clock.count >= 4:
        ref_log, ref_stamp, what = clock.log_time, clock.values, CLOCK.name
    else:
        return None
    period = float(np.median(np.diff(ref_stamp))) if ref_stamp.size > 1 else 0.0
    offset = ref_log - ref_stamp
    if not (period > 0 and float(np.median(np.abs(offset))) > 10 * period):
        return None
    mapping, kind = time_map(ref_log, ref_stamp, period)
    notes.append(f'log times are not sample times (median offset '
                 f'{float(np.median(offset)):.6g} s): Float64 topics mapped onto the '
                 f'stamps of {what} ({kind} map)')
    return mapping


# ---------------------------------------------------------------- rules 2-5: the grid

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
    (t0, T, residual in periods). The fit grows over windows of 64, 128, 256, ... samples so
    the sample index stays exact even when ``period`` (a median of jittered intervals) is off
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


@numba.njit(cache=True)
def _snap_max_fraction(t, t0, T, shift):
    """Largest |r - round(r)| of r = (t - t0)/T - shift (how far samples are off the grid)."""
    worst = 0.0
    for i in range(t.shape[0]):
        r = (t[i] - t0) / T - shift
        f = abs(r - math.floor(r + 0.5))
        if f > worst:
            worst = f
    return worst


@numba.njit(cache=True)
def _snap_place(t, v, t0, T, shift, n, held, max_gap):
    """Values ``v`` at times ``t`` snapped to the grid t0 + T k (k < n, later samples win);
    holes: held signals keep the previous value (the first value backwards), measured ones
    are interpolated linearly across at most ``max_gap`` grid points, NaN beyond."""
    out = np.full(n, np.nan)
    first_before = np.nan
    for i in range(t.shape[0]):
        k = int(math.floor((t[i] - t0) / T - shift + 0.5))
        if k < 0:
            first_before = v[i]
        elif k < n:
            out[k] = v[i]
    if held:
        last = first_before
        for k in range(n):
            if out[k] == out[k]:
                last = out[k]
            else:
                out[k] = last
        return out
    prev = -1
    for k in range(n):
        if out[k] == out[k]:
            gap = k - prev - 1
            if prev >= 0 and 0 < gap <= max_gap:
                a = out[prev]
                b = out[k]
                for j in range(1, gap + 1):
                    out[prev + j] = a + (b - a) * j / (gap + 1)
            prev = k
    return out


def _place(name: str, t: np.ndarray, v: np.ndarray, t0: float, T: float, n: int,
           max_gap: int) -> tuple[np.ndarray, str, float]:
    """Values of one signal on the grid ``t0 + T k``, k < n, how they were placed, and how
    far (periods) the samples were off the grid."""
    out = np.full(n, np.nan)
    if t.size == 0:
        return out, 'empty', 0.0
    held = name in HELD
    head = t[:200_001]
    own = float(np.median(np.diff(head))) if head.size > 1 else T
    stride = max(1, t.size // 100_000)
    r_sub = (t[::stride] - t0) / T
    shift = float(np.median(r_sub - np.rint(r_sub)))
    frac = _snap_max_fraction(t, t0, T, shift)
    if own < 1.5 * T and frac < 0.35:
        return _snap_place(t, v, t0, T, shift, n, held, max_gap), 'snapped', frac
    grid_t = t0 + T * np.arange(n)
    if held:
        i = np.searchsorted(t, grid_t, side='right') - 1
        return np.where(i >= 0, v[np.maximum(i, 0)], np.nan), 'held', frac
    out = np.interp(grid_t, t, v, left=np.nan, right=np.nan)
    if t.size > 1:
        j = np.clip(np.searchsorted(t, grid_t), 1, t.size - 1)
        out[(t[j] - t[j - 1]) > (max_gap + 1) * max(own, T)] = np.nan
    return out, 'interpolated', frac


def to_uniform(channels: dict[str, tuple[np.ndarray, np.ndarray]], source: str = '',
               period: float | None = None, max_gap: int = 5,
               notes: list[str] | None = None, missing: dict[str, str] | None = None,
               reference: str | None = None) -> Recording:
    """Signals on their own sample times -> one :class:`Recording` (rules 2-5 of the module
    doc).

    Parameters
    ----------
    channels : dict
        ``name -> (sample times s, values)``; needs ``voltage`` and ``deflection`` or
        ``force``.
    period : float, optional
        Grid period (s); default from the reference signal's sample times.
    max_gap : int
        Longest hole (grid points) a measurement is interpolated across.
    reference : str, optional
        The signal whose sample times give the grid (default: deflection, else force).
    """
    notes = list(notes or [])
    missing = dict(missing or {})
    cleaned: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    dropped: dict[str, int] = {}
    for name, (t, v) in channels.items():
        t, v, nd = _clean(name, t, v, source)
        if nd:
            dropped[name] = nd
            notes.append(f'{name}: {nd} NaN/inf samples dropped')
        cleaned[name] = (t, v)
    if reference is None:
        reference = next((k for k in ('deflection', 'force') if k in cleaned), None)
    for name in ('voltage', reference or 'deflection'):
        if name not in cleaned:
            raise InputError(f'{source}: no {name} signal')
        if cleaned[name][0].size < 4:
            raise InputError(f'{source}: {name}: only {cleaned[name][0].size} finite samples')
    ref_t = cleaned[reference][0]
    nominal = float(np.median(np.diff(ref_t))) if period is None else float(period)
    if not nominal > 0:
        raise InputError(f'{source}: {reference}: sample times do not increase')
    t0, T, resid = _fit_period(ref_t, nominal)
    if period is not None:
        T = float(period)
        resid = (ref_t - t0) / T - np.rint((ref_t - t0) / T)
    spread = float(np.max(np.abs(resid - np.median(resid)))) if resid.size else 0.0
    if spread >= 0.35:
        T = nominal
        t0 = float(ref_t[0])
        timing = 'resampled'
        notes.append(f'uneven sampling (sample times off a fixed grid by up to {spread:.2f} '
                     f'periods): resampled onto {1 / T:.6g} Hz')
    else:
        timing = 'uniform' if spread < 1e-3 else 'snapped'
        if timing == 'snapped':
            notes.append(f'jittered fixed-rate sampling (up to {spread:.2f} periods off the '
                         f'{1 / T:.6g} Hz grid): samples snapped to the grid')
    start = max(cleaned['voltage'][0][0], ref_t[0])
    end = min(cleaned['voltage'][0][-1], ref_t[-1])
    k0 = int(np.ceil((start - t0) / T - 0.5))
    k1 = int(np.floor((end - t0) / T + 0.5))
    if k1 - k0 + 1 < 4:
        raise InputError(f'{source}: voltage and {reference} do not overlap in time')
    g0 = t0 + k0 * T
    n = k1 - k0 + 1
    signals = {}
    for name, (t, v) in cleaned.items():
        signals[name], how, off = _place(name, t, v, g0, T, n, max_gap)
        if not np.any(np.isfinite(signals[name])):
            del signals[name]
            missing[name] = (f'no sample within the grid\'s {n * T:.6g} s '
                             f'({t.size} samples elsewhere on the time line)')
            notes.append(f'{name}: {missing[name]}: left out')
            continue
        if how != 'snapped' and timing != 'resampled':
            notes.append(f'{name}: not on the grid of the {reference}: {how}')
        elif how == 'snapped' and off >= 1e-3 and timing == 'uniform':
            timing = 'snapped'
            notes.append(f'jittered fixed-rate sampling ({name} up to {off:.2f} periods off '
                         f'the {1 / T:.6g} Hz grid): samples snapped to the grid')
    # rule 5 at the edges: an output with no sample in the first or last few grid points
    # (receive jitter mapped onto the reference's stamps) shortens the grid there
    lead, trail = 0, 0
    for name in ('deflection', 'force'):
        if name in signals and name != reference:
            ok = np.flatnonzero(np.isfinite(signals[name]))
            a, b = int(ok[0]), int(n - 1 - ok[-1])
            lead = max(lead, a if a <= max_gap else 0)
            trail = max(trail, b if b <= max_gap else 0)
    if (lead or trail) and n - lead - trail >= 4:
        for name in signals:
            signals[name] = signals[name][lead:n - trail]
        notes.append(f'grid shortened by {lead} sample(s) at the start and {trail} at the '
                     f'end, where an output had no sample (edge jitter)')
        g0 += lead * T
        n -= lead + trail
    return Recording(t=T * np.arange(n), voltage=signals.pop('voltage'),
                     force=signals.pop('force', None),
                     deflection=signals.pop('deflection', None), others=signals,
                     source=source, notes=notes, missing=missing, timing=timing,
                     nan_dropped=dropped, start_time=float(g0))


# ---------------------------------------------------------------- the bag

def _no_messages(bag, names: list[str]) -> str:
    """The message for topics that are in the bag without a message to use."""
    topics = ' or '.join(names)
    if bag.problems:
        return (f'{bag.path}: no readable messages on {topics} (bag damaged: '
                f'{bag.problems[0]}; readable: {bag.summary()})')
    counts = ', '.join(f'{n} {bag.counts.get(n, 0)}' for n in sorted(bag.counts)) or 'none'
    return f'{bag.path}: no messages on {topics} (messages per topic: {counts})'


def load_recording(path, topics: dict[str, str] | None = None, namespace: str | None = None,
                   allow_damaged: bool = False, required: tuple[str, ...] = ('voltage',),
                   signals: tuple[str, ...] = tuple(SIGNAL_TOPICS),
                   max_gap: int = 5, namespace_label: str = 'namespace') -> Recording:
    """Read a bag and put its signals on one uniform grid (rules in the module doc).

    Parameters
    ----------
    path : str or PathLike
        rosbag2 directory or bare ``.mcap``.
    topics : dict of str to str, optional
        Signal name -> topic, overriding the contract's (:data:`SIGNAL_TOPICS`).
    namespace : str, optional
        Resolve relative topics only under this namespace (e.g. ``/gripper1``).
    allow_damaged : bool
        Use the readable part of a damaged bag (and note the damage) instead of failing.
    required : tuple of str
        Signals that must be there; besides, at least one of force and deflection must.
    signals : tuple of str
        The signals to look for (names of :data:`SIGNAL_TOPICS`); others are not decoded.
    max_gap : int
        Longest hole (grid points) a measurement is interpolated across.
    namespace_label : str
        How messages name the namespace (a command line passes ``--namespace``).

    Raises
    ------
    InputError
        Missing or unreadable file, a damaged bag (unless ``allow_damaged``: the damage and
        the messages still readable of the topics looked for), a namespace that holds none
        of them, a required topic absent (the message lists the topics there are) or without
        messages, no output at all, a topic of the wrong type.
    """
    unknown = set(signals) - set(SIGNAL_TOPICS)
    if unknown:
        raise InputError(f'unknown signal(s) {sorted(unknown)} (known: '
                         f'{", ".join(SIGNAL_TOPICS)})')
    names = {k: SIGNAL_TOPICS[k].name for k in signals}
    names.update({k: v for k, v in (topics or {}).items() if v and k in names})
    listing = read_bag(path, topics=[])        # names and counts only, no decoding
    if listing.problems and not allow_damaged:
        # refused: the damage, and what the readable part holds of the topics looked for
        found = []
        for topic in names.values():
            try:
                found.append(listing.resolve(topic, namespace, namespace_label))
            except InputError:
                pass
        read_bag(path, topics=found, strict=True)      # raises, naming the damage
    full_names: dict[str, str] = {}
    missing: dict[str, str] = {}
    for signal, topic in names.items():
        try:
            full_names[signal] = listing.resolve(topic, namespace, namespace_label)
        except InputError as exc:
            if signal in required:
                raise
            missing[signal] = f'no topic {topic!r}' + (
                ' (ambiguous)' if 'ambiguous' in str(exc) else '')
    if not any(k in full_names for k in OUTPUTS):
        raise InputError(f'{listing.path}: no {names.get("force", FORCE.name)} or '
                         f'{names.get("deflection", DEFLECTION.name)} topic (topics in the '
                         f'bag: {", ".join(sorted(listing.types)) or "none"})')
    wanted = ['/' + n.lstrip('/') for n in full_names.values()]
    # /clock is the time reference only without a force (rule 1): decoded only then
    has_clock = 'force' not in full_names and CLOCK.name in {
        '/' + t.lstrip('/') for t in listing.types}
    if has_clock:
        wanted.append(CLOCK.name)
    bag = read_bag(path, topics=wanted, strict=not allow_damaged)
    notes = [f'bag damaged, readable part used: {p}' for p in bag.problems]
    data = {}
    for signal, full in full_names.items():
        if full not in bag.topics:
            raise InputError(f'{bag.path}: topic {full} has type {bag.types.get(full)}, '
                             f'not decodable here (expected std_msgs/msg/Float64 or '
                             f'geometry_msgs/msg/WrenchStamped)')
        td = bag.topics[full]
        expected_stamped = signal == 'force'
        if expected_stamped != (td.stamp_ns is not None):
            want = FORCE.type if expected_stamped else VOLTAGE.type
            raise InputError(f'{bag.path}: topic {full}: type {td.msg_type}, expected {want}')
        if td.count == 0:
            if signal in required:
                raise InputError(_no_messages(bag, [full]))
            missing[signal] = f'{full}: no readable messages'
            continue
        data[signal] = td
    if not any(k in data for k in OUTPUTS):
        outputs = [full_names[k] for k in OUTPUTS if k in full_names]
        raise InputError(_no_messages(bag, outputs))
    mapping = _log_to_stamp(data.get('force'), bag.get(CLOCK.name) if has_clock else None,
                            notes)
    channels = {}
    for signal in list(data):
        td = data.pop(signal)
        if td.stamp_ns is not None:
            channels[signal] = (td.stamp, td.values)
        else:
            channels[signal] = (td.log_time if mapping is None else mapping(td.log_time),
                                td.values)
        del td
    bag.topics.clear()
    return to_uniform(channels, source=str(bag.path), max_gap=max_gap, notes=notes,
                      missing=missing,
                      reference='force' if mapping is not None and 'force' in channels else None)
