"""Robustness sweep: alpha_o +- alpha_e x objects from flexible to rigid (Eq. 6)."""
import math
import warnings

import pytest

from piezo_force_control.control.design import design_controller
from piezo_force_control.control.discretize import LoopRateWarning
from piezo_force_control.control.nominal import (OBJECT_PRESETS, interpolate_object,
                                                 object_model)
from piezo_force_control.control.robustness import robustness_sweep

import control as ct


@pytest.fixture(scope='module')
def sweeps():
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', LoopRateWarning)
        out = {}
        for name, given in (('hinf', {}), ('eq23', {'weights.source': 'explicit'}),
                            ('paper', {'design': 'paper'}),
                            ('paper_tustin', {'design': 'paper',
                                              'discretization.method': 'tustin'})):
            d = design_controller(given)
            out[name] = robustness_sweep(d.K_discrete, d.params, 3, 4)
        return out


def test_eq6_model_limits():
    ao, sp, a, b = 502e-9, 1.931e-3, 4.722e-8, 1.304e-5
    flex = object_model(ao, sp, a, b, OBJECT_PRESETS['flexible'])
    # static force = alpha U / (se + sp): 0.885 of the rigid limit for the flexible preset
    assert ct.dcgain(flex) == pytest.approx(ao / (1 / 4000 + sp), rel=1e-12)
    assert ct.dcgain(flex) / (ao / sp) == pytest.approx(0.885, abs=1e-3)
    # contact modes: ~2.1 kHz (flexible), ~10 kHz (rigid)
    for name, hz in (('flexible', 2.1e3), ('rigid', 1.0e4)):
        poles = object_model(ao, sp, a, b, OBJECT_PRESETS[name]).poles()
        assert max(abs(poles)) / (2 * math.pi) == pytest.approx(hz, rel=0.05)
    mid = interpolate_object(0.5)
    assert mid.stiffness == pytest.approx(math.sqrt(4000 * 1e5))


def test_hinf_robust_over_gain_and_stiffness(sweeps):
    sweep = sweeps['hinf']
    assert len(sweep['cases']) == 3 * 5
    assert sweep['all_stable']
    worst = sweep['worst']
    # the spec-derived weights cover the whole set, incl. the soft object at alpha_o - alpha_e
    assert worst['settling_time_s']['value'] <= 0.010
    assert worst['overshoot']['value'] <= 0.01
    assert worst['static_error']['value'] <= 1e-3
    assert worst['gain_margin_db']['value'] >= 6.0
    assert worst['phase_margin_deg']['value'] >= 45.0
    assert sweep['spec_pass'] == 1.0
    assert sweep['presets']['settling_ratio'] <= 1.2
    # the worst static error is the softest object at the low-gain edge
    assert worst['static_error']['alpha'] == pytest.approx(502e-9 - 64e-9)
    assert worst['static_error']['object']['stiffness'] == pytest.approx(4000.0)


def test_eq23_weights_miss_the_specs_at_the_low_gain_edge(sweeps):
    """Why controller.yaml derives its weights from the specs (see weights.py)."""
    sweep = sweeps['eq23']
    assert sweep['all_stable']
    assert sweep['worst']['static_error']['value'] > 1e-3
    assert sweep['spec_pass'] < 1.0


def test_paper_K_needs_matched_discretization(sweeps):
    """The paper's K rolls off beyond Nyquist (1.1e5 rad/s): with Tustin an object whose
    contact mode sits near 5 kHz is destabilized at 10 kHz; pole-zero matching keeps every
    case stable."""
    assert not sweeps['paper_tustin']['all_stable']
    assert sweeps['paper']['all_stable']
    # its static error is ~0.1 % nominal, more on soft objects (Eq. 23's DC bound)
    assert sweeps['paper']['worst']['static_error']['value'] > 1e-3
