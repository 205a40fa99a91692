"""Discretization at the loop rate and checks of the sampled loop.

Sampling convention (plant facts): the force sample y_k is taken just before u_k is
applied and u_k is held over [t_k, t_k + T) (zero-order hold). The sampled plant is then
the exact ZOH discretization of the continuous plant (strictly proper), and the discrete
controller may have a direct feedthrough (u_k depends on y_k: no algebraic loop).

Controller discretization (:func:`discretize_controller`), default ``matched`` (pole-zero
matching, :func:`matched_discretization`). The H-infinity controller cancels the 732 Hz,
zeta = 0.03 resonance with a notch (zeros at -138 ± 4600j rad/s) and rolls off with a
pole pair near or beyond Nyquist. Measured on the sweep of :mod:`.robustness`
(alpha_o ± alpha_e x flexible..rigid objects) at 10 kHz:

- ``zoh`` misplaces the notch: 6 dB gain margin left for our K, 0.3 dB for the paper's;
- ``tustin`` prewarped at the resonance keeps the notch exact, but folds controller
  poles beyond Nyquist next to z = -1 (a sign-alternating mode): the paper's K (roll-off
  1.1e5 rad/s) then destabilizes objects whose contact mode sits near Nyquist (ke ~ 2e4
  N/m; on the rigid object its alternating first voltages lift the tip off for a
  sample, and it settles); so does our K with a tiny effort weight (1e-6);
- ``matched`` keeps the notch exact, puts poles beyond Nyquist near z = 0 and the zeros
  at infinity at z = -1: every case of the sweep is stable for all of these controllers,
  and our K keeps 30 dB / 87 deg on the nominal plant.

Modes far beyond Nyquist are residualized first (:func:`~.reduction.residualize_fast_modes`).

:func:`loop_rate_warnings` says when the rate is too low: Nyquist below the resonance,
fewer than ``MIN_SAMPLES_PER_RESONANCE`` samples per resonance period, or controller
poles left beyond Nyquist. :func:`check_sampled_loop` computes stability (spectral
radius), gain/phase/modulus margins and the step figures of the sampled loop.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import control as ct
import numpy as np

from .metrics import closed_loop_step
from .reduction import residualize_fast_modes

__all__ = ['LoopRateWarning', 'discretize_controller', 'sampled_plant',
           'check_sampled_loop', 'loop_rate_warnings', 'discretize_design',
           'SampledLoopCheck', 'DiscretizationResult', 'MIN_SAMPLES_PER_RESONANCE']

#: below this many samples per period of the plant resonance the notch is distorted.
MIN_SAMPLES_PER_RESONANCE = 4.0
#: margins below these are reported as warnings.
MIN_GAIN_MARGIN_DB = 6.0
MIN_PHASE_MARGIN_DEG = 30.0


class LoopRateWarning(UserWarning):
    """The loop rate is too low for the plant resonance or the controller's poles."""


def discretize_controller(K: ct.StateSpace, loop_rate: float, method: str = 'matched',
                          prewarp_frequency: float | None = None) -> ct.StateSpace:
    """Discrete controller at ``loop_rate`` (Hz).

    Parameters
    ----------
    method : {'matched', 'tustin', 'zoh'}
    prewarp_frequency : float, optional
        rad/s, Tustin only, must be below Nyquist (ignored otherwise).
    """
    dt = 1.0 / loop_rate
    nyquist = math.pi * loop_rate
    if method == 'tustin':
        warp = prewarp_frequency if (prewarp_frequency and 0 < prewarp_frequency
                                     < 0.95 * nyquist) else None
        Kd = ct.sample_system(ct.ss(K), dt, 'tustin', prewarp_frequency=warp)
    elif method == 'zoh':
        Kd = ct.sample_system(ct.ss(K), dt, 'zoh')
    elif method == 'matched':
        Kd = matched_discretization(ct.ss(K), dt)
    else:
        raise ValueError(f"method must be 'tustin', 'zoh' or 'matched', got {method!r}")
    return ct.ss(Kd.A, Kd.B, Kd.C, Kd.D, dt, inputs='e', outputs='U', name='K_discrete')


