"""Replay a recording's input through the simulator, noise-free.

:class:`Replay` holds the model's parameters (a ``cantilever`` params file, flat) adapted
to the recording: the recording's sample rate, sensor noise and quantization switched off
(the prediction is the model's expected measurement), and an optional pre-roll that holds
the first voltage so that a recording that does not start at rest starts settled. Every
prediction, the baseline's and each candidate's, is one run of the same kernel
(:meth:`~piezo_force_control.physics.CantileverPlant.simulate`), so the augmented model
that is reported is exactly the one that was scored.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..errors import InputError
from ..physics import CantileverPlant
from ..recording import Recording

#: fewest samples a diagnosis compares
MIN_SAMPLES = 200

#: replay overrides: the prediction is noise-free
NOISE_FREE = {'force_sensor.noise_std': 0.0, 'force_sensor.resolution': 0.0,
              'deflection_sensor.noise_std': 0.0, 'deflection_sensor.resolution': 0.0}


@dataclass
class Prediction:
    """The model's noise-free outputs on the recording's grid.

    ``outputs`` holds the measured signals (``force`` N, ``deflection`` m, after sensor
    dynamics); ``force_true``/``deflection_true`` are before the sensors; ``psi`` (m) is
    the static piezo deflection held over the period before each sample.
    """

    outputs: dict[str, np.ndarray]
    force_true: np.ndarray
    deflection_true: np.ndarray
    in_contact: np.ndarray
    psi: np.ndarray

    def __getitem__(self, name: str) -> np.ndarray:
        return self.outputs[name]


def full_params(model: Mapping[str, Any], where: str = '') -> dict[str, Any]:
    """Every plant parameter in effect for ``model`` (defaults filled in, validated)."""
    return CantileverPlant(dict(model), where=where).params


def require_diagnosable(recording: Recording) -> None:
    """InputError unless ``recording`` can be diagnosed: at least :data:`MIN_SAMPLES`
    samples, a measured output, and every sample finite (a recording loaded with holes
    longer than the loader's ``max_gap`` has NaN there: cut them out or re-record)."""
    where = recording.source or 'recording'
    n = len(recording)
    if n < MIN_SAMPLES:
        raise InputError(f'{where}: only {n} samples (the diagnosis needs at least '
                         f'{MIN_SAMPLES})')
    if not recording.outputs:
        raise InputError(f'{where}: no measured output (needs force and/or deflection)')
    for name, values in {'voltage': recording.voltage, **recording.outputs}.items():
        bad = np.count_nonzero(~np.isfinite(values))
        if bad:
            raise InputError(f'{where}: {name} has non-finite samples ({bad} of {n}: holes '
                             f'in the recording)')


#: a leading rest: the voltage within this share of its range of its first value
REST_TOLERANCE = 1e-3
#: a jump: at least this share of the range in one sample ...
JUMP_SHARE = 0.02
#: ... into an excitation that does not hold (moves over this share of the range in
#: ``HOLD_S``)
HOLD_SHARE = 0.005
#: s, the hold a step command keeps (every step test here holds 0.3 s or more)
HOLD_S = 0.02
#: the extremes count as reached within this share of the range
EXTREME_SHARE = 0.02
#: a burn-in longer than this share of the recording is cut to the rest alone
MAX_BURN_IN_SHARE = 0.5


def find_burn_in(u: np.ndarray, sample_rate: float) -> tuple[float, str]:
    """The burn-in (s) a recording's own voltage shows, and why (``(0.0, '')`` if none).

    A recording that starts at rest and then jumps into an excitation that is not a held
    step (a sine started mid-swing, as a DAQ run started by hand records it) has an
    unknown initial state: the hysteresis memory of whatever ran before, a drift of the
    rest. The burn-in runs until the voltage, after the jump, has passed both its maximum
    and its minimum (each within :data:`EXTREME_SHARE` of the range): a rate-independent
    hysteresis has then forgotten its initial state (the wiping-out property of
    Preisach-type loops) and the rest's drift has passed too. If that takes more than
    :data:`MAX_BURN_IN_SHARE` of the recording, only the rest is the burn-in. A held step
    (a creep or step test) is not a burn-in: its start is the experiment.
    """
    u = np.asarray(u, dtype=float)
    n = u.size
    span = float(np.ptp(u))
    if n < 4 or span <= 0:
        return 0.0, ''
    moved = np.flatnonzero(np.abs(u - u[0]) > REST_TOLERANCE * span)
    if not moved.size:
        return 0.0, ''
    i = int(moved[0])
    if i < max(2, int(0.01 * n)):
        return 0.0, ''
    jump = float(u[i] - u[i - 1])
    hold = max(2, int(round(HOLD_S * sample_rate)))
    if abs(jump) < JUMP_SHARE * span or np.ptp(u[i:i + hold]) <= HOLD_SHARE * span:
        return 0.0, ''
    after = u[i:]
    hi, lo = float(after.max()), float(after.min())
    at_hi = np.flatnonzero(after >= hi - EXTREME_SHARE * span)
    at_lo = np.flatnonzero(after <= lo + EXTREME_SHARE * span)
    end = i + int(max(at_hi[0], at_lo[0])) + 1
    rest_s = i / sample_rate
    if end - i > MAX_BURN_IN_SHARE * n or end >= n - MIN_SAMPLES:
        return rest_s, (f'at rest for {rest_s:.4g} s, then the voltage jumps by '
                        f'{jump:+.4g} V into an excitation that is not a held step: the '
                        f'rest is a burn-in')
    seconds = end / sample_rate
    return seconds, (f'at rest for {rest_s:.4g} s, then the voltage jumps by {jump:+.4g} V '
                     f'into an excitation that is not a held step (an unknown initial '
                     f'state): the first {seconds:.4g} s, until the voltage has passed its '
                     f'maximum and minimum (which wipes out a hysteresis memory), are a '
                     f'burn-in')


class Replay:
    """The model, ready to replay one recording.

    Parameters
    ----------
    model : mapping
        Flat plant parameters (a params file's ``cantilever`` section; node-only entries
        are ignored).
    recording : Recording
        Gives the input and the sample rate.
    preroll_s : float, optional
        Hold the first voltage this long (s) before the recording starts. Default: none if
        the recording starts near 0 V, else 2 s (enough for the transient and most creep).
    skip_s : float or None
        Simulate the first ``skip_s`` seconds of the recording but do not score them (a
        burn-in for an unknown initial state: hysteresis memory, a start transient);
        :meth:`scored` is the recording that is compared. None: the burn-in the
        recording shows (:func:`find_burn_in`), said in :attr:`notes`.
    """

    def __init__(self, model: Mapping[str, Any], recording: Recording,
                 preroll_s: float | None = None, where: str = '',
                 skip_s: float | None = 0.0):
        from ..physics.plant import NODE_SPECS
        require_diagnosable(recording)
        node_only = {s.name for s in NODE_SPECS}
        plant_params = {k: v for k, v in dict(model).items() if k not in node_only}
        self.model = full_params(plant_params, where)
        self.sample_rate = recording.sample_rate
        self.base = dict(self.model)
        self.base.update(NOISE_FREE)
        self.base['sample_rate'] = float(self.sample_rate)
        self.notes: list[str] = []
        model_rate = float(self.model['sample_rate'])
        if abs(model_rate - self.sample_rate) > 1e-6 * model_rate:
            self.notes.append(f'model sample_rate {model_rate:g} Hz replayed at the '
                              f'recording\'s {self.sample_rate:.6g} Hz')
        u = recording.voltage
        if preroll_s is None:
            span = max(float(np.ptp(u)), 1e-12)
            preroll_s = 0.0 if abs(u[0]) <= 0.01 * span else 2.0
        if preroll_s < 0:
            raise InputError(f'preroll: must be >= 0 s, got {preroll_s}')
        found = ''
        if skip_s is None:
            skip_s, found = find_burn_in(u, self.sample_rate)
        if skip_s < 0:
            raise InputError(f'skip: must be >= 0 s, got {skip_s}')
        n_hold = int(round(preroll_s * self.sample_rate))
        self.n_skip = int(round(skip_s * self.sample_rate))
        if u.size - self.n_skip < MIN_SAMPLES:
            raise InputError(f'skip: {skip_s:g} s leaves {max(u.size - self.n_skip, 0)} of '
                             f'{u.size} samples (needs {MIN_SAMPLES})')
        if n_hold:
            self.notes.append(f'{n_hold / self.sample_rate:g} s pre-roll at the first '
                              f'voltage ({u[0]:.4g} V)')
        if found:
            self.notes.append(f'burn-in found from the recording: {found}, simulated, not '
                              f'scored (--skip overrides)')
        elif self.n_skip:
            self.notes.append(f'first {self.n_skip / self.sample_rate:g} s simulated as a '
                              f'burn-in, not scored')
        #: the burn-in found from the recording ('' when none or given)
        self.burn_in_found = found
        self.voltage = np.concatenate((np.full(n_hold, u[0]), u))
        finger = recording.get('finger_position')
        self.finger = (None if finger is None
                       else np.concatenate((np.full(n_hold, finger[0]), finger)))
        #: simulated samples before the first scored one (pre-roll and burn-in)
        self.n_pre = n_hold + self.n_skip
        self.n = u.size - self.n_skip

    def scored(self, recording: Recording) -> Recording:
        """The part of ``recording`` that is compared (after the burn-in)."""
        return recording.part(self.n_skip) if self.n_skip else recording

    def params_with(self, changes: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Replay parameters with ``changes`` applied (noise stays off)."""
        params = dict(self.base)
        params.update(changes or {})
        params.update(NOISE_FREE)
        params['sample_rate'] = float(self.sample_rate)
        return params

    def run(self, changes: Mapping[str, Any] | None = None) -> Prediction:
        """Simulate the recording's input with ``changes`` to the model."""
        plant = CantileverPlant(self.params_with(changes), seed=0)
        res = plant.simulate(self.voltage, finger_position=self.finger)
        k = self.n_pre
        return Prediction(outputs={'force': res.force[k:], 'deflection': res.deflection[k:]},
                          force_true=res.force_true[k:], deflection_true=res.deflection_true[k:],
                          in_contact=np.asarray(res.in_contact[k:], dtype=bool),
                          psi=res.psi[k:])

    def model_with(self, changes: Mapping[str, Any]) -> dict[str, Any]:
        """The model's own parameters (noise as in the file) with ``changes`` applied."""
        params = dict(self.model)
        params.update(changes)
        return params
