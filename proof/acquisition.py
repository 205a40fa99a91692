"""The device's drive and acquisition chains, as a real rig has them.

- :class:`Amplifier`: voltage amplifier with saturation, first-order bandwidth and a slew
  rate limit, acting on the DAC's zero-order-hold staircase at the internal rate;
- :class:`Channel`: one sensor channel: optional sensor low-pass (the sensor's own
  dynamics), an analog anti-alias filter (Butterworth), a transport latency, then
  sample-and-hold at the output rate, white noise and quantization.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal


def analog_filter(x: np.ndarray, b: np.ndarray, a: np.ndarray, h: float) -> np.ndarray:
    """Continuous filter ``b(s)/a(s)`` on ``x`` held over steps ``h`` (exact ZOH), from rest
    at the first value (the signal's steady state)."""
    bd, ad, _ = scipy.signal.cont2discrete((b, a), h, method='zoh')
    bd = np.atleast_1d(np.squeeze(bd))
    zi = scipy.signal.lfilter_zi(bd, ad) * x[0] if x.size else None
    y, _ = scipy.signal.lfilter(bd, ad, x, zi=zi)
    return y


@dataclass
class Amplifier:
    """Voltage amplifier.

    Parameters
    ----------
    v_min, v_max : float
        Output limits (V).
    bandwidth : float or None
        First-order -3 dB bandwidth (Hz); None: ideal.
    slew_rate : float or None
        Largest output rate of change (V/s); None: unlimited.
    """

    v_min: float = -150.0
    v_max: float = 150.0
    bandwidth: float | None = None
    slew_rate: float | None = None

    def apply(self, u: np.ndarray, h: float) -> np.ndarray:
        """Output (V) for the input ``u`` (V) at internal steps ``h`` (s)."""
        y = np.clip(np.asarray(u, float), self.v_min, self.v_max)
        if self.bandwidth:
            wc = 2 * np.pi * self.bandwidth
            y = analog_filter(y, np.array([wc]), np.array([1.0, wc]), h)
        if self.slew_rate:
            step = self.slew_rate * h
            d = np.diff(y)
            if np.any(np.abs(d) > step):
                out = np.empty_like(y)
                prev = y[0]
                out[0] = prev
                yl = y.tolist()
                for k in range(1, y.size):
                    dv = yl[k] - prev
                    if dv > step:
                        dv = step
                    elif dv < -step:
                        dv = -step
                    prev += dv
                    out[k] = prev
                y = out
        return y


@dataclass
class Channel:
    """One sensor channel.

    Parameters
    ----------
    noise_std : float
        White noise at the ADC (signal units).
    resolution : float
        Quantization step (signal units, 0: none).
    anti_alias : float or None
        Cut-off (Hz) of the 2nd-order Butterworth anti-alias filter; None: none.
    sensor_bandwidth : float or None
        First-order bandwidth (Hz) of the sensor itself; None: ideal.
    latency : float
        Transport delay of the chain (s), any value (rounded to the internal step).
    """

    noise_std: float = 0.0
    resolution: float = 0.0
    anti_alias: float | None = 20000.0
    sensor_bandwidth: float | None = None
    latency: float = 0.0

    def sample(self, x: np.ndarray, h: float, m: int, rng: np.random.Generator
               ) -> np.ndarray:
        """Samples every ``m`` internal steps of the analog signal ``x`` (steps ``h``)."""
        y = np.asarray(x, float)
        if self.sensor_bandwidth:
            wc = 2 * np.pi * self.sensor_bandwidth
            y = analog_filter(y, np.array([wc]), np.array([1.0, wc]), h)
        if self.anti_alias:
            b, a = scipy.signal.butter(2, 2 * np.pi * self.anti_alias, analog=True)
            y = analog_filter(y, b, a, h)
        lag = int(round(self.latency / h))
        if lag:
            y = np.concatenate([np.full(lag, y[0]), y[:-lag]])
        s = y[::m].copy()
        if self.noise_std:
            s += rng.normal(0.0, self.noise_std, s.size)
        if self.resolution:
            s = np.round(s / self.resolution) * self.resolution
        return s
