"""The gripper graph in separate processes: lockstep reproduction, namespaces, crashes."""
import json
import os
import signal
import threading

import numpy as np
import pytest

pytestmark = pytest.mark.ros

#: a short grasp script: the whole sequence, no multisine (the demo runs the long one)
SHORT = {'grasp.start_delay': 0.002, 'grasp.settle_time': 0.01, 'grasp.regulate_time': 0.03,
         'grasp.hold_time': 0.005, 'grasp.analysis.frequencies': [0.0],
         'grasp.release_time': 0.005, 'grasp.open_settle': 0.002, 'grasp.open_speed': 5e-3,
         'grasp.approach_speed': 5e-4}


def _setup(tmp_path, name, preset='flexible', namespace='', record=True, **controller):
    from piezo_force_control.bringup.setup import GripperSetup
    over = dict(SHORT)
    over.update(controller)
    return GripperSetup.default(object_preset=preset, gap=4e-6,
                                overrides={'controller': over}, namespace=namespace,
                                bag=str(tmp_path / f'bag_{name}') if record else None)


def _bag(path):
    from piezo_force_control.bag import read_bag
    rec = read_bag(path, strict=True)
    force = rec['cantilever/force']
    return rec, force.stamp_ns, {
        'force': force.values, 'finger': rec['finger/position'].values,
        'voltage': rec['cantilever/voltage'].values,
        'finger_reference': rec['finger/position_reference'].values,
        'force_reference': rec['force/reference'].values}


def _check_reproduction(setup, tmp_path):
    """The bag against the in-process gripper: every sample, exactly (<= 1e-9 rel)."""
    from piezo_force_control.bringup.setup import run_in_process
    rec, stamps, data = _bag(setup.bag)
    n = stamps.size
    # no lost, duplicated or reordered sample: stamps are k T, k = 0..n-1, in order
    assert np.array_equal(stamps, np.arange(n, dtype=np.int64) * 100_000)
    for key, values in data.items():
        assert values.size >= n - 1, (key, values.size, n)
    ref, seq = run_in_process(setup, steps=n)
    expected = {'force': ref.force, 'finger': ref.finger_position,
                'voltage': ref.voltage_command, 'finger_reference': ref.finger_reference,
                'force_reference': ref.force_reference}
    for key, values in data.items():
        m = min(values.size, n)
        values = values[:m]
        scale = max(np.max(np.abs(expected[key][:m])), 1e-30)
        assert np.max(np.abs(values - expected[key][:m])) / scale <= 1e-9, key
    return ref, seq


def test_graph_reproduces_the_in_process_gripper_and_grasps(tmp_path):
    from piezo_force_control.bringup.graph import run_graph
    setup = _setup(tmp_path, 'flexible')
    result = run_graph(setup, log_dir=str(tmp_path / 'logs'))
    assert result.ok, result.error
    assert result.phase == "done" and result.steps > 500
    assert result.counters['voltages_late'] == 0 and result.counters['voltages_missing'] == 0
    assert result.counters['finger_stamp_mismatch'] == 0
    for topic, (pubs, subs) in setup.expected_connections().items():
        assert result.connections[topic][0] >= pubs and result.connections[topic][1] >= subs
    ref, seq = _check_reproduction(setup, tmp_path)
    # the grasp went through the graph: contact, 8 mN, release, open
    assert seq.phase == 'done' and seq.contact_sample is not None
    fig = ref.figures()
    assert fig['final'] == pytest.approx(8e-3, rel=2e-3) and fig['overshoot'] < 0.005
    from piezo_force_control.fastdds import leaked_shm
    from piezo_force_control.bringup.launch import pid_alive
    assert not any(pid_alive(pid) for pid in result.pids.values())
    assert not leaked_shm(result.shm_files)
    rec, stamps, data = _bag(setup.bag)
    assert rec.types['/grasp/phase'] == 'std_msgs/msg/String'
    assert rec.counts['/grasp/phase'] >= 8                 # one message per phase
    assert rec.counts['/clock'] >= stamps.size
    # the counters are the nodes' final /diagnostics (as the recorder, stopped last, got
    # them), not their log text
    assert result.counters == _final_counters(setup.bag)
    assert result.counters['finger_steps'] == result.steps > 500


def _final_counters(bag):
    """run_graph's counters from the last /diagnostics of each node in ``bag``."""
    from pathlib import Path

    from rosbags.highlevel import AnyReader

    from piezo_force_control.bringup.graph import lockstep_counters
    statuses = {}
    with AnyReader([Path(bag)]) as reader:
        connections = [c for c in reader.connections if c.topic == '/diagnostics']
        for connection, _, raw in reader.messages(connections=connections):
            for status in reader.deserialize(raw, connection.msgtype).status:
                statuses.setdefault(status.hardware_id, {})[status.name] = {
                    kv.key: kv.value for kv in status.values}
    counters, unheard = lockstep_counters(statuses)
    assert not unheard
    return counters


