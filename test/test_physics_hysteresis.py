"""The kernel's two hysteresis laws: Prandtl-Ishlinskii against the independent reference
device's play operators (proof/, which imports nothing of the package's physics), exact
for any voltage sequence; the defaults of both laws describe the same loop."""
import numpy as np
import pytest

from piezo_force_control.physics import CantileverPlant
from piezo_force_control.physics.hysteresis import DEFAULT_THRESHOLDS
from proof.hysteresis import PrandtlIshlinskii

QUASI_STATIC = {'sample_rate': 1000.0, 'creep.enabled': False, 'object.preset': 'none',
                'force_sensor.noise_std': 0.0, 'deflection_sensor.noise_std': 0.0}


def _psi(voltage, **params):
    """The static deflection psi (m) the kernel holds over each period of ``voltage``."""
    return CantileverPlant({**QUASI_STATIC, **params}).simulate(voltage).psi


def test_play_operators_equal_an_independent_prandtl_ishlinskii():
    """A random walk with jumps and many reversals (minor loops nested in major ones):
    psi = dp ((1 - sum w) U + sum w_i F_ri[U]) of the reference's play operators, to
    rounding. The kernel's sample k holds the voltage of period k - 1."""
    rng = np.random.default_rng(3)
    u = np.cumsum(rng.normal(0.0, 2.0, 4000))
    u[1000:] += 40.0                                  # a 40 V jump in one sample
    u = np.clip(u, -90.0, 90.0)                       # within the amplifier's limits
    thresholds, weights, dp = [3.0, 9.0, 17.0, 30.0, 44.0], [0.05, 0.1, 0.02, 0.08, 0.03], 1e-7
    psi = _psi(u, **{'hysteresis.law': 'prandtl_ishlinskii', 'dynamics.dp': dp,
                     'hysteresis.play_thresholds': thresholds,
                     'hysteresis.play_weights': weights})
    ref = PrandtlIshlinskii(np.r_[0.0, thresholds],
                            dp * np.r_[1.0 - sum(weights), weights]).apply(u)
    assert np.max(np.abs(psi[1:] - ref[:-1])) <= 1e-12 * np.max(np.abs(ref))
    assert np.max(np.abs(psi[1:] - dp * u[:-1])) > 0.05 * np.max(np.abs(ref))  # a loop


def test_play_operators_are_rate_independent():
    """The same voltage path (straight between its reversals) at two rates gives the
    same psi at the same voltages."""
    rng = np.random.default_rng(5)
    fast = np.r_[0.0, np.clip(np.cumsum(rng.normal(0.0, 8.0, 400)), -90.0, 90.0)]
    slow = np.interp(np.arange(10 * 400 + 1) / 10.0, np.arange(401), fast)
    params = {'hysteresis.law': 'prandtl_ishlinskii'}
    psi_slow = _psi(slow, **params)[1::10]        # psi[k + 1] holds the voltage u[k]
    psi_fast = _psi(fast, **params)[1:]
    assert np.max(np.abs(psi_fast - psi_slow)) <= 1e-12 * np.max(np.abs(psi_slow))


def test_the_default_play_weights_follow_the_default_bouc_wen_loop():
    """The documented defaults: the play operators follow the 0.1 Hz, +-50 V Bouc-Wen
    loop to 99.8 % NRMSE (after its first cycle), and both loops are as wide."""
    t = np.arange(0.0, 30.0, 1e-3)
    u = 50.0 * np.sin(2 * np.pi * 0.1 * t)
    bw = _psi(u)
    pi = _psi(u, **{'hysteresis.law': 'prandtl_ishlinskii'})
    sel = t > 10.0
    fit = 1 - np.linalg.norm(bw[sel] - pi[sel]) / np.linalg.norm(bw[sel] - bw[sel].mean())
    assert fit >= 0.998
    at_zero = sel & (np.abs(u) < 0.5)
    width = lambda psi: np.ptp(psi[at_zero])
    assert width(pi) == pytest.approx(width(bw), rel=0.05)
    assert len(DEFAULT_THRESHOLDS) == 8 and max(DEFAULT_THRESHOLDS) < 50.0
