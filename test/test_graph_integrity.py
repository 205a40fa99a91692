"""The lockstep graph's integrity against foreign messages and a second gripper.

A force sample from another publisher, or with a stamp that is not the next sample's,
must never shift the finger's pairing of force and tip samples (issue 21 item 4: one NaN
force from another node put the lockstep one sample off for the rest of the run, 4 881
stamp mismatches); a second gripper on the same names is refused by its bringup and
ignored by the first one's nodes (item 5); a run cut short is said (item 6)."""
from __future__ import annotations

import math
import os
import re

import pytest

pytest.importorskip('rclpy')

PERIOD_NS = 100_000                    # 10 kHz


@pytest.fixture
def finger_node(ros_env):
    """A lockstep FingerNode in this process, in its own context (nothing spins it: the
    test calls its subscription callbacks itself)."""
    import rclpy

    from piezo_force_control.nodes.finger import FingerNode
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    node = FingerNode(context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        context.try_shutdown()


def _force(stamp_ns: int, fx: float) -> bytes:
    from piezo_force_control.nodes.cantilever import _force_packer
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return _force_packer('cantilever')(sec, nanosec, fx)


def _tip(value: float) -> bytes:
    import struct
    return b'\x00\x01\x00\x00' + struct.pack('<d', value)


def test_a_force_with_a_foreign_stamp_is_refused_and_the_pairing_holds(finger_node):
    """A NaN force stamped 0 (``ros2 topic pub``'s default) between samples 0 and 1: the
    finger refuses it before it is queued, so every later step pairs force k with tip k
    (0 stamp mismatches); the refusal is counted and the first one named."""
    finger = finger_node
    finger._on_force(_force(0, 1e-3))
    finger._on_position(_tip(0.0))
    assert finger.steps == 1
    finger._on_force(_force(0, math.nan))                 # the foreign one
    for k in range(1, 50):
        finger._on_force(_force(k * PERIOD_NS, 1e-3))
        finger._on_position(_tip(0.0))
    c = finger.counters()
    assert finger.steps == 50 and c['stamp_mismatch'] == 0
    assert c['force_queued'] == 0 and c['position_queued'] == 0
    assert c['force_foreign_stamps'] == 1
    assert c['force_foreign_stamp_first'] == (
        'stamp 0 ns from its publisher, expected 100000 ns (the next sample)')
    finger._on_force(_force(10**18, 1e-3))                # far in the future
    finger._on_force(_force(50 * PERIOD_NS, 1e-3))        # the next one is still taken
    assert finger.counters()['force_foreign_stamps'] == 2
    assert finger.counters()['force_queued'] == 1


def test_only_the_first_publisher_of_the_expected_sample_feeds_the_finger(finger_node):
    """Attributed force samples: the publisher of sample 0 is kept; another publisher's
    sample, even one carrying the right next stamp, is ignored, counted and named."""
    finger = finger_node
    cantilever, other = b'\x01\x0f' + bytes(13) + b'\x01', b'\x01\x0f' + bytes(13) + b'\x02'
    finger._on_force_from(_force(5 * PERIOD_NS, 1e-3), other, 0)   # not sample 0
    finger._on_force_from(_force(0, 1e-3), cantilever, 0)
    finger._on_position(_tip(0.0))
    finger._on_force_from(_force(PERIOD_NS, math.nan), other, 0)    # the right stamp
    finger._on_force_from(_force(PERIOD_NS, 1e-3), cantilever, 0)
    finger._on_position(_tip(0.0))
    c = finger.counters()
    assert finger.steps == 2 and c['stamp_mismatch'] == 0 and c['force_rejected'] == 0
    assert c['force_foreign'] == 2
    assert c['force_foreign_publishers'] == (
        'an unresolved publisher (gid 01.0f.00.00.00.00.00.00.00.00.00.00.00.00.00.02): 2')


@pytest.mark.ros
def test_a_foreign_nan_force_mid_run_is_ignored_by_the_finger_and_named(ros_env, tmp_path):
    """Issue 21 item 4: one NaN WrenchStamped (stamp 0) from another node on
    cantilever/force mid-run. The finger ignores it (another publisher than the
    cantilever), the lockstep stays paired (0 stamp mismatches, 0 late, 0 missing), and
    bringup's error names the publisher (node, GID, PID). The intruder is matched before
    the lockstep starts and sends after sample 10: no wait for time."""
    from piezo_force_control.bringup.graph import run_graph
    from piezo_force_control.bringup.setup import GripperSetup
    from ros_probes import read_until, start_intruder
    setup = GripperSetup.default(object_preset='flexible', grasp=False, duration=0.2,
                                 overrides={'cantilever': {'start_subscribers': 3}})
    intruder = start_intruder(ros_env, 'force_intruder', 'cantilever/force', 'nan-force',
                              2, count=1)             # matched: controller, finger
    try:
        result = run_graph(setup, domain_id=int(ros_env['ROS_DOMAIN_ID']),
                           log_dir=str(tmp_path / 'logs'))
        said = read_until(intruder.stdout, 'sent 1\n', 10)
    finally:
        intruder.kill()
        intruder.wait(10)
    print('bringup error:', result.error)
    assert 'sent 1\n' in said, said
    c = result.counters
    assert c['finger_stamp_mismatch'] == 0 and c['voltages_late'] == 0, c
    assert c['voltages_missing'] == 0 and c['finger_answers_missing'] == 0, c
    assert c['finger_steps'] == c['cantilever_steps'] == 2000, c
    assert c['finger_force_foreign'] == 1, c
    assert not result.ok
    match = re.search(r'/cantilever/force: 1 force samples from another publisher ignored '
                      r'by the finger \(/force_intruder \(gid ([0-9a-f]{2}\.){15}'
                      r'[0-9a-f]{2}, pid (\d+)\): 1\)', result.error)
    assert match, result.error
    assert int(match.group(2)) == intruder.pid


@pytest.mark.ros
def test_a_cantilever_stopped_mid_run_is_a_failure_naming_it(ros_env, tmp_path):
    """Issue 21 item 6: SIGINT to the cantilever mid-run (it exits 0, "done" before): the
    run fails, naming the cantilever, its PID and the steps it took of those wanted."""
    import signal

    from piezo_force_control.bringup.graph import run_graph
    from piezo_force_control.bringup.setup import GripperSetup

    def interrupt(launcher, processes):      # the run is going: every node spins
        processes['cantilever'].send_signal(signal.SIGINT)

    setup = GripperSetup.default(object_preset='flexible', grasp=False, duration=5.0)
    result = run_graph(setup, domain_id=int(ros_env['ROS_DOMAIN_ID']),
                       log_dir=str(tmp_path / 'logs'), fault=interrupt)
    print('bringup error:', result.error)
    assert not result.ok
    pid = result.pids['cantilever']
    assert re.match(rf'run cut short: cantilever \(pid {pid}\) ended after \d+ of 50000 '
                    rf'steps \(', result.error), result.error
    assert result.returncodes['cantilever'] == 0


def _bringup(env, tmp_path, name: str, *args: str):
    """``piezo-force bringup`` as a process (its own session), stderr piped."""
    import subprocess
    import sys
    return subprocess.Popen([sys.executable, '-m', 'piezo_force_control.cli', 'bringup',
                             '--domain-id', env['ROS_DOMAIN_ID'],
                             '--log-dir', str(tmp_path / f'{name}_logs'), *args],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True, cwd=str(tmp_path))


def _stop(proc) -> None:
    import signal
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


@pytest.mark.ros
@pytest.mark.parametrize('sig, code, said', [('SIGTERM', 143, 'terminated'),
                                             ('SIGINT', 130, 'interrupted')])
def test_a_commanded_bringup_stopped_by_a_signal_exits_as_the_readme_says(
        ros_env, tmp_path, sig, code, said):
    """Issue 21 item 8: SIGTERM / Ctrl-C of a commanded bringup (the orchestrator's
    grasps): every node stopped, the error said, exit 143 / 130 (was 1)."""
    import signal

    from ros_probes import read_until
    proc = _bringup(ros_env, tmp_path, 'a', '--orchestrator', '--no-record')
    try:
        seen = read_until(proc.stderr, 'all connections matched', 120)
        assert 'all connections matched' in seen, seen
        proc.send_signal(getattr(signal, sig))
        _, err = proc.communicate(timeout=60)
    finally:
        _stop(proc)
    text = seen + err.decode(errors='replace')
    assert proc.returncode == code, text[-2000:]
    assert f'error: {said}' in text, text[-2000:]
    assert 'Traceback' not in text, text[-3000:]


@pytest.mark.ros
def test_a_second_gripper_on_the_same_names_is_refused_and_the_first_keeps_its_limit(
        ros_env, tmp_path):
    """Issue 21 item 5: bringup A runs; bringup B on the same domain and namespace refuses
    at its start, naming A's nodes with their PIDs and GIDs. A runs on: its cantilever
    ignores B's controller (one instance of each driver: its first), names it (node, GID,
    PID), and A's force is its in-process twin's to the bit (nothing of B drove it)."""
    import json

    import numpy as np

    from piezo_force_control.bag import read_bag
    from piezo_force_control.bringup.graph import run_graph
    from piezo_force_control.bringup.setup import GripperSetup, run_in_process
    from ros_probes import read_until
    a = _bringup(ros_env, tmp_path, 'a', '--duration', '2.5', '--object', 'flexible',
                 '--bag', 'a_bag', '--json', 'a.json')
    try:
        seen = read_until(a.stderr, 'all connections matched', 120)
        assert 'all connections matched' in seen, seen
        setup = GripperSetup.default(object_preset='flexible', grasp=False, duration=2.5)
        b = run_graph(setup, domain_id=int(ros_env['ROS_DOMAIN_ID']),
                      log_dir=str(tmp_path / 'b_logs'))
        assert a.poll() is None, 'A ended before B was refused: no overlap tested'
        _, err = a.communicate(timeout=300)
    finally:
        _stop(a)
    print('B:', b.error)
    assert not b.ok
    assert b.error.startswith('another gripper on the same names (namespace "/"): '), b.error
    a_pids = set(re.findall(r'pid (\d+), gid (?:[0-9a-f]{2}\.){15}[0-9a-f]{2}', b.error))
    assert a_pids and not a_pids & {str(p) for p in b.pids.values()}, b.error
    summary = json.loads((tmp_path / 'a.json').read_text())
    assert set(a_pids) <= {str(p) for p in summary['pids'].values()}, (a_pids, summary)
    print('A:', summary['error'])
    counters = summary['counters']
    assert counters['voltages_late'] == 0 and counters['voltages_missing'] == 0, counters
    assert counters['finger_stamp_mismatch'] == 0, counters
    force = read_bag(str(tmp_path / 'a_bag'), strict=True)['cantilever/force'].values
    twin, _ = run_in_process(setup, steps=force.size)
    assert force.size == 25000
    assert np.array_equal(force, twin.force)
    if summary['error']:      # B's controller or finger answered A's samples: named
        assert re.search(rf'/(_controller_loop|finger) \(gid [0-9a-f.]+, pid '
                         rf'({b.pids["controller"]}|{b.pids["finger"]})\)',
                         summary['error']), summary['error']
        own = summary['pids']
        assert re.search(rf'only one instance, /(_controller_loop|finger) \(gid [0-9a-f.]+, '
                         rf'pid ({own["controller"]}|{own["finger"]})\), may drive the '
                         rf'(piezo|finger) \(another gripper on the same names\?\)',
                         summary['error']), summary['error']
        assert a.returncode == 1
    else:
        assert a.returncode == 0, err.decode(errors='replace')[-2000:]
