"""Position control of the gripper's finger: feedforward + integral action + resonance notch.

The finger is a piezo cantilever like the force cantilever (Eq. 1-4): tip position
``q = alpha D(s) U - sp D(s) F`` with ``D(s) = 1/(a s^2 + b s + 1)`` (732 Hz, zeta 0.03,
a resonance peak of 16.7 = +24 dB) and the object's reaction ``F`` as a load. The loop::

    m_k = M(z) r_k          (the nominal response to the feedforward: N(z) D(z), m)
    e_k = m_k - y_k                                         (y: measured tip position, m)
    v_k = r_k / alpha_o + c_l F_k / alpha_o + x_k + ki T e_k    (feedforwards + integral, V)
    u_k = clamp(N(z) v_k, voltage_min, voltage_max)         (notch, limits)
    x_{k+1} = x_k + ki T e_k    unless saturated and e_k pushes further (anti-windup)

The integrator acts on the deviation from the reference model ``M(z) = N(z) D(z)`` (the
notch and the exact ZOH model D(z), unit DC gain): on the nominal finger the
feedforward alone follows the reference and the integral action stays quiet, so a
reference step does not wind it up during the transient (plain ``r - y``: 22 %
overshoot on a 5 um step, measured); what it removes is the model error (hysteresis,
creep, load).

``N(s) = (a s^2 + b s + 1) / (a s^2 + 2 zeta_n sqrt(a) s + 1)`` (bilinear, prewarped at
the resonance) replaces the lightly damped resonance of the nominal model by a
well-damped pair (``zeta_n`` = 1), so the loop is ``L = ki alpha_o / (s (a s^2 + 2
zeta_n sqrt(a) s + 1))``: an integrator with its crossover at ``ki alpha_o`` rad/s.

Why this structure
    A plain integral controller has to keep the +24 dB resonance below 0 dB: a crossover
    of at most ~14 Hz for a 10 dB gain margin, so what the feedforwards leave (hysteresis,
    creep) would be removed in ~10 ms, as slowly as the force loop acts, and the two loops
    would fight. With the notch, the default crossover of 100 Hz removes it in ~1.6 ms.
    The feedforward ``r/alpha_o`` moves the finger along a reference ramp without waiting
    for the integrator; through the notch it does not ring the resonance.

Load feedforward
    The finger is as compliant as the force cantilever (sp = 1.931 um/mN): squeezing
    8 mN bends it back by 15 um. Left to the integrator, the finger yields during the
    force step and then pushes back, and the force overshoots (4-6 % measured, both
    presets, 100 Hz crossover). The gripper measures the force anyway, so the load's
    deflection is compensated directly: ``c_l F_k / alpha_o`` volts with ``c_l`` the
    finger's compliance (``load_compliance``); the load and this voltage reach the tip
    through the same D(s), so below the resonance they cancel and the finger behaves as
    the fixed jaw of the paper's experiment. Its errors (up to ~18 % with the hysteresis,
    a wrong ``c_l``) are what the integrator removes. The caller switches it on only
    while the force loop regulates (:meth:`piezo_force_control.sim.gripper.Finger.step`).

Tuning and margins (defaults, nominal model, 10 kHz, :meth:`PositionLoop.margins`):
crossover 98 Hz (7.4x below the resonance), phase margin 75 deg, gain margin 23 dB;
over the piezo gain's uncertainty alpha_o +- alpha_e (+-12.7 %) the crossover moves by
the same fraction (86-110 Hz) and the margins stay at 73-77 deg / 22-24 dB; a resonance
10 % below (above) the model's still leaves 14 (19) dB. ``notch_damping`` 1 makes the
reference model critically damped (no overshoot on a step). Without the notch, keep the
crossover below ~14 Hz (10 dB on the bare +24 dB resonance).

No rclpy here: the ``finger`` node and the in-process gripper run this class.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from ..errors import InputError
from ..params import ParamSpec, non_negative, positive, resolve_params

__all__ = ['PositionLoop', 'position_loop_parameter_specs', 'PREFIX']

PREFIX = 'position_loop.'


def _damping(value: Any) -> str | None:
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        return 'must be finite'
    return None if 0.05 <= value <= 2.0 else 'must be within [0.05, 2]'


def _unit_interval(value) -> str | None:
    return None if 0.0 <= value <= 1.0 else f'must be within [0, 1], got {value}'


def position_loop_parameter_specs() -> list[ParamSpec]:
    """The position loop's parameters (``position_loop.*`` in ``config/finger.yaml``)."""
    p = PREFIX
    return [
        ParamSpec(p + 'crossover', 100.0, 'Hz', 'loop crossover ki alpha_o / (2 pi); keep '
                  'well below the resonance (1/(2 pi sqrt(a)))', (positive,)),
        ParamSpec(p + 'alpha_o', 5.02e-7, 'm/V', 'nominal piezo gain (feedforward r/alpha_o '
                  'and the integral gain)', (positive,)),
        ParamSpec(p + 'model.a', 4.722e-8, 's^2', 'nominal D(s) inertial parameter '
                  '(notch frequency 1/(2 pi sqrt(a)))', (positive,)),
        ParamSpec(p + 'model.b', 1.304e-5, 's', 'nominal D(s) viscous parameter (notch '
                  'zeros)', (positive,)),
        ParamSpec(p + 'notch_damping', 1.0, '', 'damping ratio the notch gives the '
                  'resonance (poles of N(s); 1: a step without overshoot)', (_damping,)),
        ParamSpec(p + 'notch', True, '', 'notch on the resonance (false: plain integral '
                  'action; then keep the crossover below ~14 Hz)'),
        ParamSpec(p + 'feedforward', True, '', 'feedforward r/alpha_o'),
        ParamSpec(p + 'load_compliance', 1.931e-3, 'm/N', 'load feedforward: the tip load '
                  'F (the force sensor) bends the finger back by load_compliance F, so '
                  'load_compliance F / alpha_o volts are added (0: off; the finger\'s sp)',
                  (non_negative,)),
        ParamSpec(p + 'squeeze_integral_gain', 0.3, '', 'share of the integral action kept '
                  'while the force loop squeezes (the load feedforward then holds the '
                  'finger): at 1 the finger\'s integrator and the force loop pull on a stiff '
                  'object together and the tips ring at ~25 Hz (0.85 % force overshoot on the '
                  'rigid object, in-process); 0.3: 0.28 %, the finger drifting up to 0.7 um '
                  'in the first 60 ms of the hold; at 0 it drifts on', (_unit_interval,)),
        ParamSpec(p + 'squeeze_ramp_time', 0.0, 's', 'time over which the integral action '
                  'returns to its full gain after the squeeze began (0: it stays at '
                  'squeeze_integral_gain while squeezing; measured, any return within ~50 ms '
                  'brings the rigid object\'s ringing back)', (non_negative,)),
        ParamSpec(p + 'antiwindup', True, '', 'stop integrating while the voltage is '
                  'clamped and the error pushes further'),
        ParamSpec(p + 'voltage_min', -100.0, 'V', 'lowest finger voltage'),
        ParamSpec(p + 'voltage_max', 100.0, 'V', 'highest finger voltage'),
    ]


