"""The ``identifier`` node on the simulated graph (issue 5, item 4): cantilever (lockstep,
parameters drawn off the paper's) + controller + identifier as processes. The identifier
takes the voltage over through the controller's ``~/enable``, runs the experiment,
recovers the simulator's parameters, writes and pushes them; the controller accepts them
and, retuned, meets the closed-loop specs on an 8 mN step; every sample got exactly one
voltage (two publishers never drove the piezo). Bad situations give one-line errors."""
from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest

from ros_probes import spin_rounds
from test_ros_controller import Probe

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CANTILEVER = os.path.join(ROOT, 'config', 'cantilever.yaml')
CONTROLLER = os.path.join(ROOT, 'config', 'controller.yaml')
RATE = 10_000.0
TOLERANCE = {'alpha_o': 0.02, 'alpha_e': 0.10, 'sp': 0.02, 'a': 0.05, 'b': 0.05}
#: the simulated cantilever, off the paper's values
OFF_PAPER = {'dynamics.a': 4.722e-8 * 1.2, 'dynamics.sp': 1.931e-3 * 1.2,
             'dynamics.b': 1.304e-5 * 0.9}
#: ~3.25 s of sim time (about 7 s on the graph): a 2 Hz sine instead of the paper's 0.1 Hz
#: (the Bouc-Wen hysteresis is rate independent; 2 Hz is 1/366 of the resonance, and the
#: creep a 0.1 Hz sine would let in moves alpha_o by < 1 %), a short step and weight test
SHORT = {'experiment.frequency': 2.0, 'experiment.periods': 2.5, 'experiment.pause': 0.2,
         'experiment.step_hold': 0.5, 'experiment.rest': 0.2, 'experiment.load_on': 0.1,
         'experiment.load_hold': 0.5}


def _truth() -> dict[str, float]:
    from synthetic_cantilevers import true_slopes
    from piezo_force_control.params import load_params_file
    from piezo_force_control.physics import CantileverPlant
    names = {s.name for s in CantileverPlant.parameter_specs()}
    params = {k: v for k, v in load_params_file(CANTILEVER, 'cantilever').items()
              if k in names}
    params.update(OFF_PAPER)
    alpha_o, alpha_e = true_slopes(params)          # the 0.1 Hz, +-50 V loop (Eq. 10)
    return {'alpha_o': alpha_o, 'alpha_e': alpha_e, 'sp': OFF_PAPER['dynamics.sp'],
            'a': OFF_PAPER['dynamics.a'], 'b': OFF_PAPER['dynamics.b']}


def _start_graph(launcher, cantilever_extra=None):
    ctrl = launcher.start('controller', params_file=CONTROLLER, parameters={
        'use_sim_time': True, 'diagnostics_rate': 5.0,
        'start_force_subscribers': 2})           # itself and the probe's (Probe(forces))
    assert ctrl.wait_for_output(r'controller ready', 60), ctrl.output()
    plant = launcher.start('cantilever', params_file=CANTILEVER, parameters={
        'lockstep_timeout': 10.0, 'start_timeout': 60.0, 'use_sim_time': True,
        'object.preset': 'none', **OFF_PAPER, **(cantilever_extra or {})})
    return ctrl, plant


def _plant_diag(probe, where=lambda d: True):
    return probe.log.find('cantilever: plant', where)


