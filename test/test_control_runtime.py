"""The runtime controller: limits, anti-windup, bumpless swap, invalid samples, speed
paths (numba and pure Python give the same numbers)."""
import threading
import warnings

import numpy as np
import pytest

from piezo_force_control.control.design import design_controller
from piezo_force_control.control.discretize import LoopRateWarning
from piezo_force_control.control.linear_loop import LinearPlant, run_loop
from piezo_force_control.control.metrics import step_figures
from piezo_force_control.control.nominal import OBJECT_PRESETS, object_model
from piezo_force_control.control.runtime import ForceController, bumpless_state

RIGID = object_model(502e-9, 1.931e-3, 4.722e-8, 1.304e-5, OBJECT_PRESETS['rigid'])
FLEXIBLE = object_model(502e-9, 1.931e-3, 4.722e-8, 1.304e-5, OBJECT_PRESETS['flexible'])


@pytest.fixture(scope='module')
def designs():
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', LoopRateWarning)
        return {'hinf': design_controller({}),
                'slow': design_controller({'specs.response_time': 0.02}),
                'paper': design_controller({'design': 'paper'}),
                'pi': design_controller({'design': 'pi'})}


def hold_then_swap(design, new, plant, swap_at=500, n=1500, naive=False):
    ctrl = design.controller()
    lin = LinearPlant(plant, ctrl.dt)

    def hook(k):
        if k == swap_at:
            if naive:          # what a swap without state initialization does
                ctrl._m, ctrl._M = new._m, new._m.M
                ctrl._x = np.zeros(2 * new.order)
            else:
                ctrl.swap(new)
    return run_loop(ctrl, lin, np.full(n, 0.008), on_sample=hook), ctrl


@pytest.mark.parametrize('target', ['slow', 'paper', 'pi'])
@pytest.mark.parametrize('plant', [RIGID, FLEXIBLE], ids=['rigid', 'flexible'])
def test_bumpless_swap_during_hold(designs, target, plant):
    (t, y, u), ctrl = hold_then_swap(designs['hinf'], designs[target].controller(name=target),
                                   plant)
    assert ctrl.swaps == 1 and ctrl.name == target
    jumps = np.abs(np.diff(u))
    assert jumps[499] < 1e-6                       # the swap sample: no voltage jump
    assert np.max(jumps[499:520]) < 1e-3           # nor right after it
    assert np.max(np.abs(y[500:700] - y[500])) < 1e-5     # force: < 10 uN (0.1 %)
    # without the initialization the voltage would jump by the whole holding voltage
    (t, y2, u2), _ = hold_then_swap(designs['hinf'], designs[target].controller(), plant,
                                    naive=True)
    assert np.abs(np.diff(u2))[499] > 20.0


def test_swap_from_another_thread_and_dt_check(designs):
    ctrl = designs['hinf'].controller()
    lin = LinearPlant(RIGID, ctrl.dt)
    run_loop(ctrl, lin, np.full(300, 0.008))
    before = ctrl.voltage
    th = threading.Thread(target=ctrl.swap, args=(designs['slow'].controller(),))
    th.start()
    th.join()
    assert ctrl.swap_pending
    v = ctrl.step(lin.measure(), 0.008)
    assert not ctrl.swap_pending
    assert abs(v - before) < 0.05
    other_rate = design_controller({'loop_rate': 20000.0})
    with pytest.raises(ValueError, match='dt'):
        ctrl.swap(other_rate.controller())
    ctrl.swap(other_rate.controller(), allow_rate_change=True)
    ctrl.step(lin.measure(), 0.008)
    assert ctrl.dt == pytest.approx(5e-5)


def test_antiwindup_recovers_without_overshoot(designs):
    """Unreachable 40 mN (saturated at 100 V) for 50 ms, then 8 mN."""
    ref = np.concatenate([np.full(500, 0.040), np.full(1500, 0.008)])
    out = {}
    for aw in (True, False):
        ctrl = designs['hinf'].controller(antiwindup=aw, max_force=0.05)
        t, y, u = run_loop(ctrl, LinearPlant(RIGID, ctrl.dt), ref)
        assert np.max(u) == pytest.approx(100.0) and np.min(u) >= -100.0
        out[aw] = step_figures(t[500:], y[500:] / 0.008)
        out[aw]['undershoot'] = max(0.0, 1.0 - np.min(y[500:]) / y[-1])
    assert out[True]['undershoot'] <= 0.01
    assert out[True]['settling_time_s'] <= 0.015
    assert out[True]['static_error'] <= 1e-3
    # the same loop without anti-windup stays at the limit ~4x longer (wound-up state)
    assert out[False]['settling_time_s'] > 3 * out[True]['settling_time_s']


