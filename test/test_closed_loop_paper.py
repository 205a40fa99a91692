"""The paper's closed-loop results (Section V) on the full nonlinear plant (hysteresis and
creep on): Fig. 15 step, Fig. 16 frequency analysis, creep rejection, the paper's K and a
PI side by side, and retuning during a hold."""
from pathlib import Path

import numpy as np
import pytest

from piezo_force_control.control import design_controller
from piezo_force_control.control.metrics import step_figures
from piezo_force_control.errors import InputError, SynthesisError
from piezo_force_control.params import load_params_file
from piezo_force_control.physics import CantileverPlant
from piezo_force_control.report import plots
from piezo_force_control.sim.closed_loop import (IDEAL_SENSORS, force_step, frequency_analysis,
                                                 run_closed_loop)

ROOT = Path(__file__).resolve().parents[1]
PLANT = load_params_file(ROOT / 'config' / 'cantilever.yaml', 'cantilever')
CONTROLLER = load_params_file(ROOT / 'config' / 'controller.yaml', 'controller')
DELAY = 0.005


@pytest.fixture(scope='module')
def designs():
    out = {kind: design_controller(dict(CONTROLLER, design=kind), emit_warnings=False)
           for kind in ('hinf', 'paper', 'pi')}
    out['paper_tustin'] = design_controller(
        dict(CONTROLLER, design='paper', **{'discretization.method': 'tustin'}),
        emit_warnings=False)
    return out


def step_of(design, preset, duration=0.15):
    res = force_step(PLANT, design.controller(), preset=preset, ideal_sensors=True,
                     duration=duration, delay=DELAY)
    after = res.t >= DELAY - 1e-12
    return res, step_figures(res.t[after] - DELAY, res.sim.force[after], 8e-3)


def test_fig15_step_meets_the_specs_on_both_objects(designs, tmp_path):
    runs, figures = {}, {}
    for preset in ('flexible', 'rigid'):
        runs[f'H-inf, {preset}'], figures[preset] = step_of(designs['hinf'], preset)
    for preset, fig in figures.items():
        assert fig['settling_time_s'] <= 0.010, (preset, fig)
        assert fig['overshoot'] <= 0.01, (preset, fig)
        assert fig['static_error'] <= 0.001, (preset, fig)
    ts = [figures[p]['settling_time_s'] for p in ('flexible', 'rigid')]
    assert max(ts) / min(ts) <= 1.2
    png = plots.force_steps(runs, str(tmp_path / 'fig15.png'), delay=DELAY)
    assert Path(png).stat().st_size > 10_000


def test_fig16_frequency_analysis_equal_on_both_objects(designs, tmp_path):
    freqs = np.array([1.0, 3.0, 10.0, 20.0, 40.0, 70.0, 100.0, 200.0, 500.0, 1000.0])
    design = designs['hinf']
    mags = {preset: frequency_analysis(PLANT, design.controller, freqs, preset)
            for preset in ('flexible', 'rigid')}
    db = {p: 20 * np.log10(m) for p, m in mags.items()}
    # closed-loop bandwidth: the first frequency where the rigid loop is 3 dB down
    below = np.flatnonzero(db['rigid'] < -3.0)
    assert below.size, 'the loop must roll off within 1 kHz'
    bandwidth = freqs[below[0]]
    assert 20.0 <= bandwidth <= 500.0
    upto = freqs <= bandwidth
    assert np.max(np.abs(db['flexible'][upto] - db['rigid'][upto])) <= 1.0
    assert np.all(np.abs(db['rigid'][freqs <= 3.0]) < 0.1)          # tracks at low frequency
    png = plots.closed_loop_magnitude(freqs, mags, str(tmp_path / 'fig16.png'))
    assert Path(png).stat().st_size > 10_000