def matched_discretization(K: ct.StateSpace, dt: float) -> ct.StateSpace:
    """Pole-zero matching: poles and finite zeros mapped by z = exp(s dt), each zero at
    infinity (relative degree) put at z = -1, gain matched at DC (or, with an integrator,
    at 1e-3 of the Nyquist frequency).

    Unlike Tustin, a pole far beyond Nyquist lands near z = 0 (a fast, dead-beat-like
    mode) instead of next to z = -1 (a sign-alternating mode), and the notch zeros stay
    exactly on the resonance; the zeros at -1 keep the controller's gain at Nyquist
    zero, as Tustin does.
    """
    poles = np.linalg.eigvals(np.asarray(K.A, float)) if K.nstates else np.array([])
    zeros = np.asarray(ct.zeros(K)) if K.nstates else np.array([])
    zeros = zeros[np.isfinite(zeros)]
    zeros = zeros[np.abs(zeros) < 1e12]           # numerically infinite
    zd = np.concatenate([np.exp(zeros * dt), -np.ones(len(poles) - len(zeros))])
    pd = np.exp(poles * dt)
    num = np.real(np.poly(zd)) if len(zd) else np.array([1.0])
    den = np.real(np.poly(pd)) if len(pd) else np.array([1.0])
    if np.all(np.abs(poles) > 1e-12):
        w = 0.0
    else:
        w = 1e-3 * math.pi / dt
    target = np.asarray(K(1j * w)).item()
    zpt = np.exp(1j * w * dt)
    current = np.polyval(num, zpt) / np.polyval(den, zpt)
    gain = abs(target) / abs(current) * (1.0 if np.real(target / current) >= 0 else -1.0)
    return ct.ss(ct.tf(gain * num, den, dt))


def sampled_plant(H: ct.LTI, loop_rate: float) -> ct.StateSpace:
    """Exact ZOH discretization of the continuous plant ``H`` (voltage → force) with the
    sampling convention: y_k is the output just before u_k is applied.

    A biproper H (the Eq. 6 model with an object mass has a feedthrough
    alpha me/(a + sp me)) then sees the previous voltage: the state is augmented with
    u_{k-1}, ``y_k = C x_k + D u_{k-1}``, and the sampled plant stays strictly proper.
    """
    sys = ct.sample_system(ct.ss(H), 1.0 / loop_rate, 'zoh')
    D = float(np.asarray(sys.D).reshape(-1)[0])
    if D == 0.0:
        return sys
    n = sys.nstates
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = sys.A
    B = np.zeros((n + 1, 1))
    B[:n] = sys.B
    B[n, 0] = 1.0
    C = np.zeros((1, n + 1))
    C[0, :n] = np.asarray(sys.C).reshape(-1)
    C[0, n] = D
    return ct.ss(A, B, C, [[0.0]], sys.dt)


@dataclass
class SampledLoopCheck:
    """Stability, margins and step figures of one sampled loop (plant ZOH + discrete K)."""

    stable: bool
    spectral_radius: float
    gain_margin_db: float
    phase_margin_deg: float
    modulus_margin: float
    step: dict[str, Any]

    def as_dict(self) -> dict[str, Any]:
        return {'stable': self.stable, 'spectral_radius': self.spectral_radius,
                'gain_margin_db': self.gain_margin_db,
                'phase_margin_deg': self.phase_margin_deg,
                'modulus_margin': self.modulus_margin, 'step': self.step}


