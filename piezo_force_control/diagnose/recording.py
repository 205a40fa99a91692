"""What the diagnosis compares: one recording as uniformly sampled numpy arrays.

A :class:`Recording` is the voltage applied to the force cantilever and the outputs that
were measured (``force`` in N and/or ``deflection`` in m) on one uniform time grid, with
the plant's sampling convention: the output sample at t_k is taken just before the voltage
u_k is applied. :func:`load_recording` builds one from a bag (the contract's topics) with
:func:`piezo_force_control.bag.read_bag`; tests and the proof suite build them directly
from arrays.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

#: contract topics (relative names: a namespace moves them)
VOLTAGE_TOPIC = 'cantilever/voltage'
FORCE_TOPIC = 'cantilever/force'
DEFLECTION_TOPIC = 'cantilever/deflection'
FINGER_TOPIC = 'finger/position'

#: output signal name -> (unit, contract topic)
SIGNALS = {'force': ('N', FORCE_TOPIC), 'deflection': ('m', DEFLECTION_TOPIC)}

MIN_SAMPLES = 200


@dataclass
class Recording:
    """A recording on a uniform grid.

    Attributes
    ----------
    t : ndarray
        Sample times t_k (s), uniform, starting at 0.
    voltage : ndarray
        Voltage u_k (V) applied over [t_k, t_k + T).
    outputs : dict of str to ndarray
        Measured outputs at t_k: ``force`` (N), ``deflection`` (m).
    finger_position : ndarray or None
        Finger tip position (m) if recorded; moves the object toward the tip.
    source : str
        Where it came from (bag path or a description).
    notes : list of str
        What the loader did (resampling, dropped samples), for the report.
    """

    t: np.ndarray
    voltage: np.ndarray
    outputs: dict[str, np.ndarray]
    finger_position: np.ndarray | None = None
    source: str = ''
    notes: list[str] = field(default_factory=list)

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float)
        self.voltage = np.asarray(self.voltage, dtype=float)
        where = self.source or 'recording'
        n = self.t.size
        if n < MIN_SAMPLES:
            raise InputError(f'{where}: only {n} samples (the diagnosis needs at least '
                             f'{MIN_SAMPLES})')
        if self.voltage.shape != (n,):
            raise InputError(f'{where}: voltage has {self.voltage.size} samples for {n} times')
        if not self.outputs:
            raise InputError(f'{where}: no measured output (needs force and/or deflection)')
        clean = {}
        for name, values in self.outputs.items():
            if name not in SIGNALS:
                raise InputError(f'{where}: unknown output {name!r} (force, deflection)')
            values = np.asarray(values, dtype=float)
            if values.shape != (n,):
                raise InputError(f'{where}: {name} has {values.size} samples for {n} times')
            if not np.all(np.isfinite(values)):
                raise InputError(f'{where}: {name} has non-finite samples')
            clean[name] = values
        self.outputs = clean
        if not np.all(np.isfinite(self.voltage)):
            raise InputError(f'{where}: voltage has non-finite samples')
        if self.finger_position is not None:
            self.finger_position = np.asarray(self.finger_position, dtype=float)
            if self.finger_position.shape != (n,):
                raise InputError(f'{where}: finger position has {self.finger_position.size} '
                                 f'samples for {n} times')
        steps = np.diff(self.t)
        if np.any(steps <= 0):
            raise InputError(f'{where}: time does not increase')
        period = float(np.median(steps))
        if np.max(np.abs(steps - period)) > 0.01 * period:
            raise InputError(f'{where}: time grid is not uniform (resample it first)')

    @property
    def sample_period(self) -> float:
        """T (s)."""
        return float((self.t[-1] - self.t[0]) / (self.t.size - 1))

    @property
    def sample_rate(self) -> float:
        """1/T (Hz)."""
        return 1.0 / self.sample_period

    @property
    def duration(self) -> float:
        """Length (s)."""
        return float(self.t[-1] - self.t[0] + self.sample_period)

    def __len__(self) -> int:
        return int(self.t.size)

    @classmethod
    def from_arrays(cls, voltage, sample_rate: float, force=None, deflection=None,
                    finger_position=None, source: str = '') -> 'Recording':
        """A recording from arrays sampled at ``sample_rate`` (Hz)."""
        voltage = np.asarray(voltage, dtype=float)
        outputs = {}
        if force is not None:
            outputs['force'] = force
        if deflection is not None:
            outputs['deflection'] = deflection
        t = np.arange(voltage.size) / float(sample_rate)
        return cls(t=t, voltage=voltage, outputs=outputs, finger_position=finger_position,
                   source=source)


def _uniform_grid(times: np.ndarray, where: str) -> tuple[np.ndarray, float]:
    steps = np.diff(times)
    if steps.size == 0:
        raise InputError(f'{where}: only one voltage sample')
    period = float(np.median(steps))
    if not period > 0:
        raise InputError(f'{where}: voltage samples share one time stamp')
    return times, period


def _on_grid(grid: np.ndarray, times: np.ndarray, values: np.ndarray, period: float
             ) -> tuple[np.ndarray, int]:
    """``values`` at each ``grid`` time: the sample nearest in time (within half a period),
    else linear interpolation. Returns the values and how many were interpolated."""
    order = np.argsort(times, kind='stable')
    times, values = times[order], values[order]
    idx = np.clip(np.searchsorted(times, grid), 1, times.size - 1)
    left, right = times[idx - 1], times[idx]
    nearest = np.where(np.abs(grid - left) <= np.abs(right - grid), idx - 1, idx)
    out = values[nearest].copy()
    far = np.abs(times[nearest] - grid) > 0.5 * period
    if np.any(far):
        out[far] = np.interp(grid[far], times, values)
    return out, int(np.count_nonzero(far))


def load_recording(path, namespace: str | None = None) -> Recording:
    """Read a bag (directory or bare .mcap) into a :class:`Recording`.

    The voltage topic defines the time grid (its log times, or a uniform grid at its
    median period if they jitter); force (``wrench.force.x``, stamped) and deflection are
    taken at the nearest sample of each grid time.

    Raises
    ------
    InputError
        One line: the bag is missing, damaged or truncated, lacks ``cantilever/voltage``
        or both outputs, or is too short.
    """
    from ..bag import read_bag

    path = os.fspath(path)
    where = path.rstrip(os.sep) or path
    if not os.path.exists(path):
        raise InputError(f'{where}: no such bag (directory or .mcap)')
    rec = read_bag(path, strict=True, namespace=namespace)
    names = list(rec.types)
    if VOLTAGE_TOPIC not in rec:
        # let resolve_topic phrase the error (lists the topics there are)
        rec.resolve(VOLTAGE_TOPIC, namespace)
        raise InputError(f'{where}: topic {VOLTAGE_TOPIC} could not be decoded')
    volt = rec[VOLTAGE_TOPIC]
    if volt.count < MIN_SAMPLES:
        raise InputError(f'{where}: {rec.resolve(VOLTAGE_TOPIC)} has only {volt.count} '
                         f'messages (needs at least {MIN_SAMPLES})')
    v_time = volt.time_ns.astype(np.int64)
    order = np.argsort(v_time, kind='stable')
    v_time, v_values = v_time[order], volt.values[order]
    keep = np.concatenate(([True], np.diff(v_time) > 0))
    v_time, v_values = v_time[keep], v_values[keep]
    t0 = int(v_time[0])
    times = (v_time - t0) * 1e-9
    times, period = _uniform_grid(times, where)
    notes = []
    steps = np.diff(times)
    if np.max(np.abs(steps - period)) > 0.01 * period:
        n = int(round(times[-1] / period)) + 1
        grid = period * np.arange(n)
        values, _ = _on_grid(grid, times, v_values, period)
        notes.append(f'voltage resampled to a uniform {1 / period:.6g} Hz grid '
                     f'(log times jitter up to {np.max(np.abs(steps - period)) * 1e3:.3g} ms)')
        times, v_values = grid, values
    outputs = {}
    for name, (_, topic) in SIGNALS.items():
        data = rec.get(topic)
        if data is None or data.count == 0:
            continue
        o_time = (data.time_ns.astype(np.int64) - t0) * 1e-9
        ok = np.isfinite(data.values)
        if np.count_nonzero(ok) < MIN_SAMPLES:
            continue
        values, far = _on_grid(times, o_time[ok], data.values[ok], period)
        if far > 0.05 * times.size:
            notes.append(f'{name}: {far} of {times.size} samples interpolated (no sample '
                         f'within half a period)')
        outputs[name] = values
    if not outputs:
        raise InputError(f'{where}: no {FORCE_TOPIC} or {DEFLECTION_TOPIC} topic with data '
                         f'(topics in the bag: {", ".join(sorted(names)) or "none"})')
    finger = None
    fdata = rec.get(FINGER_TOPIC)
    if fdata is not None and fdata.count >= MIN_SAMPLES:
        f_time = (fdata.time_ns.astype(np.int64) - t0) * 1e-9
        finger, _ = _on_grid(times, f_time, fdata.values, period)
    return Recording(t=times - times[0], voltage=v_values, outputs=outputs,
                     finger_position=finger, source=where, notes=notes)
