"""The paper's identification experiments (Section III) on the simulated cantilever."""
import numpy as np
import pytest
import scipy.signal

from piezo_force_control.ident import quadrilateral_slopes
from piezo_force_control.ident.bouc_wen_calibration import calibrate_bouc_wen
from piezo_force_control.physics import (PAPER_A, PAPER_ALPHA_E, PAPER_ALPHA_O, PAPER_B,
                                         PAPER_SP, CantileverPlant)


def free_plant(**overrides):
    params = {'object.preset': 'none'}
    params.update(overrides)
    return CantileverPlant(params)


def test_slow_sine_gives_the_papers_quadrilateral_slopes():
    """Fig. 10: 0.1 Hz sine over the working range (+-50 V), measured with sensor noise."""
    plant = free_plant()
    fs = 1 / plant.sample_period
    t = np.arange(int(2.25 / 0.1 * fs)) / fs
    res = plant.simulate(50.0 * np.sin(2 * np.pi * 0.1 * t))
    keep = t >= 7.5
    fit = quadrilateral_slopes(res.voltage[keep], res.deflection[keep])
    assert fit.alpha_o == pytest.approx(PAPER_ALPHA_O, rel=0.05)
    assert fit.alpha_e == pytest.approx(PAPER_ALPHA_E, rel=0.10)
    assert len(fit.branches) >= 3


def test_weight_test_gives_sp():
    """Fig. 11: electrodes short-circuited (U = 0), 20.72 mN hung at the tip."""
    plant = free_plant()
    n = int(0.2 / plant.sample_period)
    weight = 20.72e-3
    res = plant.simulate(np.zeros(n), tip_force=np.full(n, weight))
    sp = np.mean(res.deflection[-n // 4:]) / weight
    assert sp == pytest.approx(PAPER_SP, rel=0.01)


def test_step_shows_creep_of_the_documented_size():
    """Fig. 7: after a voltage step the output drifts by about 5 % over 60 s (creep terms
    of 2 s and 20 s), most of it after the first second: slow, not part of D(s)."""
    plant = CantileverPlant({'object.preset': 'rigid'})
    fs = 1 / plant.sample_period
    res = plant.simulate(np.full(int(60 * fs), 30.0))
    t = res.t

    def force_at(seconds):
        i = int(seconds * fs)
        return np.mean(res.force[i - 200:i])

    f_early, f_10, f_60 = force_at(0.05), force_at(10.0), force_at(59.99)
    drift = (f_60 - f_early) / f_early
    assert 0.03 < drift < 0.07
    assert (f_10 - f_early) / (f_60 - f_early) > 0.4          # half of it within 10 s
    smooth = np.convolve(res.force_true, np.ones(1000) / 1000, mode='valid')[::1000]
    assert np.all(np.diff(smooth[1:]) > 0)                  # a monotonic drift
    assert t[-1] > 59


def test_free_step_response_matches_D_of_s():
    """Fig. 12: the step response of the free cantilever is alpha_o D(s) with the paper's
    a and b. Exact with hysteresis and creep off; within 1 % with them on."""
    for params, tol in (({'hysteresis.enabled': False, 'creep.enabled': False}, 1e-9),
                        ({}, 0.01)):
        plant = free_plant(**params, **{'deflection_sensor.noise_std': 0.0,
                                        'deflection_sensor.resolution': 0.0})
        fs = 1 / plant.sample_period
        n = int(0.05 * fs)
        res = plant.simulate(np.full(n, 20.0))
        t = res.t
        _, y = scipy.signal.step(([1.0], [PAPER_A, PAPER_B, 1.0]), T=t)
        final = res.deflection_true[-1] / y[-1]
        err = np.max(np.abs(res.deflection_true[1:] - final * y[1:])) / final
        # the sample at t_k reflects the voltage applied at t_0 onward: compare from t_1
        assert err < tol, (params, err)


def test_default_hysteresis_is_the_calibration_result():
    """The defaults in config/cantilever.yaml are what the calibration returns."""
    cal = calibrate_bouc_wen(PAPER_ALPHA_O, PAPER_ALPHA_E)
    defaults = CantileverPlant().params
    assert cal.dp == pytest.approx(defaults['dynamics.dp'], rel=1e-4)
    assert cal.alpha == pytest.approx(defaults['hysteresis.alpha'], rel=1e-4)
    assert cal.alpha_o == pytest.approx(PAPER_ALPHA_O, rel=1e-6)
