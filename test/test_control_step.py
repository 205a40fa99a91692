"""8 mN step on linear models (Eq. 18 and the presets' Eq. 6), sampled at the loop rate,
through the runtime controller; loop-rate warnings; the paper's K and a PI in the same
loop."""
import warnings

import numpy as np
import pytest

from piezo_force_control.control.design import design_controller
from piezo_force_control.control.discretize import LoopRateWarning, check_sampled_loop
from piezo_force_control.control.linear_loop import LinearPlant, run_loop
from piezo_force_control.control.metrics import step_figures
from piezo_force_control.control.nominal import OBJECT_PRESETS, object_model
from piezo_force_control.errors import SynthesisError

MODEL = dict(alpha=502e-9, sp=1.931e-3, a=4.722e-8, b=1.304e-5)
STEP = 0.008           # N
#: the objects the fixed (Eq. 17) design is specified for: the soft preset is 3x below its
#: loop gain (see test_fixed_design_is_slow_on_the_soft_object, and the matched design)
PLANTS = {'nominal': None, 'flexible': OBJECT_PRESETS['flexible'],
          'rigid': OBJECT_PRESETS['rigid']}


def plant(name, alpha=MODEL['alpha']):
    return object_model(alpha, MODEL['sp'], MODEL['a'], MODEL['b'], PLANTS[name])


@pytest.fixture(scope='module')
def designs():
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', LoopRateWarning)
        return {kind: design_controller({'design': kind}) for kind in ('hinf', 'paper', 'pi')}


def runtime_step(design, name, duration=0.1, **kwargs):
    ctrl = design.controller(**kwargs)
    lin = LinearPlant(plant(name), ctrl.dt)
    n = int(round(duration / ctrl.dt))
    t, y, u = run_loop(ctrl, lin, np.full(n, STEP))
    final = STEP * float(np.real(check_sampled_loop(plant(name), design.K_discrete)
                                 .step['final']))
    return t, y, u, step_figures(t, y / STEP, 1.0, final / STEP)


@pytest.mark.parametrize('name', list(PLANTS))
def test_hinf_step_specs(designs, name):
    t, y, u, fig = runtime_step(designs['hinf'], name)
    assert fig['settling_time_s'] <= 0.010
    assert fig['overshoot'] <= 0.01
    assert fig['static_error'] <= 1e-3
    assert np.max(np.abs(u)) < 100.0                 # linear: no saturation
    # the runtime loop equals the LTI analysis of the same sampled loop
    lti = check_sampled_loop(plant(name), designs['hinf'].K_discrete).step
    assert fig['settling_time_s'] == pytest.approx(lti['settling_time_s'], abs=1e-4)
    assert fig['static_error'] == pytest.approx(lti['static_error'], rel=1e-6)


def test_fixed_design_is_slow_on_the_soft_object(designs):
    """Why issue 14 matches the design to the object: sp/(se+sp) = 0.37 on the soft
    preset, so the fixed design's loop gain, and its speed, fall to about a third."""
    PLANTS['soft'] = OBJECT_PRESETS['soft']
    try:
        fig = runtime_step(designs['hinf'], 'soft')[3]
    finally:
        del PLANTS['soft']
    assert fig['settling_time_s'] > 0.015


def test_presets_settle_alike(designs):
    ts = [runtime_step(designs['hinf'], name)[3]['settling_time_s']
          for name in ('flexible', 'rigid')]
    assert max(ts) <= 1.2 * min(ts)


def test_voltage_for_8mN_matches_plant_facts(designs):
    for name, volts in (('rigid', 31.0), ('flexible', 35.0)):
        u = runtime_step(designs['hinf'], name)[2]
        assert u[-1] == pytest.approx(volts, rel=0.03)


@pytest.mark.parametrize('name', ['flexible', 'rigid'])
def test_paper_K_in_the_same_loop(designs, name):
    t, y, u, fig = runtime_step(designs['paper'], name)
    assert designs['paper'].order_implemented == 3
    # the paper reports "nearly 10 ms", no overshoot; its static error is ~0.1 %
    assert fig['settling_time_s'] <= 0.012
    assert fig['overshoot'] <= 0.01
    assert fig['static_error'] <= 1.5e-3


@pytest.mark.parametrize('name', ['flexible', 'rigid'])
def test_pi_in_the_same_loop(designs, name):
    t, y, u, fig = runtime_step(designs['pi'], name, duration=0.2)
    assert fig['overshoot'] <= 0.01
    assert fig['static_error'] <= 1e-6                # a true integrator
    # limited by the resonance: 2-3x slower than the H-infinity loop
    assert 0.015 <= fig['settling_time_s'] <= 0.04


def test_too_low_loop_rate_warns():
    with pytest.warns(LoopRateWarning) as caught:
        d = design_controller({'loop_rate': 1000.0})
    messages = [str(w.message) for w in caught]
    assert any('Nyquist frequency (500 Hz) is below the plant resonance (732 Hz)' in m
               for m in messages)
    assert messages == d.warnings
    assert d.step['overshoot'] > 0.01                # the specs are lost at 1 kHz


def test_controller_poles_beyond_nyquist_warn_with_tustin():
    with pytest.warns(LoopRateWarning, match='beyond the Nyquist frequency'):
        design_controller({'design': 'paper', 'discretization.method': 'tustin'})
    with warnings.catch_warnings():
        warnings.simplefilter('error', LoopRateWarning)     # matched: nothing to say
        design_controller({'design': 'paper'})


def test_unstable_sampled_loop_refused():
    """A tiny effort weight puts the roll-off far beyond Nyquist; at 10 kHz with ZOH the
    sampled loop is unstable: refused, with the reason."""
    with pytest.raises(SynthesisError, match='sampled loop .* unstable'):
        design_controller({'weights.effort': 1e-6, 'discretization.method': 'zoh'},
                          emit_warnings=False)