@pytest.mark.ros
def test_live_identification_handover_push_and_retuned_loop(launcher, ros_node, tmp_path):
    from piezo_force_control.nodes._params import RemoteParameters
    from piezo_force_control.params import load_params_file
    probe = Probe(ros_node, forces=True)
    ctrl, plant = _start_graph(launcher)
    # the controller drives the free cantilever at 0 N before the identifier comes
    probe.log.wait('cantilever: plant', lambda d: int(d['steps']) > 200, 60)
    out, report = tmp_path / 'identified.yaml', tmp_path / 'identified.json'
    ident = launcher.start('identifier', parameters={
        'output': str(out), 'json_output': str(report), **SHORT})
    # spin meanwhile: the probe keeps every /diagnostics message of the hand-over
    assert probe.spin(lambda: ident.poll() is not None, 120), ident.output()[-3000:]
    assert launcher.wait_for_exit(ident, 5) == 0, ident.output()[-3000:]
    log = ident.output()
    assert 'disabled: cantilever/voltage handed over' in log
    assert 'answering the waiting sample' in log

    # --- the simulator's parameters recovered ----------------------------------------
    truth = _truth()
    figures = json.loads(report.read_text())
    errors = {}
    for name, tol in TOLERANCE.items():
        value = figures[name]['value']
        assert value is not None, (name, figures[name]['reason'])
        errors[name] = value / truth[name] - 1
        assert abs(errors[name]) < tol, (name, value, truth[name])
        assert 0 < figures[name]['uncertainty'] < tol * abs(value)
    print('relative errors:', {k: f'{v:+.2%}' for k, v in errors.items()})
    n = figures['recording']['samples']
    assert figures['recording']['sample_rate_hz'] == pytest.approx(RATE)
    assert n == round(figures['recording']['duration_s'] * RATE) and n > 30000
    kinds = {s['kind'] for s in figures['segments']}
    assert {'sine', 'step', 'weight'} <= kinds, kinds
    # the params file: both sections; the controller's is what was pushed
    model = load_params_file(out, 'controller')
    assert set(model) == {f'model.{k}' for k in TOLERANCE}
    assert model['model.sp'] == pytest.approx(figures['sp']['value'], rel=1e-12)
    assert load_params_file(out, 'cantilever')['dynamics.a'] == pytest.approx(
        figures['a']['value'], rel=1e-12)
    remote = RemoteParameters(ros_node, ros_node.executor, '/controller', timeout=30)
    assert remote.get(list(model)) == pytest.approx(model, rel=1e-12)
    assert f'done: {n + 1} voltages sent' in log    # n + 1: the hand-back answer at 0 V

    # --- hand-over respected: exactly one voltage per sample, controller silent ---------
    disabled = [d for d in probe.diagnostics if d['_name'] == 'controller: force loop'
                and d['enabled'] == 'False']
    assert len(disabled) >= 2
    assert len({d['voltages_published'] for d in disabled}) == 1     # published nothing
    final_ident = probe.log.find('identifier: identification')
    assert final_ident['state'] == 'done' and final_ident['_level'] == 0
    assert final_ident['pushed'] == 'True'
    # the controller answers again after the hand-back; the plant never got two answers
    # for one sample (late) nor waited for one (missing)
    steps_now = int(_plant_diag(probe)['steps'])
    diag = probe.log.wait('cantilever: plant', lambda d: int(d['steps']) > steps_now + 200)
    assert diag['voltage_late'] == '0' and diag['voltage_missing'] == '0', diag
    assert diag['voltage_rejected'] == '0' and diag['tip_load_N'] == '0.0'
    assert int(diag['tip_loads_received']) == 2
    loop = probe.log.wait('controller: force loop',
                           lambda d: d['enabled'] == 'True' and int(d['swaps']) >= 1)
    assert loop['sensor_status'] == 'ok'
    design = probe.log.find('controller: design')
    assert design['last_retune'].startswith('accepted ('), design['last_retune']

    # --- the retuned controller on an 8 mN step (flexible object) -----------------------
    from piezo_force_control.control.metrics import step_figures
    cantilever = RemoteParameters(ros_node, ros_node.executor, '/cantilever', timeout=30)
    (ok,) = cantilever.set({'object.preset': 'flexible'})
    assert ok.successful, ok.reason
    # a reference file in sim time: the step at a known sample, 0.3 s (sim) ahead
    assert probe.force_stamps, 'the probe hears the forces'
    t_step = round(probe.force_stamps[-1] / 1e9 + 0.3, 3)
    csv = tmp_path / 'reference.csv'
    csv.write_text(f't,force\n0,0\n{t_step},0.008\n1000,0.008\n')
    (ok,) = remote.set({'reference_file': str(csv)})
    assert ok.successful, ok.reason
    assert probe.spin(lambda: probe.force_stamps and probe.force_stamps[-1] / 1e9
                      > t_step + 0.06, 90), (len(probe.force_stamps), plant.output()[-500:])
    stamps = np.array(probe.force_stamps) / 1e9
    forces = np.array(probe.forces)
    after = stamps >= t_step - 1e-9
    t, f = stamps[after] - t_step, forces[after]
    assert t[0] < 1e-3 and np.all(np.diff(t) > 0)
    fig = step_figures(t, f, 8e-3)
    print('closed loop after retune:', fig)
    assert fig['settling_time_s'] <= 0.010, fig
    assert fig['overshoot'] <= 0.01, fig
    assert fig['static_error'] <= 0.001, fig