def _zoh_biquad(a: float, b: float, dt: float):
    """Exact ZOH discretization of 1/(a s^2 + b s + 1) as (0, b1, b2, a1, a2).

    The matrix exponential of the companion realization (what
    ``scipy.signal.cont2discrete(..., method='zoh')`` does, without importing
    scipy.signal: 1.5 s of every finger start measured), then its transfer function:
    ``H(z) = (b_d1 z + d12 b_d2 - d22 b_d1) / (z^2 - tr(A_d) z + det(A_d))``."""
    import scipy.linalg
    M = np.zeros((3, 3))
    M[0, 1] = 1.0
    M[1, 0], M[1, 1], M[1, 2] = -1.0 / a, -b / a, 1.0 / a
    E = scipy.linalg.expm(M * dt)
    (d11, d12), (d21, d22) = E[:2, :2]
    bd1, bd2 = E[0, 2], E[1, 2]
    return (0.0, float(bd1), float(d12 * bd2 - d22 * bd1), float(-(d11 + d22)),
            float(d11 * d22 - d12 * d21))


def _bilinear_biquad(num, den, dt: float, prewarp: float):
    """Discrete biquad (b0, b1, b2, a1, a2) of ``num(s)/den(s)`` (2nd order, highest power
    first) by the bilinear transform prewarped at ``prewarp`` rad/s."""
    K = prewarp / math.tan(prewarp * dt / 2.0)
    n2, n1, n0 = num
    d2, d1, d0 = den
    B0, B1, B2 = n2 * K * K + n1 * K + n0, 2.0 * (n0 - n2 * K * K), n2 * K * K - n1 * K + n0
    A0, A1, A2 = d2 * K * K + d1 * K + d0, 2.0 * (d0 - d2 * K * K), d2 * K * K - d1 * K + d0
    return B0 / A0, B1 / A0, B2 / A0, A1 / A0, A2 / A0