def loop_margins(L: ct.LTI, points: int = 3000) -> tuple[float, float, float]:
    """(gain margin dB, phase margin deg, modulus margin) of the loop ``L`` from its
    frequency response on a dense grid (up to Nyquist for a discrete loop).

    Gain margin: smallest 1/|L| where L crosses the negative real axis inside the unit
    circle (inf if none); phase margin: smallest 180 deg - |arg L| at |L| = 1 (inf if |L|
    never crosses 1); modulus margin: min |1 + L|. Crossings are located by linear
    interpolation between grid points. Not ``control.stability_margins``: it agrees to 1e-4
    dB on the designed loops, but on the high-order sampled loops of the robustness sweep
    it warns and falls back to a coarse frequency grid of its own.
    """
    if L.isdtime(strict=True):
        top = math.pi / float(L.dt)
        w = np.concatenate([np.logspace(-3, math.log10(top), points)[:-1], [top * 0.99999]])
    else:
        w = np.logspace(-3, 8, points)
    resp = np.asarray(L.frequency_response(w).complex).reshape(-1)
    mag = np.abs(resp)
    modulus = float(np.min(np.abs(1.0 + resp)))
    gms = []
    im = resp.imag
    for i in np.nonzero(np.sign(im[:-1]) != np.sign(im[1:]))[0]:
        f = im[i] / (im[i] - im[i + 1]) if im[i] != im[i + 1] else 0.0
        re = resp[i].real + f * (resp[i + 1].real - resp[i].real)
        if re < 0 and -re < 1.0:
            gms.append(-20 * math.log10(-re))
    pms = []
    lm = np.log(np.maximum(mag, 1e-300))
    for i in np.nonzero(np.sign(lm[:-1]) != np.sign(lm[1:]))[0]:
        f = lm[i] / (lm[i] - lm[i + 1])
        z = resp[i] + f * (resp[i + 1] - resp[i])
        pms.append(180.0 - abs(math.degrees(math.atan2(z.imag, z.real))))
    gm = min(gms) if gms else math.inf
    pm = min(pms) if pms else math.inf
    return gm, pm, modulus


def check_sampled_loop(H: ct.LTI, Kd: ct.StateSpace, duration: float = 0.2
                       ) -> SampledLoopCheck:
    """Check the loop ``y = Hd u``, ``u = Kd (r - y)`` at Kd's sample time."""
    Hd = sampled_plant(H, 1.0 / Kd.dt)
    L = Hd * Kd
    T = ct.feedback(L, 1)
    radius = float(np.max(np.abs(T.poles()))) if T.nstates else 0.0
    stable = radius < 1.0
    _, _, step = closed_loop_step(T, duration)
    if stable:
        gm, pm, sm = loop_margins(L)
    else:
        gm, pm, sm = -math.inf, -math.inf, 0.0
    return SampledLoopCheck(stable, radius, gm, pm, sm, step)


def check_continuous_loop(H: ct.LTI, K: ct.StateSpace, duration: float = 0.2,
                          with_step: bool = True) -> SampledLoopCheck:
    """The same figures for the continuous loop (``spectral_radius`` holds the largest
    real part of the closed-loop poles)."""
    L = ct.ss(H) * K
    T = ct.feedback(L, 1)
    worst = float(np.max(T.poles().real)) if T.nstates else -math.inf
    step = closed_loop_step(T, duration)[2] if with_step else {}
    gm, pm, sm = loop_margins(L) if worst < 0 else (-math.inf, -math.inf, 0.0)
    return SampledLoopCheck(worst < 0, worst, gm, pm, sm, step)


def loop_rate_warnings(loop_rate: float, resonance_hz: float,
                       controller_poles: np.ndarray | None = None,
                       method: str = 'tustin') -> list[str]:
    """Reasons why ``loop_rate`` (Hz) is too low, as one-line messages (may be empty).

    Controller poles beyond Nyquist are reported for ``tustin`` and ``zoh`` (``matched``
    maps them safely near z = 0)."""
    out = []
    nyquist_hz = loop_rate / 2.0
    if nyquist_hz <= resonance_hz:
        out.append(f'loop_rate {loop_rate:g} Hz: the Nyquist frequency ({nyquist_hz:g} Hz) '
                   f'is below the plant resonance ({resonance_hz:.0f} Hz): the notch that '
                   f'cancels the resonance cannot be represented; use >= '
                   f'{MIN_SAMPLES_PER_RESONANCE * resonance_hz:.0f} Hz')
    elif loop_rate < MIN_SAMPLES_PER_RESONANCE * resonance_hz:
        out.append(f'loop_rate {loop_rate:g} Hz: fewer than '
                   f'{MIN_SAMPLES_PER_RESONANCE:g} samples per period of the '
                   f'{resonance_hz:.0f} Hz plant resonance (ZOH phase lag '
                   f'{180 * resonance_hz / loop_rate:.0f} deg there); use >= '
                   f'{MIN_SAMPLES_PER_RESONANCE * resonance_hz:.0f} Hz')
    if controller_poles is not None and len(controller_poles) and method != 'matched':
        beyond = np.abs(controller_poles) > math.pi * loop_rate
        if np.any(beyond):
            fastest = float(np.max(np.abs(controller_poles)))
            out.append(f'loop_rate {loop_rate:g} Hz: controller poles up to {fastest:.3g} '
                       f'rad/s lie beyond the Nyquist frequency ({math.pi * loop_rate:.3g} '
                       f'rad/s): {method} folds them next to z = -1; use '
                       f'discretization.method matched, or raise weights.effort or '
                       f'loop_rate')
    return out