@pytest.mark.ros
def test_refused_handover_and_foreign_publisher_are_one_line_errors(launcher, ros_node,
                                                                    tmp_path):
    """A controller whose ~/enable refuses (a stand-in service answering success=False)
    and, with no controller, a second publisher on cantilever/voltage: the identifier
    publishes nothing, writes nothing and exits 1 with a one-line reason."""
    from std_msgs.msg import Float64
    from std_srvs.srv import SetBool

    def refuse(request, response):
        response.success = False
        response.message = 'busy holding an object'
        return response
    bad = launcher.start('identifier', name='bad', parameters={
        'experiment.frequency': -1.0})
    fake = ros_node.create_service(SetBool, '/controller/enable', refuse)
    voltages = []
    ros_node.create_subscription(Float64, 'cantilever/voltage',
                                 lambda m: voltages.append(m.data), 10)
    ident = launcher.start('identifier', parameters={
        'output': str(tmp_path / 'x.yaml'), 'sample_rate': RATE, **SHORT})
    assert spin_rounds(ros_node, lambda: ident.poll() is not None, 60), ident.output()
    assert launcher.wait_for_exit(ident, 5) == 1
    assert 'error: /controller refused the hand-over: busy holding an object' in \
        ident.output()
    ros_node.destroy_service(fake)
    assert launcher.wait_for_exit(bad, 30) == 2
    assert 'identifier: error: experiment.frequency: must be > 0, got -1.0' in bad.output()

    # no controller, but another node publishes on cantilever/voltage
    other = ros_node.create_publisher(Float64, 'cantilever/voltage', 10)
    ident = launcher.start('identifier', name='ident2', parameters={
        'output': str(tmp_path / 'y.yaml'), 'sample_rate': RATE,
        'handover_timeout': 3.0, **SHORT})
    assert spin_rounds(ros_node, lambda: ident.poll() is not None, 60), ident.output()
    assert launcher.wait_for_exit(ident, 5) == 1
    assert 'no controller /controller after 3 s: proceeding without a hand-over' in \
        ident.output()
    # refused before the experiment, or (discovered late on a loaded machine) during it
    assert re.search(r'error: /cantilever/voltage: another publisher (\(/test_probe\): two '
                     r'publishers must never drive the piezo|appeared during the experiment '
                     r'\(/test_probe\): stopped)', ident.output()), ident.output()
    if 'must never drive the piezo' in ident.output():
        assert voltages == []                    # refused before sending a single voltage
    assert not (tmp_path / 'y.yaml').exists()
    ros_node.destroy_publisher(other)


@pytest.mark.ros
def test_segment_not_identifiable_is_reported_never_made_up(launcher, ros_node, tmp_path):
    """No controller on the graph (the run proceeds without a hand-over) and a weight test
    with a 0.1 uN load, far below the deflection noise: sp is reported not identifiable
    with the reason, the file keeps the default, nothing is pushed, exit 1."""
    from piezo_force_control.params import load_params_file
    plant = launcher.start('cantilever', params_file=CANTILEVER, parameters={
        'lockstep_timeout': 10.0, 'start_timeout': 60.0, 'use_sim_time': True,
        'object.preset': 'none'})
    assert plant.wait_for_output(r'cantilever ready', 60), plant.output()
    out, report = tmp_path / 'weak.yaml', tmp_path / 'weak.json'
    ident = launcher.start('identifier', parameters={
        'output': str(out), 'json_output': str(report), 'handover_timeout': 3.0,
        'fit_simulator': False, **SHORT, 'experiment.load': 1e-7,
        'experiment.load_hold': 0.3, 'experiment.step_hold': 0.3})
    assert launcher.wait_for_exit(ident, 90) == 1, ident.output()[-2000:]
    log = ident.output()
    assert 'proceeding without a hand-over' in log
    assert 'waiting for the first sample' in log          # the cantilever started on us
    errors = [line for line in log.splitlines() if 'error: not identifiable:' in line]
    assert len(errors) >= 1 and 'sp (not identifiable' in errors[0], errors
    assert 'relative uncertainty' in errors[0]
    figures = json.loads(report.read_text())
    assert figures['sp']['value'] is None and 'not identifiable' in figures['sp']['reason']
    assert figures['alpha_o']['value'] is not None and figures['a']['value'] is not None
    assert 'model.sp' not in load_params_file(out, 'controller')
    assert load_params_file(out, 'cantilever')['dynamics.sp'] == pytest.approx(1.931e-3)
    assert 'nothing pushed to the controller' in log