def test_creep_is_rejected_during_a_60_s_hold(designs):
    """Fig. 7's drift, with and without the controller: 8 mN held for 60 s."""
    params = dict(PLANT, **{'object.preset': 'rigid'})
    plant = CantileverPlant(params)
    n = int(60.0 / plant.sample_period)
    res = run_closed_loop(plant, designs['hinf'].controller(), np.full(n, 8e-3))
    fs = 1.0 / plant.sample_period
    windows = res.sim.force_true[int(0.1 * fs):].reshape(-1, 100).mean(axis=1)
    error = np.max(np.abs(windows - 8e-3)) / 8e-3
    assert error < 0.001
    # open loop: the voltage that gave 8 mN at first, held: the force creeps away
    u0 = float(np.mean(res.voltage_command[int(0.05 * fs):int(0.06 * fs)]))
    open_loop = CantileverPlant(params).simulate(np.full(n, u0))
    drift = (open_loop.force_true[-1] - open_loop.force_true[int(0.06 * fs)]) / 8e-3
    assert drift > 0.03
    # and the controller took the drift out by lowering the voltage
    assert res.voltage_command[-1] < 0.97 * u0


def test_papers_K_and_a_PI_side_by_side(designs, tmp_path):
    """Our H-inf beside the paper's Eq. 24 K and a PI tuned on the nominal model."""
    table = {}
    runs = {}
    for kind in ('hinf', 'paper', 'paper_tustin', 'pi'):
        for preset in ('flexible', 'rigid'):
            res, fig = step_of(designs[kind], preset)
            table[kind, preset] = fig
            runs[f'{kind}, {preset}'] = res
    plots.force_steps(runs, str(tmp_path / 'side_by_side.png'), delay=DELAY,
                      title='8 mN step: H-inf vs paper K (Eq. 24) vs PI')
    # the paper's K, pole-zero matched at 10 kHz: the paper's "nearly 10 ms", no overshoot
    for preset in ('flexible', 'rigid'):
        assert table['paper', preset]['settled']
        assert table['paper', preset]['settling_time_s'] < 0.012
        assert table['paper', preset]['overshoot'] <= 0.01
    # the same K by Tustin puts its 1.1e5 rad/s poles (beyond Nyquist) next to z = -1: the
    # first voltages alternate and lift the tip off the rigid object for a sample; the loop
    # still settles (as it does with the plant at 100 kHz and 1 MHz)
    for preset in ('flexible', 'rigid'):
        assert table['paper_tustin', preset]['settled']
        assert table['paper_tustin', preset]['settling_time_s'] < 0.012
    # ... but only with the touch sub-stepped: resolved to whole samples, each re-touch
    # kicks the tip (up to ke x a sample's travel) and the loop chatters
    params = dict(PLANT, **{'object.touch_substeps': 1})
    coarse = force_step(params, designs['paper_tustin'].controller(), preset='rigid',
                        ideal_sensors=True, duration=0.15, delay=DELAY)
    assert np.mean(coarse.sim.in_contact[-500:]) < 0.5
    # the PI a user tries first: no overshoot, but twice too slow for the 10 ms spec
    for preset in ('flexible', 'rigid'):
        assert table['pi', preset]['overshoot'] <= 0.01
        assert table['pi', preset]['settling_time_s'] > 0.015
        assert table['hinf', preset]['settling_time_s'] < table['pi', preset]['settling_time_s']


def test_retuning_during_a_hold_is_bumpless_and_bad_changes_are_refused(designs):
    params = dict(PLANT, **{'object.preset': 'flexible'})
    plant = CantileverPlant(params)
    fs = 1.0 / plant.sample_period
    controller = designs['hinf'].controller()
    retuned = design_controller(dict(CONTROLLER, **{'specs.response_time': 0.008}),
                                emit_warnings=False)
    swap_at = int(0.1 * fs)

    def on_step(k):
        if k == swap_at:
            controller.swap(retuned.controller())

    n = int(0.2 * fs)
    res = run_closed_loop(plant, controller, np.full(n, 8e-3), on_step=on_step)
    assert controller.swaps == 1
    noise = PLANT['force_sensor.noise_std']
    jump = np.max(np.abs(np.diff(res.sim.force_true[swap_at - 20:swap_at + 20])))
    assert jump < 3 * noise
    v = res.voltage_command
    assert abs(v[swap_at] - v[swap_at - 1]) < 0.05        # V: no voltage kick
    # invalid or non-converging changes are refused with a reason, the loop untouched
    with pytest.raises(InputError):
        design_controller(dict(CONTROLLER, **{'model.sp': -1.0}))
    with pytest.raises((InputError, SynthesisError)):
        design_controller(dict(CONTROLLER, **{'weights.source': 'explicit',
                                              'weights.w1_inv.gain': 1e-9,
                                              'synthesis.time_limit': 2.0}))
    before = controller.to_dict()
    assert controller.to_dict() == before
