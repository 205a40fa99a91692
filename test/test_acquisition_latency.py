"""The acquisition's sub-sample latency (``acquisition.latency``): the kernel samples the
state at t_k - latency exactly, and ``identify`` takes it from the step fit only when its
interval excludes zero (issue 13)."""
import numpy as np
import pytest

from piezo_force_control.errors import InputError
from piezo_force_control.ident.dynamics_model import DynamicsFit
from piezo_force_control.ident.identify import acquisition_latency
from piezo_force_control.ident.result import Estimate
from piezo_force_control.physics import CantileverPlant

QUIET = {'creep.enabled': False, 'deflection_sensor.noise_std': 0.0,
         'deflection_sensor.resolution': 0.0, 'force_sensor.noise_std': 0.0,
         'force_sensor.resolution': 0.0}


@pytest.mark.parametrize('preset', ['none', 'flexible'])
def test_latency_is_the_state_a_fraction_of_a_period_earlier(preset):
    """At 10 kHz with a 30 us latency, the samples are those of the same plant run at
    100 kHz (same voltage staircase) three fine steps before t_k: free tip and pressed."""
    rng = np.random.default_rng(3)
    u = np.repeat(rng.uniform(5.0, 30.0, 60), 20)        # stays in contact when pressed
    extra = {'object.preset': preset}
    if preset != 'none':
        extra['object.touch_substeps'] = 1
    coarse = CantileverPlant({**QUIET, **extra, 'acquisition.latency': 30e-6}).simulate(u)
    fine = CantileverPlant({**QUIET, **extra, 'sample_rate': 1e5}).simulate(np.repeat(u, 10))
    plain = CantileverPlant({**QUIET, **extra}).simulate(u)
    for sig in ('deflection', 'force') if preset != 'none' else ('deflection',):
        late = getattr(fine, sig)[np.arange(1, u.size) * 10 - 3]
        got = getattr(coarse, sig)[1:]
        scale = float(np.std(getattr(plain, sig)))
        assert np.max(np.abs(got - late)) < 1e-9 * scale, sig
        # and it is not the un-delayed signal (the comparison has teeth)
        assert np.max(np.abs(getattr(plain, sig)[1:] - late)) > 1e-2 * scale, sig
    # the true signals are not delayed
    assert np.array_equal(coarse.deflection_true, plain.deflection_true)


def test_latency_zero_changes_nothing_and_a_period_is_refused():
    u = np.linspace(0.0, 20.0, 300)
    a = CantileverPlant({'seed': 4}).simulate(u)
    b = CantileverPlant({'seed': 4, 'acquisition.latency': 0.0}).simulate(u)
    assert np.array_equal(a.deflection, b.deflection) and np.array_equal(a.force, b.force)
    with pytest.raises(InputError, match='acquisition.latency'):
        CantileverPlant({'acquisition.latency': 1e-4})


def _step_fit(delay_samples, se_samples, method='step'):
    return DynamicsFit(Estimate('a', 4e-8, 1e-10, 's^2'), Estimate('b', 1e-5, 1e-7, 's'),
                       method, delay=delay_samples * 1e-4,
                       details={'delay_samples': delay_samples,
                                'delay_se_samples': se_samples})


def test_identify_takes_a_latency_only_where_the_step_fit_shows_one():
    got = acquisition_latency(_step_fit(0.16, 0.01), 1e-4)
    assert got.ok and got.value == pytest.approx(16e-6) and got.uncertainty == \
        pytest.approx(1e-6)
    # interval includes zero: none
    assert not acquisition_latency(_step_fit(0.02, 0.015), 1e-4).ok
    # significant but too small to change any fit (under 1 % of a period): none
    assert 'below 1 %' in acquisition_latency(_step_fit(0.005, 1e-4), 1e-4).reason
    # a period or more is a transport delay, not the acquisition's
    assert 'transport delay' in acquisition_latency(_step_fit(3.2, 0.05), 1e-4).reason
    # no step fit (a frequency-response fit), no latency
    assert not acquisition_latency(_step_fit(0.16, 0.01, method='frf'), 1e-4).ok
