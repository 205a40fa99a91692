"""Identification accuracy on simulated bags (issue 5): random cantilevers within +-30 % of
the paper's, sensor noise on, through ``piezo-force identify``; and the same recordings
written by an independent writer (rosbags, MCAP) with wall-clock log times and jitter."""
import json
import os

import numpy as np
import pytest

from piezo_force_control.cli import main
from piezo_force_control.ident.experiments import (IdentificationExperiment,
                                                   simulate_experiment, write_experiment_bag)
from synthetic_cantilevers import draw_parameters, true_slopes, write_rosbags_bag
from piezo_force_control.params import load_params_file

#: identify/diagnose end to end on drawn devices or real recordings: make test, not
#: make test-fast
pytestmark = pytest.mark.heavy

TOLERANCE = {'alpha_o': 0.02, 'alpha_e': 0.10, 'sp': 0.02, 'a': 0.05, 'b': 0.05}


def identify(bag, tmp_path, name='id', *extra):
    out = tmp_path / f'{name}.yaml'
    js = tmp_path / f'{name}.json'
    code = main(['identify', str(bag), '--out', str(out), '--json', str(js), *extra])
    assert code == 0
    return json.loads(js.read_text()), out


def check_draw(seed, noise_scale, tmp_path):
    params, targets = draw_parameters(seed, noise_scale=noise_scale)
    truth = dict(targets)
    truth['alpha_o'], truth['alpha_e'] = true_slopes(params)
    res, u, load = simulate_experiment(params, seed=seed)
    bag = tmp_path / f'draw{seed}'
    write_experiment_bag(bag, res, u, load)
    report, out = identify(bag, tmp_path, f'draw{seed}')
    errors = {}
    for name, tol in TOLERANCE.items():
        value = report[name]['value']
        assert value is not None, (seed, name, report[name]['reason'])
        errors[name] = value / truth[name] - 1
        assert abs(errors[name]) < tol, (seed, name, value, truth[name])
        # the reported uncertainty is a real number, smaller than the tolerance
        assert 0 < report[name]['uncertainty'] < tol * abs(value)
    ctrl = load_params_file(out, 'controller')
    assert ctrl['model.alpha_o'] == pytest.approx(report['alpha_o']['value'])
    assert ctrl['model.a'] == pytest.approx(report['a']['value'])
    cant = load_params_file(out, 'cantilever')
    assert cant['dynamics.sp'] == pytest.approx(report['sp']['value'])
    assert report['simulator']['ok'] and report['simulator']['fit_percent']['sine'] > 99
    # the fitted simulator's own Bouc-Wen gain is the drawn one
    assert cant['dynamics.dp'] == pytest.approx(params['dynamics.dp'], rel=0.02)
    return errors


