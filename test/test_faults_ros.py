"""Faults of the process tree: the terminal's Ctrl-C on a node, a SIGKILLed launcher."""
from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from ros_probes import read_until

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _children(pid: int) -> list[int]:
    """Every descendant of ``pid`` (from /proc/*/stat)."""
    parents = {}
    for name in os.listdir('/proc'):
        if name.isdigit():
            try:
                with open(f'/proc/{name}/stat', encoding='ascii', errors='replace') as stat:
                    parents[int(name)] = int(stat.read().rsplit(')', 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = [], [pid]
    while todo:
        parent = todo.pop()
        kids = [p for p, pp in parents.items() if pp == parent]
        out += kids
        todo += kids
    return out


@pytest.mark.ros
def test_ctrl_c_on_the_controller_is_quiet_in_every_process(ros_env, tmp_path):
    """The controller as ``ros2 run`` starts it, its design worker (idle until a retune)
    and a synthesis worker alive (a time limit no run designed before: a fresh design at
    start, not from the design cache); SIGINT to the whole process group (the terminal's
    Ctrl-C): exit 0, and no KeyboardInterrupt traceback from any of the processes."""
    from piezo_force_control.bringup.launch import find_executable
    exe = find_executable('controller')
    fresh = 10.0 + (time.time_ns() % 100_000) * 1e-6        # s, a cache miss
    proc = subprocess.Popen([exe, '--ros-args', '--params-file',
                             os.path.join(ROOT, 'config', 'controller.yaml'),
                             '-p', f'synthesis.time_limit:={fresh!r}'],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and len(_children(proc.pid)) < 2:
            time.sleep(0.2)          # the designer and the start's synthesis worker
        assert len(_children(proc.pid)) >= 2, _children(proc.pid)
        time.sleep(2.0)              # workers past their imports
        workers = _children(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    text = out.decode(errors='replace')
    assert proc.returncode == 0, text[-2000:]
    assert 'Traceback' not in text and 'KeyboardInterrupt' not in text, text[-3000:]
    deadline = time.monotonic() + 10
    while any(os.path.exists(f'/proc/{p}') for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in workers if os.path.exists(f'/proc/{p}')]


@pytest.mark.ros
def test_a_sigkilled_bringup_leaves_no_process_and_no_shm_file(tmp_path):
    """kill -9 of ``piezo-force bringup`` while its graph runs: its nodes notice and stop
    (bounded wait), sweeping what they can; the port files that were still mapped by a
    dying peer then are removed by the next launch in the domain (the issue's "or the next
    launch sweeps what no live process maps"), so nothing of the domain is left."""
    from piezo_force_control.bringup.launch import DomainLease, child_environment
    from piezo_force_control.fastdds import domain_shm_ports, shm_owned_by
    with DomainLease() as lease:
        env = child_environment(domain_id=lease.id, log_dir=tmp_path / 'ros_log')
        proc = subprocess.Popen([sys.executable, '-m', 'piezo_force_control.cli', 'bringup',
                                 '--duration', '60', '--no-record', '--domain-id',
                                 str(lease.id), '--log-dir', str(tmp_path / 'logs')],
                                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                start_new_session=True, cwd=str(tmp_path))
        try:
            seen = read_until(proc.stderr, 'all connections matched', 120)
            assert 'all connections matched' in seen, seen
            nodes = _children(proc.pid)
            # what the bringup process and its nodes own (lock): theirs to leave or remove;
            # what they only map may be a live peer's
            owned = shm_owned_by([proc.pid, *nodes])
            files = set().union(*owned.values())
            assert files, 'the nodes own no Fast DDS shm file?'
            # port files are named by port number, on the whole machine: once swept, a
            # participant of another run beside this one may create one of the same name
            # (seen with a bringup loop running): only the very files (inodes) count
            inodes = {}
            for name in os.listdir('/dev/shm'):
                with contextlib.suppress(OSError):
                    inodes[name] = os.stat(os.path.join('/dev/shm', name)).st_ino
            proc.kill()
            proc.wait(10)
            deadline = time.monotonic() + 30
            while [p for p in nodes if os.path.exists(f'/proc/{p}')] \
                    and time.monotonic() < deadline:
                time.sleep(0.1)
            assert not [p for p in nodes if os.path.exists(f'/proc/{p}')]
            ports = {f'fastrtps_port{p}' for p in domain_shm_ports(lease.id)}
            time.sleep(1.1)                      # the sweep leaves files younger than 1 s
            from piezo_force_control.bringup.launch import Launcher
            Launcher(domain_id=lease.id, log_dir=tmp_path / 'next').stop()   # the next launch
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                present = set()
                for name in os.listdir('/dev/shm'):
                    with contextlib.suppress(OSError):
                        if os.stat(os.path.join('/dev/shm', name)).st_ino == \
                                inodes.get(name):
                            present.add(name)            # the same file, still there
                left = sorted(n for n in present
                              if n in files or n.split('_el')[0].split('_sl')[0] in files
                              or n.split('_el')[0].split('_sl')[0] in ports
                              or n.removeprefix('sem.').removesuffix('_mutex') in ports)
                if not left:
                    break
                time.sleep(0.2)
            assert not left, left
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
            for pid in _children(proc.pid):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.ros
@pytest.mark.parametrize('topic, named', [
    ('cantilever/voltage', r'/cantilever/voltage: \d+ voltages from another publisher '
     r'ignored \(/intruder \(gid ([0-9a-f]{2}\.){15}[0-9a-f]{2}, pid (\d+)\): \d+\); only '
     r'controller, identifier may drive the piezo'),
    ('finger/actuation', r'/finger/actuation: \d+ actuations from another publisher '
     r'ignored \(/intruder \(gid ([0-9a-f]{2}\.){15}[0-9a-f]{2}, pid (\d+)\): \d+\); only '
     r'finger may drive the finger')])
def test_an_intruder_on_a_command_topic_is_ignored_and_named_by_bringup(ros_env, tmp_path,
                                                                       topic, named):
    """Issue 11, one driver: a node publishing 50 (V on cantilever/voltage; m of psi_f on
    the paired finger's finger/actuation) every 2 ms through the run. The cantilever
    ignores it (the bag's force is the in-process twin's to the bit: the baseline),
    bringup's error names it (node, GID, PID) and the run exits 1 (ok false) with the bag
    finalized. The intruder is matched before the lockstep starts (the cantilever awaits
    its force subscription, which it makes once the gripper's readers of its topic are
    matched): it is seen whatever the machine's load (issue 25: with another graph
    running beside it, it was not yet matched when the short run ended)."""
    import numpy as np

    from piezo_force_control.bag import read_bag
    from piezo_force_control.bringup.graph import run_graph
    from piezo_force_control.bringup.setup import GripperSetup, run_in_process
    from ros_probes import read_until, start_intruder
    duration = 0.3
    setup = GripperSetup.default(object_preset='flexible', grasp=False, duration=duration,
                                 bag=str(tmp_path / 'bag'),
                                 overrides={'cantilever': {'start_subscribers': 4}})
    intruder = start_intruder(ros_env, 'intruder', topic, 'float64', 2)   # +recorder
    try:
        result = run_graph(setup, domain_id=int(ros_env['ROS_DOMAIN_ID']),
                           log_dir=str(tmp_path / 'logs'))
        said = read_until(intruder.stdout, 'sent 2\n', 10)
    finally:
        intruder.kill()
        intruder.wait(10)
    print('bringup error:', result.error)
    assert 'matched 2' in said and 'sent 2\n' in said, said
    assert not result.ok
    match = re.search(named, result.error)
    assert match, result.error
    assert int(match.group(2)) == intruder.pid
    assert result.counters.get('finger_stamp_mismatch', 0) == 0, result.counters
    force = read_bag(str(tmp_path / 'bag'), strict=True)['cantilever/force'].values
    twin, _ = run_in_process(setup, steps=force.size)
    assert force.size == int(round(duration * 1e4))
    assert np.array_equal(force, twin.force)                # the baseline, to the bit