@dataclass
class DiscretizationResult:
    """Outcome of :func:`discretize_design`."""

    controller: ct.StateSpace            # discrete, dt = 1/loop_rate
    continuous: ct.StateSpace            # after residualizing the fast modes
    residualized_poles: np.ndarray
    check: SampledLoopCheck              # sampled loop on the nominal plant
    method: str                          # discretization used
    warnings: list[str] = field(default_factory=list)


def discretize_design(K: ct.StateSpace, G: ct.LTI, loop_rate: float,
                      method: str = 'matched', fast_pole_factor: float = 10.0,
                      resonance_hz: float | None = None, emit_warnings: bool = True
                      ) -> DiscretizationResult:
    """Residualize fast modes, discretize, check the sampled loop on ``G``, warn.

    Warnings are both returned (``result.warnings``) and emitted as
    :class:`LoopRateWarning` (``emit_warnings``).
    """
    if not (loop_rate > 0 and math.isfinite(loop_rate)):
        raise ValueError(f'loop_rate must be > 0 Hz, got {loop_rate!r}')
    nyquist = math.pi * loop_rate
    if resonance_hz is None:
        poles = ct.ss(G).poles()
        resonance_hz = float(np.max(np.abs(poles))) / (2 * math.pi) if len(poles) else 0.0
    messages = []
    Kc, removed = residualize_fast_modes(K, fast_pole_factor * nyquist)
    if len(removed):
        w = np.linspace(1.0, nyquist, 400)
        change = np.abs(np.asarray(Kc(1j * w)).reshape(-1) /
                        np.asarray(K(1j * w)).reshape(-1) - 1.0)
        if np.max(change) > 0.05:
            messages.append(f'loop_rate {loop_rate:g} Hz: residualizing the controller poles '
                            f'beyond {fast_pole_factor * nyquist:.3g} rad/s changes K by '
                            f'{100 * np.max(change):.0f} % below Nyquist; raise '
                            f'weights.effort or loop_rate')
    messages += loop_rate_warnings(loop_rate, resonance_hz, Kc.poles(), method)
    Kd = discretize_controller(Kc, loop_rate, method, 2 * math.pi * resonance_hz)
    check = check_sampled_loop(G, Kd)
    if not check.stable:
        messages.append(f'loop_rate {loop_rate:g} Hz: the sampled loop on the nominal plant '
                        f'is unstable (spectral radius {check.spectral_radius:.4f})')
    else:
        # blame the loop rate only when sampling pushed the margins below the thresholds
        cont = check_continuous_loop(G, Kc, with_step=False)
        low_gm = (check.gain_margin_db < MIN_GAIN_MARGIN_DB
                  and check.gain_margin_db < cont.gain_margin_db - 1.0)
        low_pm = (check.phase_margin_deg < MIN_PHASE_MARGIN_DEG
                  and check.phase_margin_deg < cont.phase_margin_deg - 10.0)
        if low_gm or low_pm:
            messages.append(f'loop_rate {loop_rate:g} Hz: sampling lowers the margins to '
                            f'{check.gain_margin_db:.1f} dB / '
                            f'{check.phase_margin_deg:.0f} deg (continuous: '
                            f'{cont.gain_margin_db:.1f} dB / {cont.phase_margin_deg:.0f} '
                            f'deg)')
    if emit_warnings:
        for message in messages:
            warnings.warn(message, LoopRateWarning, stacklevel=2)
    return DiscretizationResult(Kd, Kc, removed, check, method, messages)
