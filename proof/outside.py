"""Effects outside the diagnosis vocabulary, as real rigs have them (numpy and scipy only).

Each acts on a recording the reference device made (:func:`proof.recordings.record`)
and adds to the measured deflection what the voltage does not drive, so that no block
of ``piezo_force_control.diagnose`` can explain it and the right verdict is
``unexplained``, located where the effect lives:

- ``floor_vibration``: the table shakes the base: band-limited random motion
  (``band`` Hz, 2nd-order Butterworth band-pass of white noise);
- ``cross_talk``: a neighbouring actuator driven by its own multisine (tones between
  those of the test's) moves the measured point through the same kind of resonance:
  another input, as on the fine-steering mirror;
- ``mains_pickup``: the sensor cable picks up the mains: 50 Hz and its third harmonic
  with a slowly wandering amplitude.

The size is ``share`` of the deflection's RMS during the test part.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import signal as sps

#: the effects outside the vocabulary, and the band (Hz) each one lives in
OUTSIDE = {'floor_vibration': (15.0, 60.0), 'cross_talk': (20.0, 900.0),
           'mains_pickup': (45.0, 155.0)}


def _disturbance(kind: str, n: int, fs: float, rng: np.random.Generator,
                 a: float, b: float) -> np.ndarray:
    t = np.arange(n) / fs
    if kind == 'floor_vibration':
        lo, hi = OUTSIDE[kind]
        num, den = sps.butter(2, [lo / (fs / 2), hi / (fs / 2)], 'band')
        return sps.lfilter(num, den, rng.standard_normal(n))
    if kind == 'cross_talk':
        tones = (22.0, 47.0, 90.0, 180.0, 370.0, 820.0)
        v = sum(f ** -0.3 * np.sin(2 * math.pi * f * t + rng.uniform(0, 2 * math.pi))
                for f in tones)
        # through a second-order resonance like the device's own (a, b: s^2, s)
        num, den = sps.cont2discrete(([1.0], [a, b, 1.0]), 1.0 / fs, method='zoh')[:2]
        return sps.lfilter(np.squeeze(num), den, v)
    if kind == 'mains_pickup':
        wander = 1.0 + 0.2 * np.sin(2 * math.pi * 0.3 * t + rng.uniform(0, 2 * math.pi))
        return wander * (np.sin(2 * math.pi * 50.0 * t + rng.uniform(0, 2 * math.pi))
                         + 0.4 * np.sin(2 * math.pi * 150.0 * t + rng.uniform(0, 2 * math.pi)))
    raise ValueError(f'unknown outside-vocabulary effect {kind!r}')


def apply(kind: str, signals: dict, share: float, seed: int, a: float, b: float,
          test_mask: np.ndarray | None = None) -> dict:
    """``signals`` (from :func:`proof.recordings.record`) with the effect ``kind`` added
    to the deflection at ``share`` of its RMS (over ``test_mask``, default all); ``a``,
    ``b`` the device's D(s) coefficients (s^2, s) for ``cross_talk``."""
    out = dict(signals)
    y = np.asarray(signals['deflection'], float)
    fs = 1.0 / float(signals['t'][1] - signals['t'][0])
    rng = np.random.default_rng(40_000 + seed)
    d = _disturbance(kind, y.size, fs, rng, a, b)
    m = np.ones(y.size, bool) if test_mask is None else test_mask
    d = d * share * float(np.std(y[m])) / max(float(np.std(d[m])), 1e-300)
    out['deflection'] = y + d
    return out


__all__ = ['OUTSIDE', 'apply']