def test_two_grippers_in_namespaces_do_not_interfere(tmp_path):
    from piezo_force_control.bringup.graph import run_graph
    from piezo_force_control.bringup.launch import DomainLease
    setups = {'g1': _setup(tmp_path, 'g1', 'flexible', '/g1'),
              'g2': _setup(tmp_path, 'g2', 'rigid', '/g2', **{'grasp.force_setpoint': 5e-3})}
    results = {}
    with DomainLease() as lease:
        def run(name):
            results[name] = run_graph(setups[name], domain_id=lease.id,
                                      log_dir=str(tmp_path / f'logs_{name}'))
        threads = [threading.Thread(target=run, args=(name,)) for name in setups]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(300)
    for name, setup in setups.items():
        result = results[name]
        assert result.ok, (name, result.error)
        assert result.phase == 'done'
        rec, _, _ = _bag(setup.bag)
        # each recorder saw only its own gripper (its own clock, its own topics)
        assert all(t.startswith(f'/{name}/') or t == '/diagnostics' for t in rec.types), \
            rec.types
        ref, seq = _check_reproduction(setup, tmp_path)
        assert ref.figures()['final'] == pytest.approx(
            setup.grasp_params()["grasp.force_setpoint"], rel=0.015)


def test_a_node_crash_stops_the_graph_and_leaves_nothing(tmp_path):
    from piezo_force_control.bag import read_bag
    from piezo_force_control.bringup.graph import run_graph
    from piezo_force_control.fastdds import leaked_shm
    from piezo_force_control.bringup.launch import pid_alive
    setup = _setup(tmp_path, 'crash', **{'grasp.hold_time': 2.0})
    victims = {}

    def kill_finger(launcher, processes):
        import time
        # (the hook runs once all connections are matched; the lockstep's first sample
        # can come ~1 s later on a loaded machine: 0.5 s left 1 force in the bag)
        time.sleep(2.0)
        victims['finger'] = processes['finger'].pid
        os.kill(processes['finger'].pid, signal.SIGKILL)

    result = run_graph(setup, log_dir=str(tmp_path / 'logs'), fault=kill_finger)
    assert not result.ok
    assert 'finger' in result.error and 'SIGKILL' in result.error
    assert '\n' not in result.error
    assert not any(pid_alive(pid) for pid in list(victims.values()) +
                   list(result.pids.values()))
    assert all(code is not None for code in result.returncodes.values())
    # the others were stopped, not killed: the recorder finalized a readable bag
    assert result.returncodes['recorder'] == 0
    rec = read_bag(setup.bag, strict=True)
    assert rec.counts['/cantilever/force'] > 100
    assert os.path.exists(os.path.join(setup.bag, 'metadata.yaml'))
    # every shared-memory file our processes owned is gone (the killed finger's too).
    # Fast DDS reuses port-file names machine-wide: a file of one of these names that a
    # live process maps or locks now is another graph's (none of ours is alive, checked
    # above), so the rule is leaked_shm's: present, unmapped and unlocked
    assert result.shm_files
    assert not leaked_shm(result.shm_files)