class PositionLoop:
    """Discrete position controller of the finger (see the module docstring).

    Parameters
    ----------
    dt : float
        Sample period, s.
    params : mapping, optional
        ``position_loop.*`` parameters (flat, dotted; missing ones take defaults).
    where : str
        Prefix of error messages.

    Raises
    ------
    InputError
        A bad parameter, or a crossover at or above a quarter of the resonance frequency
        (with the notch) or of the 10 dB-margin limit (without).
    """

    def __init__(self, dt: float, params: Mapping[str, Any] | None = None, where: str = ''):
        given = {k: v for k, v in (params or {}).items() if k.startswith(PREFIX)}
        self.params = resolve_params(position_loop_parameter_specs(), given, where)
        p = {k[len(PREFIX):]: v for k, v in self.params.items()}
        prefix = f'{where}: ' if where else ''
        if not (dt > 0 and math.isfinite(dt)):
            raise InputError(f'{prefix}sample period must be > 0, got {dt!r}')
        if p['voltage_max'] <= p['voltage_min']:
            raise InputError(f'{prefix}{PREFIX}voltage_max: must be > voltage_min, got '
                             f'{p["voltage_max"]!r}')
        self.dt = float(dt)
        self.alpha_o = p['alpha_o']
        self.a, self.b = p['model.a'], p['model.b']
        self.omega_n = 1.0 / math.sqrt(self.a)
        zeta = self.b / (2.0 * math.sqrt(self.a))
        f_res = self.omega_n / (2 * math.pi)
        limit = f_res / 4.0 if p['notch'] else f_res * 0.316 * 2 * zeta
        if p['crossover'] >= limit:
            raise InputError(f'{prefix}{PREFIX}crossover: must be < {limit:.3g} Hz (resonance '
                             f'{f_res:.0f} Hz{"" if p["notch"] else ", no notch"}), got '
                             f'{p["crossover"]!r}')
        if self.omega_n * self.dt >= 0.5 * math.pi:
            raise InputError(f'{prefix}{PREFIX}model.a: resonance {f_res:.0f} Hz too close to '
                             f'the Nyquist frequency {0.5 / dt:.0f} Hz')
        self.crossover_hz = p['crossover']
        self.ki = 2.0 * math.pi * self.crossover_hz / self.alpha_o       # V / (m s)
        self._kit = self.ki * self.dt
        self._ff = 1.0 / self.alpha_o if p['feedforward'] else 0.0
        self._fl = p['load_compliance'] / self.alpha_o                  # V / N
        self.squeeze_integral_gain = p['squeeze_integral_gain']
        self._squeeze_ramp = int(round(p['squeeze_ramp_time'] / self.dt))
        self.voltage_min, self.voltage_max = p['voltage_min'], p['voltage_max']
        self.antiwindup = p['antiwindup']
        self.notch = p['notch']
        if self.notch:
            zn = p['notch_damping']
            self._bq = _bilinear_biquad((self.a, self.b, 1.0),
                                        (self.a, 2.0 * zn * math.sqrt(self.a), 1.0),
                                        self.dt, self.omega_n)
        else:
            self._bq = (1.0, 0.0, 0.0, 0.0, 0.0)
        self._dz = _zoh_biquad(self.a, self.b, self.dt)
        self.reset()

    # --- state ----------------------------------------------------------------------
    def reset(self) -> None:
        """Zero integrator and filter state."""
        self.integral = 0.0          # x_k, V
        self._s1 = 0.0               # notch on the command
        self._s2 = 0.0
        self._m = [0.0, 0.0, 0.0, 0.0]   # reference model: notch, then D(z)
        self.model_position = 0.0    # m_k, m
        self.voltage = 0.0           # last output, V
        self.saturated = False
        self.saturated_samples = 0

    def engage_load_feedforward(self, load: float) -> None:
        """Bumpless start of the load feedforward with the load ``load`` (N) already on
        the tip: the integral action, which has been compensating it, gives up the
        feedforward's share, so the voltage does not jump. (Without: the compensation
        counted twice, the finger lunged by sp F, and a 0.25 mN press on the rigid object
        rose to 0.33 mN at a 0.2 mN set-point's step, measured.)"""
        if load - load == 0.0:
            self.integral -= self._fl * load

    def integral_gain_squeezing(self, samples: int) -> float:
        """The integral action's share ``samples`` samples after the squeeze began (0: not
        squeezing, 1): ``squeeze_integral_gain``, ramped to 1 over ``squeeze_ramp_time``."""
        if samples <= 0:
            return 1.0
        g0, ramp = self.squeeze_integral_gain, self._squeeze_ramp
        if ramp <= 0:
            return g0
        return g0 + (1.0 - g0) * samples / ramp if samples < ramp else 1.0

    def step(self, position_measured: float, reference: float, load: float = 0.0,
             integral_gain: float = 1.0) -> float:
        """One sample: measured tip position y_k (m), reference r_k (m) and the tip load
        F_k (N, pushing the finger back) -> voltage (V).

        ``integral_gain`` scales the integral action (0 freezes it). A non-finite
        measurement or reference holds the last voltage (state untouched); a non-finite
        load is taken as 0.
        """
        y = position_measured
        r = reference
        if not (y - y == 0.0 and r - r == 0.0):
            return self.voltage
        if not load - load == 0.0:
            load = 0.0
        b0, b1, b2, a1, a2 = self._bq
        m = self._m
        _, d1, d2, c1, c2 = self._dz
        ym = m[2]                                  # D(z) is strictly proper: past only
        w = b0 * r + m[0]
        m[0] = b1 * r - a1 * w + m[1]
        m[1] = b2 * r - a2 * w
        m[2] = d1 * w - c1 * ym + m[3]
        m[3] = d2 * w - c2 * ym
        self.model_position = ym
        e = ym - y
        inc = self._kit * integral_gain * e
        v = self._ff * r + self._fl * load + self.integral + inc
        u_lin = b0 * v + self._s1
        self._s1 = b1 * v - a1 * u_lin + self._s2
        self._s2 = b2 * v - a2 * u_lin
        u = u_lin
        if u < self.voltage_min:
            u = self.voltage_min
        elif u > self.voltage_max:
            u = self.voltage_max
        sat = u != u_lin
        if not (sat and self.antiwindup and (inc > 0.0) == (u_lin > u)):
            self.integral += inc
        if sat:
            self.saturated_samples += 1
        self.saturated = sat
        self.voltage = u
        return u

    # --- analysis -------------------------------------------------------------------
    def frequency_response(self, frequencies_hz, gain_scale: float = 1.0,
                           resonance_scale: float = 1.0) -> np.ndarray:
        """Open-loop L(e^{jwT}) = K(z) P(z) at ``frequencies_hz`` (P: the nominal model's
        exact ZOH discretization, its gain times ``gain_scale``, its resonance frequency
        times ``resonance_scale``)."""
        _, p1, p2, q1, q2 = _zoh_biquad(self.a / resonance_scale ** 2,
                                        self.b / resonance_scale, self.dt)
        z = np.exp(1j * 2 * np.pi * np.asarray(frequencies_hz, float) * self.dt)
        P = self.alpha_o * gain_scale * (p1 / z + p2 / z ** 2) / (1.0 + q1 / z + q2 / z ** 2)
        b0, b1, b2, a1, a2 = self._bq
        N = (b0 + b1 / z + b2 / z ** 2) / (1.0 + a1 / z + a2 / z ** 2)
        I = self._kit / (1.0 - 1.0 / z)          # backward-Euler integrator (+ e term)
        return N * I * P

    def margins(self, gain_scale: float = 1.0, resonance_scale: float = 1.0) -> dict:
        """Crossover (Hz), phase margin (deg) and gain margin (dB) of the sampled loop on
        the nominal model (scaled as in :meth:`frequency_response`)."""
        f = np.logspace(-1, math.log10(0.4999 / self.dt), 20000)
        L = self.frequency_response(f, gain_scale, resonance_scale)
        mag = np.abs(L)
        phase = np.unwrap(np.angle(L))
        above = np.nonzero(mag >= 1.0)[0]
        i = int(above[-1]) if above.size else 0
        crossover = float(f[i])
        pm = float(180.0 + np.degrees(phase[i]))
        cross180 = np.nonzero(np.diff(np.sign(phase + np.pi)) != 0)[0]
        gm = min((float(-20 * np.log10(mag[j])) for j in cross180), default=math.inf)
        f_res = self.omega_n / (2 * math.pi)
        band = (f > 0.5 * f_res) & (f < 2.0 * f_res)
        peak = float(20 * np.log10(mag[band].max())) if np.any(band) else -math.inf
        return {'crossover_hz': crossover, 'phase_margin_deg': pm, 'gain_margin_db': gm,
                'resonance_peak_db': peak}