def test_pi_antiwindup(designs):
    ref = np.concatenate([np.full(500, 0.040), np.full(3000, 0.008)])
    ctrl = designs['pi'].controller(max_force=0.05)
    t, y, u = run_loop(ctrl, LinearPlant(RIGID, ctrl.dt), ref)
    fig = step_figures(t[500:], y[500:] / 0.008)
    assert np.min(y[500:]) >= 0.008 * 0.99
    assert fig['settling_time_s'] < 0.05


def test_limits_and_max_force(designs):
    ctrl = designs['hinf'].controller(max_force=0.005, voltage_max=30.0)
    t, y, u = run_loop(ctrl, LinearPlant(RIGID, ctrl.dt), np.full(1000, 0.008))
    assert ctrl.reference == 0.005 and ctrl.reference_clamped
    assert y[-1] == pytest.approx(0.005, rel=2e-3)          # clamped reference reached
    assert np.max(u) <= 30.0
    ctrl.step(0.0, -0.001)
    assert ctrl.reference == 0.0                            # an object cannot pull
    with pytest.raises(ValueError):
        ctrl.set_limits(10.0, -10.0, 0.0, 0.01)


def test_invalid_samples_hold_and_resume(designs):
    ctrl = designs['hinf'].controller()
    lin = LinearPlant(RIGID, ctrl.dt)
    run_loop(ctrl, lin, np.full(400, 0.008))
    held = ctrl.voltage
    state = ctrl.state
    assert ctrl.step(float('nan'), 0.008) == held           # hold the last voltage
    assert ctrl.invalid_samples == 1 and ctrl.holding
    assert np.array_equal(ctrl.state, state)                # NaN never enters the state
    for _ in range(20):                                      # sensor lost: safe voltage
        lin.step(ctrl.hold())
    assert ctrl.voltage == 0.0
    # valid samples again: resume from the held (safe) voltage, no jump
    v = ctrl.step(lin.measure(), 0.008)
    assert abs(v - 0.0) < 1e-9
    t, y, u = run_loop(ctrl, lin, np.full(1500, 0.008))
    assert np.max(np.abs(np.diff(u))) < 5.0
    assert y[-1] == pytest.approx(0.008, rel=1e-3)
    # a non-finite reference keeps the last one
    ctrl.step(lin.measure(), float('inf'))
    assert ctrl.reference == 0.008


def test_reset_starts_from_a_voltage(designs):
    ctrl = designs['hinf'].controller()
    ctrl.reset(voltage=25.0)
    assert ctrl.step(0.0, 0.0) == pytest.approx(25.0)
    ctrl.reset(voltage=None)
    assert np.all(ctrl.state == 0.0)


def test_bumpless_state_solves_constraint():
    A = np.array([[1.0]])                     # integrator (PI): A - I singular
    x = bumpless_state(A, np.array([1.0]), np.array([2.0]), 0.5, 0.1, 7.0)
    assert 2.0 * x[0] + 0.5 * 0.1 == pytest.approx(7.0)


def test_backends_agree_and_round_trip(designs):
    ref = np.concatenate([np.full(300, 0.04), np.full(300, 0.008)])
    outs = []
    for backend in ('numba', 'python'):
        ctrl = designs['hinf'].controller(backend=backend, max_force=0.05)
        outs.append(run_loop(ctrl, LinearPlant(RIGID, ctrl.dt), ref)[2])
    assert np.allclose(outs[0], outs[1], rtol=0, atol=1e-9)
    ctrl = designs['hinf'].controller()
    clone = ForceController.from_dict(ctrl.to_dict())
    for y in (0.0, 0.001, 0.004):
        assert clone.step(y, 0.008) == ctrl.step(y, 0.008)


def test_rejects_bad_controllers():
    with pytest.raises(ValueError, match='unstable'):
        ForceController([[1.5]], [1.0], [1.0], 0.0, 1e-4)
    with pytest.raises(ValueError, match='finite'):
        ForceController([[0.5]], [np.nan], [1.0], 0.0, 1e-4)
    with pytest.raises(ValueError, match='dt'):
        ForceController([[0.5]], [1.0], [1.0], 0.0, 0.0)
