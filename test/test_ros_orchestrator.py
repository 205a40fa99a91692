"""``piezo-force bringup --orchestrator`` end to end (issue 12): the example pick-and-place
at three forces through the public interfaces alone, exit 0, the three results in the
bag ('reached', then 'released'), each within the controller specs. Composed (with
managed nodes the orchestrator activates): the commands apply at sample boundaries, as in
separate processes: the in-process twin given the logged (sample, command) pairs
reproduces the bag's force."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from test_ros_commanded import COMMANDED, assert_within_specs

pytestmark = pytest.mark.ros

FORCES = (4e-3, 6e-3, 8e-3)          # N, the orchestrator's default forces


def _results(bag: str) -> list[dict]:
    """``grasp/result`` of the bag, read with rosbags (the independent reader)."""
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(bag)]) as reader:
        connections = [c for c in reader.connections if c.topic == '/grasp/result']
        return [json.loads(reader.deserialize(raw, c.msgtype).data)
                for c, _, raw in reader.messages(connections=connections)]


@pytest.mark.parametrize('mode', [[], ['--composed', '--managed']],
                         ids=['processes', 'composed-managed'])
def test_bringup_orchestrator_pick_and_place(ros_env, tmp_path, mode):
    from piezo_force_control.bag import read_bag
    from piezo_force_control.bringup.setup import GripperSetup, run_in_process
    from piezo_force_control.params import dump_params_file
    short = tmp_path / 'short_grasps.yaml'           # shorter windows: a short test
    dump_params_file(short, {'controller': COMMANDED})
    bag, summary = tmp_path / 'bag', tmp_path / 'run.json'
    argv = [sys.executable, '-m', 'piezo_force_control.cli', 'bringup', '--orchestrator',
            *mode, '--object', 'flexible', '--gap', '4e-6', '--controller-params',
            str(short), '--bag', str(bag), '--json', str(summary),
            '--log-dir', str(tmp_path / 'logs')]
    proc = subprocess.run(argv, env=ros_env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = json.loads(summary.read_text())
    assert run['ok'] and run['returncodes']['orchestrator'] == 0, run
    assert run['mode'] == ('composed' if mode else 'processes')
    results = _results(str(bag))
    assert [(r['grasp'], r['outcome']) for r in results] == [
        (i, outcome) for i in (1, 2, 3) for outcome in ('reached', 'released')]
    for reached, force in zip(results[::2], FORCES):
        assert reached['setpoint_n'] == pytest.approx(force)
        assert_within_specs(reached)
    if mode:
        log = (tmp_path / 'logs' / 'orchestrator.stderr.log').read_text() + \
            (tmp_path / 'logs' / 'orchestrator.stdout.log').read_text()
        assert 'cantilever: active' in log, log[-2000:]
    # the twin, given the same commands at the same samples, reproduces the bag
    setup = GripperSetup.default(object_preset='flexible', gap=4e-6,
                                 extra_files={'controller': [str(short)]}, orchestrator={})
    commands = [tuple(c) for r in results for c in r['commands']]
    force = read_bag(str(bag), strict=True)['cantilever/force'].values
    twin, _ = run_in_process(setup, steps=force.size, commands=commands)
    assert np.max(np.abs(force - twin.force)) <= 1e-9 * np.max(np.abs(twin.force))
    print('figures', mode, [(r['setpoint_n'], r['response_time_s'], r['overshoot'],
                             r['static_error']) for r in results[::2]])
