"""An independent piezoelectric force cantilever: the proof's reference device.

Written from the paper (Rakotondrabe, Haddab, Lutz, Eq. 1-6 and Section III) and the
literature on piezo actuators, with numpy and scipy only: it imports nothing from
``piezo_force_control``. Where real devices differ from the package's simulator it uses
other laws:

====================  ==========================================================
signal path           law (module)
====================  ==========================================================
DAC                   zero-order hold at the output rate, optional latency
amplifier             saturation, first-order bandwidth, slew limit (acquisition)
hysteresis            Prandtl-Ishlinskii (default) or Bouc-Wen (hysteresis)
creep                 logarithmic (default) or multi-time-scale exponentials (creep)
thermal drift         self-heating: gain ``1 + A theta``, ``tau theta' = U^2/Vref^2 - theta``
mechanics             D(s) = 1/(a s^2 + b s + 1), optional second mode, Eq. 4-6 object
                      with linear or Hertz contact, unilateral (mechanics)
sensors               sensor bandwidth, anti-alias filter, latency, sample-and-hold,
                      noise, quantization (acquisition)
====================  ==========================================================

Continuous time is integrated at ``oversample`` times the output rate (exact ZOH of the
linear parts over each internal step, the nonlinear parts updated per step); outputs are
sampled at t_k just before the voltage u_k is applied. SI units throughout.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .acquisition import Amplifier, Channel
from .creep import LogCreep, MultiExpCreep
from .hysteresis import BoucWen, PrandtlIshlinskii, calibrate_bouc_wen, pi_operator, \
    quadrilateral_slopes
from .mechanics import Mechanics, MicroObject

#: the paper's identified values (Section III)
PAPER = {'alpha_o': 502e-9, 'alpha_e': 64e-9, 'sp': 1.931e-3, 'a': 4.722e-8,
         'b': 1.304e-5}
#: the paper's weight test load (N)
WEIGHT_FORCE = 20.72e-3


@dataclass
class SecondModeSpec:
    """Second bending mode: natural frequency (Hz), damping ratio, static share."""

    frequency: float = 4000.0
    damping: float = 0.01
    weight: float = 0.03


@dataclass
class ThermalSpec:
    """Self-heating gain drift: ``gain = 1 + amplitude * theta`` with
    ``time_constant * theta' = (U / v_ref)^2 - theta`` (theta from 0: a cold device)."""

    amplitude: float = 0.03
    time_constant: float = 20.0
    v_ref: float = 30.0


@dataclass
class DeviceSpec:
    """Everything that defines one reference device (SI units).

    Parameters
    ----------
    alpha_o, alpha_e : float
        Quadrilateral slopes (m/V) of the 0.1 Hz, +-50 V loop the hysteresis is calibrated to.
    sp : float
        Elastic constant (m/N).
    a, b : float
        D(s) parameters (s^2, s).
    hysteresis : {'pi', 'bouc_wen', None}
        Hysteresis law (None: linear, gain alpha_o).
    pi_decay : float
        Decay of the Prandtl-Ishlinskii weight density over the thresholds.
    bw_beta, bw_gamma : float
        Bouc-Wen saturation parameters (1/V) when ``hysteresis='bouc_wen'``.
    creep : {'log', 'multi_exp', None}
        Creep law; ``creep_gamma``, ``creep_t0`` (log), ``creep_gains``, ``creep_taus``.
    calibrate_with_creep : bool
        Correct the hysteresis so that the loop *with* creep has the slopes.
    second_mode : SecondModeSpec or None
    thermal : ThermalSpec or None
    obj : MicroObject or None
        Object in front of the tip (None: free tip).
    input_delay : float
        DAC-to-amplifier latency (s).
    amplifier : Amplifier
    deflection_channel, force_channel : Channel
    force_sees_load : bool
        The force sensor reads the hung weight (as ``-F_ext``, tension) in the weight test.
    sample_rate : float
        Output (DAC and ADC) rate (Hz).
    oversample : int
        Internal steps per output sample.
    seed : int
        Noise seed.
    """

    alpha_o: float = PAPER['alpha_o']
    alpha_e: float = PAPER['alpha_e']
    sp: float = PAPER['sp']
    a: float = PAPER['a']
    b: float = PAPER['b']
    hysteresis: str | None = 'pi'
    pi_decay: float = 0.35
    bw_beta: float = 0.02
    bw_gamma: float = 0.01
    creep: str | None = 'log'
    creep_gamma: float = 0.02
    creep_t0: float = 0.03
    creep_gains: tuple = (0.006, 0.008, 0.01, 0.012)
    creep_taus: tuple = (0.02, 0.5, 5.0, 50.0)
    calibrate_with_creep: bool = True
    second_mode: SecondModeSpec | None = None
    thermal: ThermalSpec | None = None
    obj: MicroObject | None = None
    input_delay: float = 0.0
    amplifier: Amplifier = field(default_factory=Amplifier)
    deflection_channel: Channel = field(
        default_factory=lambda: Channel(noise_std=4e-9, resolution=1e-9))
    force_channel: Channel = field(
        default_factory=lambda: Channel(noise_std=1.5e-6, resolution=1e-7))
    force_sees_load: bool = True
    sample_rate: float = 10000.0
    oversample: int = 10
    seed: int = 0

    def with_(self, **changes) -> 'DeviceSpec':
        """A copy with some fields changed."""
        return replace(self, **changes)


