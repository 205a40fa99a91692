"""`piezo-force demo`: the main job, whole: the paper's open-loop experiments in-process and
the closed-loop grasps on the gripper graph (4 processes in lockstep), bags, plots, table."""
import json

import pytest

from piezo_force_control.cli import main
from piezo_force_control.cli.demo import MARKER, own_names

pytestmark = pytest.mark.ros


def test_demo_reproduces_the_papers_experiments(tmp_path, capfd):
    out = tmp_path / 'demo'
    assert main(['demo', '--out', str(out)]) == 0
    summary = json.loads((out / 'summary.json').read_text())
    rows = {r['quantity']: r for r in summary['rows']}
    # open loop (Section III): the identified values
    for name, rel in (('alpha_o [nm/V]', 0.05), ('alpha_e [nm/V]', 0.10),
                      ('sp [um/mN]', 0.01)):
        assert rows[name]['simulated'] == pytest.approx(rows[name]['paper'], rel=rel)
    assert 3.0 < rows['creep over 60 s [% of step]']['simulated'] < 7.0
    for png in ('slow_sine', 'weight_test', 'step_response', 'creep', 'harmonic',
                'grasp_fig15', 'grasp_fig16', 'stiffness_sweep'):
        data = (out / 'plots' / f'{png}.png').read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 10_000, png
    for bag in ('slow_sine', 'weight_test', 'step_response', 'creep',
                'grasp_soft', 'grasp_flexible', 'grasp_rigid'):
        assert (out / 'bags' / bag / 'metadata.yaml').exists(), bag
    # closed loop on the graph (Section V): the paper's two objects and a soft one, grasped
    # like the paper's Fig. 15/16, the controller matched to each at the squeeze
    objects = summary['gripper']['objects']
    for preset in ('soft', 'flexible', 'rigid'):
        obj = objects[preset]
        fig = obj['figures']
        assert obj['phase'] == 'done'
        assert obj['graph']['mode'] == 'processes'
        # the graph in lockstep is the in-process gripper, sample for sample
        assert obj['reproduction_max_relative_difference'] <= 1e-9
        # ~10 ms, no overshoot (rigid: < 1.5 %: the tips ring after touching it)
        assert fig['response_time_s'] < 0.012
        assert fig['overshoot'] < (0.015 if preset == 'rigid' else 0.005)
        assert fig['static_error'] < 0.001
        # flat at low frequencies, rolling off beyond the loop's bandwidth
        mag = {float(f): m for f, m in fig['magnitude'].items()}
        # (the designs matched to the soft and flexible objects roll off later: -10 to -13 dB)
        assert abs(mag[5.0] - 1.0) < 0.02 and mag[640.0] < (0.1 if preset == 'rigid' else 0.4)
        counts = obj['bag_counts']
        assert counts['/cantilever/force'] >= obj['samples'] > 5000
        assert counts['/clock'] >= obj['samples']
    # the stiffness sweep: matched within the specs over 300 N/m - 100 kN/m, 2.5x faster
    # than the fixed design on the soft end
    sweep = summary['gripper']['stiffness_sweep']
    for ke, fixed, matched in zip(sweep['stiffness_n_per_m'], sweep['fixed'], sweep['matched']):
        assert matched['phase'] == 'done' and fixed['phase'] == 'done'
        if ke >= 300:
            assert matched['response_time_s'] <= 0.010, ke
            assert matched['static_error'] <= 0.001, ke
        decision = matched['decision']
        if ke < 300:          # 8 mN needs ~110 V there: lowered, the reason says by how much
            assert not decision['feasible'] and 'needs' in decision['reason'], ke
        elif ke == 300:
            assert fixed['response_time_s'] > 2.5 * matched['response_time_s'], ke
    table = capfd.readouterr().out
    assert 'alpha_o' in table and 'paper' in table
    assert 'flexible: response time' in table and 'rigid: overshoot' in table
    assert summary['elapsed_s'] < 600
    # the demo wrote its own names and nothing else
    found = {p.name for p in out.iterdir()} | {f'{folder}/{p.name}' for folder in
                                              ('bags', 'plots', 'logs')
                                              for p in (out / folder).iterdir()}
    assert found == set(own_names('all')) | {MARKER, 'bags', 'plots', 'logs'}
    # a second run replaces its own folder, but never someone else's
    assert main(['demo', '--out', str(out), '--parts', 'open-loop']) == 0
    assert not (out / 'bags' / 'grasp_rigid').exists()
    other = tmp_path / 'mine'
    other.mkdir()
    (other / 'data.txt').write_text('x')
    assert main(['demo', '--out', str(other)]) == 2
    assert (other / 'data.txt').exists()
