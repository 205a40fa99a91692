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


@pytest.mark.parametrize('bandwidth', [5.0, 30.0, 100.0, 400.0])
def test_antiwindup_gain_matches_scipy_place_poles(designs, bandwidth):
    """The numpy-only Ackermann placement the controller node starts with equals scipy's
    ``place_poles`` (an independent, robust algorithm) on every design kind, and on
    random stable one-output systems up to order 6."""
    import math

    from scipy.signal import place_poles

    from piezo_force_control.control.runtime import antiwindup_gain

    def reference(A, C, dt):
        eig = np.linalg.eigvals(A)
        slow = np.abs(eig) > math.exp(-2 * math.pi * bandwidth * dt)
        if not slow.any():
            return np.zeros(A.shape[0])
        target = eig.astype(complex)
        target[slow] = np.exp(-2 * math.pi * bandwidth * 1.5 ** np.arange(slow.sum()) * dt)
        return np.asarray(place_poles(A.T, C.reshape(-1, 1), target).gain_matrix).ravel()

    systems = [(np.asarray(d.K_discrete.A, float), np.asarray(d.K_discrete.C, float).ravel(),
                float(d.K_discrete.dt)) for d in designs.values()]
    rng = np.random.default_rng(3)
    for n in (2, 3, 4, 6):
        poles = rng.uniform(0.2, 0.999, n)
        V = rng.normal(size=(n, n))
        systems.append((V @ np.diag(poles) @ np.linalg.inv(V), rng.normal(size=n), 1e-4))
    checked = 0
    for A, C, dt in systems:
        if A.shape[0] < 2:
            continue
        ours, theirs = antiwindup_gain(A, C, dt, bandwidth), reference(A, C, dt)
        assert np.allclose(ours, theirs, rtol=1e-7, atol=1e-12 * max(1, np.abs(theirs).max())), (
            A.shape, ours, theirs)
        checked += 1
    assert checked >= 6


def test_cached_design_is_the_same_design_without_python_control(tmp_path):
    """A design found in the cache has the matrices the first run designed, and loading it
    imports neither python-control nor scipy.signal (a fresh interpreter); a changed
    parameter is a miss."""
    import subprocess
    import sys

    from piezo_force_control.control.design_cache import cached_design
    first = cached_design({}, cache_dir=str(tmp_path))
    again = cached_design({}, cache_dir=str(tmp_path))
    assert not first.from_cache and again.from_cache
    assert np.array_equal(first.A, again.A) and first.D == again.D
    other = cached_design({'specs.response_time': 0.02}, cache_dir=str(tmp_path))
    assert not other.from_cache and not np.array_equal(other.A, first.A)
    probe = ('import sys\n'
             'from piezo_force_control.control.design_cache import cached_design\n'
             f'd = cached_design({{}}, cache_dir={str(tmp_path)!r})\n'
             'c = d.controller()\n'
             'print(d.from_cache, "control" in sys.modules, "scipy.signal" in sys.modules,'
             ' repr(float(c.step(0.0, 0.008))))\n')
    out = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    assert out[:3] == ['True', 'False', 'False'], out
    assert float(out[3]) == float(first.controller().step(0.0, 0.008))