@pytest.mark.parametrize('seed, noise_scale', [(11, 1.0), (12, 4.0), (13, 2.0)])
def test_random_cantilevers_within_tolerance(seed, noise_scale, tmp_path):
    check_draw(seed, noise_scale, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize('seed', range(20, 28))
def test_more_random_cantilevers_within_tolerance(seed, tmp_path):
    check_draw(seed, 1.0 + (seed % 4), tmp_path)


SHORT = IdentificationExperiment(frequency=1.0, periods=2.5, pause=0.2, step_hold=1.5,
                                 rest=0.5, load_hold=0.5)


@pytest.fixture(scope='module')
def short_recording():
    res, u, load = simulate_experiment({'sample_rate': 5000.0}, SHORT, seed=4)
    return res, u, load


def signals(res, u, load):
    return {'voltage': u, 'deflection': res.deflection, 'force': res.force, 'tip_load': load}


def test_independent_writer_wall_clock_and_jitter_give_the_same_result(short_recording,
                                                                       tmp_path):
    res, u, load = short_recording
    ours = tmp_path / 'ours'
    write_experiment_bag(ours, res, u, load)
    ref, _ = identify(ours, tmp_path, 'ours')
    theirs = tmp_path / 'theirs'
    # receive latency 0-50 us per message (half a sample), epoch log times, /clock
    write_rosbags_bag(theirs, res.t, signals(res, u, load), seed=1, jitter=50e-6)
    got, _ = identify(theirs, tmp_path, 'theirs')
    assert any('mapped onto the stamps' in n for n in got['notes'])
    assert got['recording']['timing'] == 'snapped'
    for name in TOLERANCE:
        assert got[name]['value'] == pytest.approx(ref[name]['value'], rel=1e-6), name
    # a bare .mcap of that bag, a lockstep graph slower than real time (2.5 s of wall
    # clock per simulated s, ~4000 steps/s)
    # and a namespaced recording
    mcap = next(p for p in os.listdir(theirs) if p.endswith('.mcap'))
    bare, _ = identify(theirs / mcap, tmp_path, 'bare')
    slow = tmp_path / 'slow'
    write_rosbags_bag(slow, res.t, signals(res, u, load), seed=2, wall_rate=2.5,
                      jitter=100e-6, namespace="gripper1")
    lock, _ = identify(slow, tmp_path, 'lock', '--namespace', '/gripper1')
    for name in TOLERANCE:
        assert bare[name]['value'] == pytest.approx(ref[name]['value'], rel=1e-6), name
        assert lock[name]['value'] == pytest.approx(ref[name]['value'], rel=1e-6), name


def test_dropped_and_nan_samples_are_tolerated(short_recording, tmp_path):
    res, u, load = short_recording
    ref_bag = tmp_path / 'ref'
    write_experiment_bag(ref_bag, res, u, load)
    ref, _ = identify(ref_bag, tmp_path, 'ref')
    rng = np.random.default_rng(5)
    keep = rng.random(u.size) > 0.003          # 0.3 % of the deflection messages lost
    defl = res.deflection.copy()
    defl[rng.choice(u.size, 40, replace=False)] = np.nan
    from piezo_force_control.bag import BagWriter
    bag = tmp_path / 'lossy'
    with BagWriter(bag) as w:
        w.write_float64_series('cantilever/voltage', res.t, u)
        w.write_float64_series('cantilever/deflection', res.t[keep], defl[keep])
        w.write_float64_series('cantilever/tip_load', res.t, load)
    got, _ = identify(bag, tmp_path, 'lossy')
    assert got['recording']['nan_dropped'] == {'deflection': int(np.isnan(defl[keep]).sum())}
    for name in TOLERANCE:
        assert got[name]['value'] == pytest.approx(ref[name]['value'], rel=0.01), name


def test_identified_file_retunes_the_controller_and_refits_the_simulator(short_recording,
                                                                        tmp_path):
    """identify -> params file -> the controller's design and the simulator read it."""
    from piezo_force_control.control.design import design_controller
    from piezo_force_control.metrics import nrmse_fit
    from piezo_force_control.physics import CantileverPlant
    res, u, load = short_recording
    bag = tmp_path / 'exp'
    write_experiment_bag(bag, res, u, load)
    report, out = identify(bag, tmp_path, 'retune')
    design = design_controller(load_params_file(out, 'controller'))
    for name in TOLERANCE:
        assert design.params[f'model.{name}'] == pytest.approx(report[name]['value'])
    step = design.checks['sampled']['step']
    assert design.checks['sampled']['stable'] and step['overshoot'] < 1e-3
    assert step['settling_time_s'] < 0.01
    # the identified simulator replays the recording (this short run holds the step only
    # 1.5 s: one creep term for the two of the truth), better than the nominal model
    plant = CantileverPlant.from_file(out, overrides={'sample_rate': 5000.0,
                                                      'object.preset': 'none'})
    replay = plant.simulate(u, tip_force=load)
    fit = nrmse_fit(res.deflection_true, replay.deflection_true)
    assert fit > 97.0 and fit > report['model_fit_percent']['recording'] + 4