def test_bringup_cli_composed_and_bad_input(tmp_path, capfd):
    from piezo_force_control.cli import main
    from piezo_force_control.bringup.launch import DomainLease
    out = tmp_path / 'run.json'
    extra = tmp_path / 'short.yaml'
    body = ''.join(f'      {k.split(".", 1)[1]}: {v}\n' for k, v in SHORT.items()
                   if '.' not in k.split('.', 1)[1])
    extra.write_text('controller:\n  ros__parameters:\n    grasp:\n' + body +
                     '      analysis:\n        frequencies: [0.0]\n')
    with DomainLease() as lease:
        code = main(['bringup', '--composed', '--domain-id', str(lease.id), '--gap', '4e-6',
                     '--controller-params', str(extra), '--bag', str(tmp_path / 'bag'),
                     '--log-dir', str(tmp_path / 'logs'), '--json', str(out)])
    assert code == 0, capfd.readouterr().err[-2000:]
    summary = json.loads(out.read_text())
    assert summary['mode'] == 'composed' and summary['phase'] == 'done'
    assert summary['steps'] > 500 and summary['steps_per_s'] > 0
    assert (tmp_path / 'bag' / 'metadata.yaml').exists()
    # bad input: exit 2, one line, nothing started
    assert main(['bringup', '--duration', '-1']) == 2
    assert main(['bringup', '--cantilever-params', str(tmp_path / 'missing.yaml')]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert err[-1].startswith('piezo-force bringup: error: --cantilever-params')


def test_finger_node_wall_clock_mode_follows_its_reference(launcher, ros_node):
    """Hardware-like: no lockstep, a timer at the sample rate on the latest values (the
    tip simulated by a wall-clock cantilever, paired, without an object)."""
    import time

    from std_msgs.msg import Float64

    from piezo_force_control.nodes._running import spin_until, wait_for_matched
    from piezo_force_control.bringup.setup import config_path
    proc = launcher.start('finger', params_file=config_path('finger.yaml'),
                          parameters={'clock_mode': 'wall'})
    tips = launcher.start('cantilever', params_file=config_path('cantilever.yaml'),
                          parameters={'clock_mode': 'wall', 'paired_finger.enabled': True,
                                      'object.preset': 'none', 'start_timeout': 0.0,
                                      'voltage_drivers': ['*']})
    assert proc.wait_for_output('finger ready: wall', 60), proc.output()[-2000:]
    assert tips.wait_for_output('cantilever ready: wall', 60), tips.output()[-2000:]
    seen = []
    ros_node.create_subscription(Float64, 'finger/position',
                                 lambda m: seen.append((time.monotonic(), m.data)), 100)
    pub = ros_node.create_publisher(Float64, 'finger/position_reference', 10)
    assert wait_for_matched(ros_node, pub, 1, 30)
    assert spin_until(ros_node.executor, lambda: len(seen) > 10, 20)   # it runs by itself
    pub.publish(Float64(data=5e-6))
    assert spin_until(ros_node.executor,
                      lambda: seen and abs(seen[-1][1] - 5e-6) < 5e-8, 20), seen[-3:]
    # the finger keeps up with the wall clock: ~1 position per 1 ms tick
    t0 = time.monotonic()
    n0 = len(seen)
    spin_until(ros_node.executor, lambda: time.monotonic() - t0 > 1.0, 2.0)
    assert len(seen) - n0 > 200


def test_graph_matches_the_controller_to_a_soft_object_as_in_process(tmp_path):
    """Issue 14 on the graph: the controller node estimates the soft object at the squeeze
    and swaps to its matched design at the same sample as the in-process gripper; the
    bag equals the in-process run; the squeeze meets the specs."""
    from piezo_force_control.bringup.graph import run_graph
    setup = _setup(tmp_path, 'soft', preset='soft', **{'grasp.match.enabled': True})
    assert setup.matching
    result = run_graph(setup, log_dir=str(tmp_path / 'logs'))
    assert result.ok, result.error
    assert result.phase == 'done'
    assert result.counters['voltages_late'] == 0 and result.counters['voltages_missing'] == 0
    ref, seq = _check_reproduction(setup, tmp_path)
    decisions = ref.sequencer['object_match']
    assert len(decisions) == 1 and decisions[0]['design_stiffness'] is not None
    assert 200 < decisions[0]['estimate']['stiffness'] < 600      # the preset: 300 N/m
    fig = ref.figures()
    assert fig['response_time_s'] <= 0.010 and fig['overshoot'] <= 0.005


def test_graph_reproduces_the_in_process_gripper_on_a_loaded_machine(tmp_path):
    """Two CPU-bound processes (as many as this machine has cores) run through the whole
    graph run at the nodes' own priority: the lockstep still loses, repeats and reorders
    nothing, and the bag equals the in-process gripper sample for sample (issue 10). The
    object is the rigid one: its grasp overshoots by at most 0.2 % (issue 14; measured
    0.04 % since the tips are integrated together, 0.33 % while they were exchanged)."""
    import subprocess
    import sys

    from piezo_force_control.bringup.graph import run_graph
    burners = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
               for _ in range(max(2, os.cpu_count() or 2))]
    try:
        setup = _setup(tmp_path, 'loaded', preset='rigid')
        result = run_graph(setup, log_dir=str(tmp_path / 'logs'))
        still_burning = all(b.poll() is None for b in burners)
    finally:
        for burner in burners:
            burner.kill()
        for burner in burners:
            burner.wait(timeout=10)
    assert still_burning
    assert result.ok, result.error
    assert result.phase == 'done'
    assert result.counters['voltages_late'] == 0 and result.counters['voltages_missing'] == 0
    assert result.counters['finger_stamp_mismatch'] == 0
    ref, _ = _check_reproduction(setup, tmp_path)
    fig = ref.figures()
    # (the short regulate window of SHORT: the final value within 0.2 %)
    assert fig['overshoot'] <= 0.002 and fig['final'] == pytest.approx(8e-3, rel=2e-3), fig
