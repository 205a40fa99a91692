"""Weights of Eq. 23: the paper's values, the derivation from the specs, validation."""
import math

import numpy as np
import pytest

from piezo_force_control.control.parameters import resolve_controller_params
from piezo_force_control.control.weights import LeadLag, Weights, validate_weight
from piezo_force_control.errors import InputError

import control as ct


def test_paper_weights_match_eq23():
    w = Weights.paper()
    s = 1j * np.array([0.0, 1.0, 100.0, 1e4])
    inv_w1 = 1e-3 * (3 * s + 1) / (3e-3 * s + 1)
    inv_w1w2 = 1e-2 * (0.1 * s + 1) / (1e-3 * s + 1)
    assert np.allclose(np.asarray(w.W1()(s)).ravel(), 1 / inv_w1, rtol=1e-12)
    assert np.allclose(np.asarray(w.W1W2()(s)).ravel(), 1 / inv_w1w2, rtol=1e-12)
    # W2 = (W1 W2)/W1 multiplied out exactly, order 2
    w2 = np.asarray(w.W2()(s)).ravel()
    assert np.allclose(w2, inv_w1 / inv_w1w2, rtol=1e-12)
    assert len(w.W2().poles()) == 2
    # |S| may reach 1 at high frequency (no overshoot), 1e-3 at DC (static error)
    assert w.w1_inv.hf_gain == pytest.approx(1.0)
    assert w.w1_inv.gain == pytest.approx(1e-3)


def test_specs_reproduce_eq23_up_to_rounding():
    # k_min = 1 (no uncertainty), margin 1.1: tau = 10 ms/(1.1 ln 20) = 3.03 ms vs 3 ms
    w = Weights.from_specs(0.01, 1e-3, 160.0, 1e-2, 1.0, gain_min=1.0, design_margin=1.1)
    assert w.w1_inv.pole_time == pytest.approx(3e-3, rel=0.02)
    assert w.w1_inv.hf_gain == pytest.approx(1.0)
    assert w.w1_inv.gain == pytest.approx(1e-3 / 1.1)
    # 160 Hz -> 1/(2 pi 160) = 0.995 ms (the paper rounds to 1 ms), HF level 1
    assert w.w1w2_inv.pole_time == pytest.approx(1e-3, rel=0.01)
    assert w.w1w2_inv.zero_time == pytest.approx(0.1, rel=0.01)
    assert w.w1w2_inv.gain == pytest.approx(1e-2)
    assert w.source == 'specs'


def test_specs_tighten_with_gain_uncertainty():
    k_min = 1 - 64e-9 / 502e-9
    w = Weights.from_specs(0.01, 1e-3, 160.0, gain_min=k_min, design_margin=1.0)
    # a first-order loop slowed by k_min still settles (5 %) within 10 ms
    assert math.log(20) * w.w1_inv.pole_time / k_min == pytest.approx(0.01)
    assert w.w1_inv.gain / k_min == pytest.approx(1e-3)


def test_default_params_derive_from_specs():
    p = resolve_controller_params({})
    w = Weights.from_params(p)
    assert w.source == 'specs'
    p = resolve_controller_params({'weights.source': 'explicit'})
    w = Weights.from_params(p)
    assert (w.w1_inv, w.w1w2_inv) == (Weights.paper().w1_inv, Weights.paper().w1w2_inv)


@pytest.mark.parametrize('lead_lag, field', [
    (LeadLag(-1e-3, 3.0, 3e-3), 'gain'),
    (LeadLag(1e-3, -3.0, 3e-3), 'zero_time'),      # right-half-plane zero
    (LeadLag(1e-3, 3.0, -3e-3), 'pole_time'),      # unstable pole
    (LeadLag(1e-3, 3.0, 0.0), 'pole_time'),        # improper inverse
    (LeadLag(1e-3, math.nan, 3e-3), 'zero_time'),
])
def test_bad_lead_lag_refused(lead_lag, field):
    w = Weights(lead_lag, Weights.paper().w1w2_inv, 1e-4)
    with pytest.raises(InputError, match=rf'weights\.w1_inv\.{field}:'):
        w.validate()


def test_bad_effort_refused():
    with pytest.raises(InputError, match=r'weights\.effort: must be > 0'):
        Weights(Weights.paper().w1_inv, Weights.paper().w1w2_inv, 0.0).validate()


@pytest.mark.parametrize('tf, reason', [
    (ct.tf([1.0, 1.0], [1.0, -2.0]), 'stable'),
    (ct.tf([1.0, -1.0], [1.0, 2.0]), 'minimum phase'),
    (ct.tf([1.0, 1.0, 1.0], [1.0, 2.0]), 'biproper'),
    (ct.tf([1.0], [1.0, 2.0]), 'biproper'),
    (ct.tf([1.0, 1.0], [1.0, 0.0]), 'stable'),       # integrator: imaginary-axis pole
])
def test_validate_weight(tf, reason):
    with pytest.raises(InputError, match=reason):
        validate_weight(tf, 'W1')
    validate_weight(ct.tf([3.0, 1.0], [3e-3, 1.0]), 'W1')


@pytest.mark.parametrize('given, message', [
    ({'weights.effort': -1.0}, r'^ctrl\.yaml: weights\.effort: must be > 0'),
    ({'weights.w1_inv.zero_time': 0.0}, r'weights\.w1_inv\.zero_time: must be > 0 when'),
    ({'specs.static_error': 2.0}, r'specs\.static_error: must be < 1'),
    ({'specs.rejection_hf_gain': 1e-3}, r'specs\.rejection_hf_gain: must be > rejection_dc'),
    ({'weights.source': 'magic'}, r'weights\.source: must be one of'),
])
def test_params_errors_name_the_field(given, message):
    with pytest.raises(InputError, match=message) as info:
        p = resolve_controller_params(given, 'ctrl.yaml')
        Weights.from_params(p, 'ctrl.yaml')
    assert '\n' not in str(info.value)
