"""Find the identification experiments in a recording, or take them from the user.

Detection rules (on the uniform grid; ``span`` is the voltage range of the recording and
``sigma`` the voltage noise from the median absolute second difference, at most 0.2 % of
the span: more than that is signal content, e.g. a multisine):

- **step**: the voltage jumps by more than ``max(5 % span, 20 sigma)`` within at most 3
  samples (an amplifier's slew), stays within ``max(2 % of the jump, 5 sigma)`` of its new
  level for at least 20 samples (the *hold*; 2 inside a ``--step`` window, so that the
  estimator can say "too short") and was held within ``max(0.5 % of the jump, 5 sigma)``
  for at least 3 samples before. The segment runs from a quarter of the hold (at most)
  before the jump to the hold's end; the largest jump comes first.
- **slow sine**: reversals of the voltage by more than ``max(10 % span, 10 sigma)`` (zigzag)
  delimit branches; a branch counts when it lasts at least 40 samples, spans more than half
  the range and is monotonic (path length of its ~200-block means at most 1.25 times its
  span). Two or more consecutive branches of similar span and duration (within 40 %) make a
  sine segment, from its first reversal (the run-in quarter period is left out) to its last.
- **weight test**: the voltage held constant (within ``5 sigma + 0.1 % span`` of the
  run's first value for at least 20 samples) while the tip load
  (``cantilever/tip_load``) changes by more than 10 % of its largest value, with at least
  10 samples in each load state; the segment spans the changes and up to 1 s (at least
  as long as the changes span) around. Without a tip-load topic but with
  ``--weight-force N``: inside such a still run, the deflection shows two levels more
  than 30 noise-sigmas apart with a sharp transition (less than 2 % of the run between
  the 25 % and 75 % levels); the load is ``N`` in the level the run did not start in.
  Without either but with the force sensor recorded (``cantilever/force``): the same two
  sharp levels in the force; the load is their difference in magnitude (a hung weight
  pulls: read |F|), signed the way the deflection moved. A step whose hold runs into a
  weight test ends where the weight test starts (dropped if less than 20 samples remain).
- **excitation** (broadband: multisine, noise, chirp): at least 256 samples not still and
  not in a step or sine segment, with at least 20 reversals of more than 5 % of their range.

Flags ``--sine/--step/--weight T0:T1`` give windows in seconds from the start of the
recording (either end may be empty) and replace the detection of that kind.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import contract
from ..errors import InputError
from ..recording import Recording
from ._kernels import held_runs, run_lengths_within, turning_points

KINDS = ('sine', 'step', 'weight', 'excitation')


@dataclass
class Segment:
    """One experiment in the recording: grid samples ``start:stop``."""

    kind: str
    start: int
    stop: int
    source: str = 'detected'          #: detected | flag
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        return self.stop - self.start

    def window(self, rec: Recording) -> tuple[float, float]:
        """(start, stop) in s from the start of the recording."""
        return self.start * rec.period, self.stop * rec.period

    def as_dict(self, rec: Recording) -> dict[str, Any]:
        t0, t1 = self.window(rec)
        out = {'kind': self.kind, 'start_s': t0, 'stop_s': t1, 'samples': self.length,
               'source': self.source}
        out.update({k: v for k, v in self.info.items() if not isinstance(v, np.ndarray)})
        return out


@dataclass
class SegmentSet:
    """The segments of each kind, best first (see :func:`detect_segments`)."""

    sine: list[Segment] = field(default_factory=list)
    step: list[Segment] = field(default_factory=list)
    weight: list[Segment] = field(default_factory=list)
    excitation: list[Segment] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    tip_load: np.ndarray | None = None     #: tip load used (topic or reconstructed), N

    def of(self, kind: str) -> list[Segment]:
        return getattr(self, kind)

    def all(self) -> list[Segment]:
        segs = self.sine + self.step + self.weight + self.excitation
        return sorted(segs, key=lambda s: s.start)

    def as_list(self, rec: Recording) -> list[dict]:
        return [s.as_dict(rec) for s in self.all()]


# ------------------------------------------------------------------ statistics

def voltage_noise(u: np.ndarray) -> float:
    """Noise sigma (V) from the median absolute second difference (0 for clean signals)."""
    u = u[np.isfinite(u)]
    if u.size < 5:
        return 0.0
    stride = max(1, u.size // 2_000_000)
    v = u[::stride] if stride > 1 else u
    d2 = v[2:] - 2 * v[1:-1] + v[:-2]
    return float(1.4826 * np.median(np.abs(d2)) / np.sqrt(6.0))


def _runs(mask: np.ndarray) -> np.ndarray:
    """(start, stop) rows of the True runs of ``mask``."""
    m = np.concatenate(([False], mask.astype(bool), [False]))
    edges = np.flatnonzero(m[1:] != m[:-1])
    return edges.reshape(-1, 2)


@dataclass
class _Stats:
    span: float
    sigma: float
    still: np.ndarray            # bool per sample: inside a held run
    runs: np.ndarray             # (start, stop) rows of the held runs


def _stats(u: np.ndarray) -> _Stats:
    finite = u[np.isfinite(u)]
    span = float(np.ptp(finite)) if finite.size else 0.0
    # "noise" above 0.2 % of the range is signal content (a multisine), not noise
    sigma = min(voltage_noise(u), 0.002 * span)
    tol = 5 * sigma + 1e-3 * span + 1e-12
    runs = held_runs(np.nan_to_num(u), tol, 20)
    marks = np.zeros(u.size + 1, dtype=np.int64)
    np.add.at(marks, runs[:, 0], 1)
    np.add.at(marks, runs[:, 1], -1)
    still = np.cumsum(marks[:-1]) > 0
    return _Stats(span, sigma, still, runs)


# ------------------------------------------------------------------ detection

def find_steps(u: np.ndarray, st: _Stats, lo: int = 0, hi: int | None = None,
               min_hold: int = 20, source: str = 'detected') -> list[Segment]:
    """Step segments in ``u[lo:hi]`` (rules in the module doc), largest jump first."""
    hi = u.size if hi is None else hi
    if hi - lo < min_hold + 4 or st.span <= 0:
        return []
    jump_thr = max(0.05 * st.span, 20 * st.sigma)
    d = np.diff(u[lo:hi])
    cand = np.flatnonzero(np.abs(d) > jump_thr) + lo + 1       # first sample at new level
    if cand.size == 0:
        return []
    groups = []
    first = cand[0]
    last = cand[0]
    for k in cand[1:]:
        if k - last <= 3 and np.sign(u[k] - u[k - 1]) == np.sign(u[first] - u[first - 1]):
            last = k
        else:
            groups.append((first, last))
            first = last = k
    groups.append((first, last))
    # quick vectorized prefilter: the 5 samples after the jump stay near the new level
    firsts = np.array([g[0] for g in groups])
    lasts = np.array([g[1] for g in groups])
    amps = u[lasts] - u[firsts - 1]
    tols = np.maximum(0.02 * np.abs(amps), 5 * st.sigma) + 1e-12
    ahead = np.clip(lasts[:, None] + np.arange(1, 6)[None, :], 0, hi - 1)
    keep = np.max(np.abs(u[ahead] - u[lasts][:, None]), axis=1) <= tols
    out = []
    for f, l_, amp, tol in zip(firsts[keep], lasts[keep], amps[keep], tols[keep]):
        hold = int(run_lengths_within(u[:hi], int(l_), float(tol), True))
        tol_pre = max(0.005 * abs(float(amp)), 5 * st.sigma) + 1e-12
        pre = int(run_lengths_within(u[lo:hi], int(f - 1 - lo), tol_pre, False))
        if hold < min_hold or pre < 3:
            continue
        pre_used = int(min(pre, max(hold // 4, 10)))
        seg = Segment('step', int(f - pre_used), int(l_ + hold), source, {
            'step_index': int(f), 'jump_v': float(amp), 'level_before_v': float(u[f - 1]),
            'level_after_v': float(u[l_]), 'hold_samples': hold, 'pre_samples': pre_used,
            'ramp_samples': int(l_ - f)})
        out.append(seg)
    out.sort(key=lambda s: -abs(s.info['jump_v']))
    return out


def find_sines(u: np.ndarray, st: _Stats, lo: int = 0, hi: int | None = None,
               source: str = 'detected', min_branches: int = 2) -> list[Segment]:
    """Slow-sine segments in ``u[lo:hi]`` (rules in the module doc), longest first."""
    hi = u.size if hi is None else hi
    if st.span <= 0 or hi - lo < 80:
        return []
    seg_u = u[lo:hi]
    fin = np.isfinite(seg_u)
    if not fin.all():
        seg_u = np.where(fin, seg_u, np.interp(np.arange(seg_u.size), np.flatnonzero(fin),
                                               seg_u[fin]))
    h = max(0.1 * st.span, 10 * st.sigma)
    tp = turning_points(seg_u, h)
    if tp.size < 2:
        return []
    lengths = np.diff(tp)
    spans = np.abs(np.diff(seg_u[tp]))
    local_span = float(np.ptp(seg_u))
    ok = (lengths >= 40) & (spans >= 0.5 * local_span)
    for i in np.flatnonzero(ok):
        a, b = tp[i], tp[i + 1]
        m = max(1, (b - a) // 200)
        nb = (b - a) // m
        blocks = seg_u[a:a + nb * m].reshape(nb, m).mean(axis=1)
        path = float(np.sum(np.abs(np.diff(np.concatenate((blocks, [seg_u[b]]))))))
        jump = float(np.max(np.abs(np.diff(seg_u[a:b + 1]))))
        if path > 1.25 * spans[i] + 1e-12 or jump > 0.2 * spans[i]:
            ok[i] = False
    out = []
    for r0, r1 in _runs(ok):
        # split runs whose branches differ in span or duration by more than 40 %
        idx = list(range(r0, r1))
        while idx:
            med_l = np.median(lengths[idx])
            med_s = np.median(spans[idx])
            good = [i for i in idx if abs(lengths[i] - med_l) <= 0.4 * med_l
                    and abs(spans[i] - med_s) <= 0.4 * med_s]
            if len(good) == len(idx):
                break
            # keep the longest consecutive stretch of good branches
            best, cur = [], []
            for i in idx:
                if i in good and (not cur or i == cur[-1] + 1):
                    cur.append(i)
                else:
                    if len(cur) > len(best):
                        best = cur
                    cur = [i] if i in good else []
            if len(cur) > len(best):
                best = cur
            if best == idx or not best:
                break
            idx = best
        if len(idx) < min_branches:
            continue
        a = int(tp[idx[0]]) + lo
        b = int(tp[idx[-1] + 1]) + lo + 1
        period = 2.0 * float(np.median(lengths[idx]))
        out.append(Segment('sine', a, b, source, {
            'branches': len(idx), 'amplitude_v': float(np.median(spans[idx]) / 2),
            'offset_v': float(np.mean(u[a:b])), 'period_samples': period}))
    out.sort(key=lambda s: -s.length)
    return out


def _weight_from_load(load: np.ndarray, u: np.ndarray, st: _Stats, lo: int, hi: int,
                      source: str, period: float) -> list[Segment]:
    out = []
    seg_load = np.nan_to_num(load[lo:hi])
    peak = float(np.max(np.abs(seg_load))) if seg_load.size else 0.0
    if peak <= 0:
        return out
    changes_all = np.flatnonzero(np.abs(np.diff(seg_load)) > 0.1 * peak) + lo + 1
    if changes_all.size == 0:
        return out
    idx = np.searchsorted(st.runs[:, 0], changes_all, side='right') - 1
    inside = (idx >= 0) & (changes_all < st.runs[np.maximum(idx, 0), 1])
    for r in np.unique(idx[inside]):
        a, b = st.runs[r]
        a, b = max(a, lo), min(b, hi)
        ch = changes_all[(changes_all > a) & (changes_all < b)]
        if ch.size == 0:
            continue
        span_ch = int(ch[-1] - ch[0])
        margin = max(span_ch, 200, int(1.0 / period))      # up to 1 s around the changes
        s0 = int(max(a, ch[0] - margin))
        s1 = int(min(b, ch[-1] + margin))
        levels = np.abs(np.nan_to_num(load[s0:s1])) > 0.1 * peak
        if np.count_nonzero(levels) < 10 or np.count_nonzero(~levels) < 10:
            continue
        out.append(Segment('weight', s0, s1, source, {
            'load_n': float(np.max(np.abs(np.nan_to_num(load[s0:s1])))),
            'load_changes': int(ch.size), 'voltage_v': float(np.nanmedian(u[s0:s1]))}))
    return out


def reconstruct_load(y: np.ndarray, force: float, min_states: int = 10
                     ) -> tuple[np.ndarray | None, str]:
    """Tip load (N) of a weight test from the deflection alone: ``force`` in the level the
    segment did not start in (rules in the module doc), or (None, reason)."""
    fin = np.isfinite(y)
    if np.count_nonzero(fin) < 2 * min_states:
        return None, f'only {np.count_nonzero(fin)} finite deflection samples'
    yy = np.where(fin, y, np.interp(np.arange(y.size), np.flatnonzero(fin), y[fin]))
    w = max(5, y.size // 500)
    kernel = np.ones(w) / w
    smooth = np.convolve(yy, kernel, mode='same')
    core = smooth[w:-w] if smooth.size > 2 * w + 20 else smooth
    lo_l, hi_l = np.percentile(core, [2, 98])
    sep = float(hi_l - lo_l)
    noise = float(1.4826 * np.median(np.abs(np.diff(yy))) / np.sqrt(2.0))
    if not sep > 30 * noise or sep <= 0:
        return None, (f'no weight step in the deflection (levels {sep:.3g} m apart, noise '
                      f'{noise:.3g} m)')
    mid = 0.5 * (lo_l + hi_l)
    between = np.count_nonzero((core > lo_l + 0.25 * sep) & (core < lo_l + 0.75 * sep))
    if between > max(0.02 * core.size, 3 * w):
        return None, ('the deflection drifts between its levels (no sharp weight step): '
                      'creep, not a load')
    state = smooth > mid
    start_state = bool(np.median(state[:max(min_states, w)]) > 0.5)
    on = state != start_state
    if np.count_nonzero(on) < min_states or np.count_nonzero(~on) < min_states:
        return None, 'a load state has fewer than 10 samples'
    return np.where(on, float(force), 0.0), ''


def _weight_from_deflection(rec: Recording, st: _Stats, lo: int, hi: int,
                            force: float, source: str) -> tuple[list[Segment], np.ndarray]:
    y = rec.deflection
    load = np.zeros(len(rec))
    out = []
    for a, b in st.runs:
        if b <= lo or a >= hi:
            continue
        a, b = max(a, lo), min(b, hi)
        if b - a < 200:
            continue
        rebuilt, _ = reconstruct_load(y[a:b], force)
        if rebuilt is None:
            continue
        load[a:b] = rebuilt
        out.append(Segment('weight', int(a), int(b), source, {
            'load_n': float(force), 'load_from': 'deflection (--weight-force)'}))
    return out, load


def _weight_from_force_sensor(rec: Recording, st: _Stats
                              ) -> tuple[list[Segment], np.ndarray | None]:
    """Weight tests seen only by the tip's force sensor: inside a still run of the
    voltage, the force shows two sharp levels (the rules of :func:`reconstruct_load`).
    The load is the levels' difference in magnitude (a hung weight pulls: the sensor may
    read it as a tension), signed so that it deflects the tip the way the deflection
    moved (sp > 0 in ``sp D(s) F``)."""
    f_all, y_all = rec.force, rec.deflection
    load = np.zeros(len(rec))
    out = []
    for a, b in st.runs:
        if b - a < 200:
            continue
        on, _ = reconstruct_load(f_all[a:b], 1.0)
        if on is None:
            continue
        on = on > 0.5
        f, y = f_all[a:b], y_all[a:b]
        magnitude = abs(float(np.nanmedian(f[on]) - np.nanmedian(f[~on])))
        dy = float(np.nanmedian(y[on]) - np.nanmedian(y[~on]))
        if not magnitude > 0 or not np.isfinite(dy):
            continue
        load[a:b] = np.where(on, magnitude * (1.0 if dy >= 0 else -1.0), 0.0)
        out.append(Segment('weight', int(a), int(b), 'detected', {
            'load_n': magnitude, 'load_from': f'force sensor ({contract.FORCE})'}))
    return out, (load if out else None)


def _steps_clear_of(steps: list[Segment], weights: list[Segment], notes: list[str],
                    period: float) -> list[Segment]:
    """The step segments cut short where a weight test starts inside their hold (the
    tip load is not part of a step response); a step whose hold would fall below 20
    samples is dropped."""
    out = []
    for s in steps:
        cut = min((w.start for w in weights if w.start < s.stop and w.stop > s.start),
                  default=None)
        if cut is None:
            out.append(s)
            continue
        idx = s.info.get('step_index')
        hold = cut - idx if idx is not None else cut - s.start
        if idx is None or cut <= idx or hold < 20:
            notes.append(f'step at {s.start * period:.6g} s: overlaps the weight test, '
                         f'not used as a step')
            continue
        s.stop = int(cut)
        s.info['hold_samples'] = int(cut - idx - s.info.get('ramp_samples', 0))
        s.info['cut_at_weight_test'] = True
        out.append(s)
    return out


def find_excitation(u: np.ndarray, st: _Stats, taken: list[Segment],
                    min_samples: int = 256) -> list[Segment]:
    """Broadband segments: moving, not a sine or step, many reversals."""
    busy = ~st.still
    for s in taken:
        busy[s.start:s.stop] = False
    out = []
    # bridge still gaps shorter than 4 samples (a multisine crosses zero slope often)
    runs = _runs(busy)
    if runs.size == 0:
        return out
    merged = [list(runs[0])]
    for a, b in runs[1:]:
        if a - merged[-1][1] <= 4:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    for a, b in merged:
        if b - a < min_samples:
            continue
        seg_u = u[a:b]
        rng = float(np.nanmax(seg_u) - np.nanmin(seg_u))
        if rng <= 0:
            continue
        tp = turning_points(np.nan_to_num(seg_u), 0.05 * rng)
        if tp.size >= 20:
            out.append(Segment('excitation', int(a), int(b), 'detected', {
                'reversals': int(tp.size), 'rms_v': float(np.nanstd(seg_u))}))
    out.sort(key=lambda s: -s.length)
    return out


def _window_indices(rec: Recording, window, flag: str) -> tuple[int, int]:
    t0, t1 = window
    i0 = 0 if t0 is None else int(np.clip(round(t0 / rec.period), 0, len(rec)))
    i1 = len(rec) if t1 is None else int(np.clip(round(t1 / rec.period), 0, len(rec)))
    if i1 - i0 < 2:
        raise InputError(f'{flag}: window {t0}:{t1} s holds no samples (recording: 0 to '
                         f'{rec.duration:.6g} s)')
    return i0, i1


def detect_segments(rec: Recording, windows: dict[str, Any] | None = None,
                    weight_force: float | None = None) -> SegmentSet:
    """The experiment segments of ``rec`` (rules in the module doc).

    Parameters
    ----------
    windows : dict, optional
        ``{'sine': (T0, T1), 'step': ..., 'weight': ...}`` in s from the recording start
        (None ends are open); a kind given here is not detected.
    weight_force : float, optional
        Known tip load (N) of the weight test when the recording has no tip-load signal.
    """
    windows = {k: v for k, v in (windows or {}).items() if v is not None}
    u = rec.voltage
    st = _stats(u)
    result = SegmentSet()
    load = rec.get('tip_load')

    if 'step' in windows:
        i0, i1 = _window_indices(rec, windows['step'], '--step')
        steps = find_steps(u, st, i0, i1, min_hold=2, source='flag')
        if steps:
            s = steps[0]
            s.start, s.stop = max(s.start, i0), min(s.stop, i1)
            result.step = [s]
        else:
            result.notes.append(f'--step {windows["step"]}: no voltage step in the window')
            result.step = [Segment('step', i0, i1, 'flag', {'step_index': None})]
    else:
        result.step = find_steps(u, st)

    if 'sine' in windows:
        i0, i1 = _window_indices(rec, windows['sine'], '--sine')
        result.sine = [Segment('sine', i0, i1, 'flag', {})]
    else:
        result.sine = find_sines(u, st)

    if 'weight' in windows:
        i0, i1 = _window_indices(rec, windows['weight'], '--weight')
        seg = Segment('weight', i0, i1, 'flag', {})
        if load is None:
            if weight_force is None:
                raise InputError(f'--weight: the recording has no {contract.TIP_LOAD} topic; '
                                 'give the hung load with --weight-force N')
            rebuilt, why = reconstruct_load(rec.deflection[i0:i1], weight_force)
            full = np.zeros(len(rec))
            if rebuilt is not None:
                full[i0:i1] = rebuilt
            else:
                seg.info['load_problem'] = why
            seg.info.update({'load_n': float(weight_force),
                             'load_from': 'deflection (--weight-force)'})
            result.tip_load = full
        else:
            if weight_force is not None:
                result.notes.append('--weight-force ignored: the tip load comes from the '
                                    'tip_load topic')
            result.tip_load = load
        result.weight = [seg]
    elif load is not None:
        result.weight = _weight_from_load(load, u, st, 0, len(rec), 'detected', rec.period)
        result.tip_load = load
    elif weight_force is not None:
        result.weight, result.tip_load = _weight_from_deflection(rec, st, 0, len(rec),
                                                                 weight_force, 'detected')
    elif rec.force is not None:
        result.weight, result.tip_load = _weight_from_force_sensor(rec, st)
    if result.weight and 'step' not in windows:
        result.step = _steps_clear_of(result.step, result.weight, result.notes, rec.period)
    result.excitation = find_excitation(u, st, result.sine + result.step + result.weight)
    return result