def _compress(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values and repeat counts of the runs of equal consecutive samples."""
    if u.size == 0:
        return u, np.zeros(0, int)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(u) != 0) + 1])
    counts = np.diff(np.concatenate([starts, [u.size]]))
    return u[starts], counts


class ReferenceDevice:
    """The reference cantilever built from a :class:`DeviceSpec`."""

    def __init__(self, spec: DeviceSpec):
        self.spec = spec
        self._hyst_targets = (spec.alpha_o, spec.alpha_e)
        self._build_hysteresis(*self._hyst_targets)
        if spec.calibrate_with_creep and spec.creep and spec.hysteresis:
            self._calibrate_with_creep()

    # --- static map psi -------------------------------------------------------------
    def _build_hysteresis(self, alpha_o: float, alpha_e: float) -> None:
        s = self.spec
        if s.hysteresis == 'pi':
            self.hyst = pi_operator(alpha_o, alpha_e, decay=s.pi_decay)
        elif s.hysteresis == 'bouc_wen':
            self.hyst = calibrate_bouc_wen(alpha_o, alpha_e, beta=s.bw_beta,
                                           beta_over_gamma=s.bw_beta / s.bw_gamma)
        elif s.hysteresis is None:
            self.hyst = None
        else:
            raise ValueError(f'hysteresis: unknown law {s.hysteresis!r}')

    def creep_law(self):
        s = self.spec
        if s.creep == 'log':
            return LogCreep(s.creep_gamma, s.creep_t0)
        if s.creep == 'multi_exp':
            return MultiExpCreep(tuple(s.creep_gains), tuple(s.creep_taus))
        if s.creep is None:
            return None
        raise ValueError(f'creep: unknown law {s.creep!r}')

    def loop_slopes(self, frequency: float = 0.1, amplitude: float = 50.0,
                    cycles: float = 2.25, rate: float = 1000.0):
        """Quadrilateral slopes of the quasi-static loop psi(U) (hysteresis and creep)."""
        t = np.arange(int(cycles / frequency * rate) + 1) / rate
        u = amplitude * np.sin(2 * np.pi * frequency * t)
        psi = self.static_map(u, 1.0 / rate)
        return quadrilateral_slopes(u, psi)

    def _calibrate_with_creep(self) -> None:
        to, te = self._hyst_targets
        for _ in range(3):
            q = self.loop_slopes()
            to *= self.spec.alpha_o / q.alpha_o
            te *= self.spec.alpha_e / q.alpha_e
            self._build_hysteresis(to, te)
        self._hyst_targets = (to, te)

    def hysteresis(self, u: np.ndarray) -> np.ndarray:
        """Hysteretic deflection (m) of the input ``u`` (V), from the virgin state."""
        if self.hyst is None:
            return self.spec.alpha_o * np.asarray(u, float)
        self.hyst.reset()
        if isinstance(self.hyst, BoucWen):
            self.hyst._u_prev = 0.0
        vals, counts = _compress(np.asarray(u, float))
        return np.repeat(self.hyst.apply(vals), counts)

    def static_map(self, u: np.ndarray, period: float) -> np.ndarray:
        """psi = hysteresis + creep (m) of ``u`` (V) sampled every ``period`` s."""
        psi_h = self.hysteresis(u)
        law = self.creep_law()
        return psi_h + (law.apply(psi_h, period) if law else 0.0)

    # --- a recording --------------------------------------------------------------
    def mechanics(self) -> Mechanics:
        s = self.spec
        a, b, w = [s.a], [s.b], [1.0]
        if s.second_mode is not None:
            m2 = s.second_mode
            wn = 2 * math.pi * m2.frequency
            a.append(1.0 / wn ** 2)
            b.append(2 * m2.damping / wn)
            w = [1.0 - m2.weight, m2.weight]
        return Mechanics(s.sp, a, b, w, s.obj)

    def run(self, voltage: np.ndarray, tip_load: np.ndarray | None = None
            ) -> dict[str, np.ndarray]:
        """Record the device under the commanded ``voltage`` (V, one value per output
        sample, held) and ``tip_load`` (N, the hung weight, held).

        Returns
        -------
        dict
            ``t`` (s), ``voltage`` (V, commanded), ``deflection`` (m) and ``force`` (N)
            as measured, ``tip_load`` (N), and the true ``deflection_true``,
            ``force_true``, ``psi`` at the sample times.
        """
        s = self.spec
        u = np.asarray(voltage, float)
        n = u.size
        m = int(s.oversample)
        fs = s.sample_rate
        h = 1.0 / (fs * m)
        rng = np.random.default_rng(s.seed)
        ui = np.repeat(u, m)
        lag = int(round(s.input_delay / h))
        if lag:
            ui = np.concatenate([np.zeros(lag), ui[:-lag]])
        ua = s.amplifier.apply(ui, h)
        psi_h = self.hysteresis(ua)
        law = self.creep_law()
        psi = psi_h.copy()
        if law is not None:
            creep = law.apply(psi_h[::m], 1.0 / fs)
            psi += np.repeat(creep, m)[:psi.size]
        if s.thermal is not None:
            th = s.thermal
            drive = (ua[::m] / th.v_ref) ** 2
            alpha = math.exp(-1.0 / (fs * th.time_constant))
            import scipy.signal
            theta = scipy.signal.lfilter([0.0, 1 - alpha], [1.0, -alpha], drive)
            psi *= np.repeat(1.0 + th.amplitude * theta, m)[:psi.size]
        load = np.zeros(n) if tip_load is None else np.asarray(tip_load, float)
        load_i = np.repeat(load, m)
        mech = self.mechanics().run(psi, h, load_i)
        force_analog = mech['force'] - (load_i if s.force_sees_load else 0.0)
        defl = s.deflection_channel.sample(mech['deflection'], h, m, rng)
        force = s.force_channel.sample(force_analog, h, m, rng)
        return {'t': np.arange(n) / fs, 'voltage': u, 'deflection': defl, 'force': force,
                'tip_load': load, 'deflection_true': mech['deflection'][::m],
                'force_true': mech['force'][::m], 'psi': psi[::m],
                'contact': mech['contact'][::m]}


def draw_device(seed: int, spread: float = 0.3, **overrides) -> DeviceSpec:
    """A device drawn within +-``spread`` of the paper's values (seeded).

    alpha_o, alpha_e, sp, a, b uniformly within +-spread; the hysteresis law's shape
    (Prandtl-Ishlinskii density decay), the logarithmic creep (gamma 0.01-0.03 per
    decade, t0 10-50 ms) drawn too. ``overrides`` replace fields of the spec.
    """
    rng = np.random.default_rng(seed)

    def draw(x):
        return float(x * rng.uniform(1 - spread, 1 + spread))

    spec = DeviceSpec(alpha_o=draw(PAPER['alpha_o']), alpha_e=draw(PAPER['alpha_e']),
                      sp=draw(PAPER['sp']), a=draw(PAPER['a']), b=draw(PAPER['b']),
                      pi_decay=float(rng.uniform(0.2, 0.5)),
                      creep_gamma=float(rng.uniform(0.01, 0.03)),
                      creep_t0=float(rng.uniform(0.01, 0.05)), seed=seed)
    return spec.with_(**overrides) if overrides else spec


def resonance_hz(spec: DeviceSpec) -> float:
    """Natural frequency of the first mode, 1 / (2 pi sqrt(a)) (Hz)."""
    return 1.0 / (2 * math.pi * math.sqrt(spec.a))
