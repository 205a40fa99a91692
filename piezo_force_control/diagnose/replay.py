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
    skip_s : float
        Simulate the first ``skip_s`` seconds of the recording but do not score them (a
        burn-in for an unknown initial state: hysteresis memory, a start transient);
        :meth:`scored` is the recording that is compared.
    """

    def __init__(self, model: Mapping[str, Any], recording: Recording,
                 preroll_s: float | None = None, where: str = '', skip_s: float = 0.0):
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
        if self.n_skip:
            self.notes.append(f'first {self.n_skip / self.sample_rate:g} s simulated as a '
                              f'burn-in, not scored')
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
