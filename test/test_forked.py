"""Forked node starts (bringup/forked.py): the child is the executable's process.

Each case runs in a fresh interpreter (a pytest process that imported rclpy has its
tracing threads and must not fork): a driver script forks a small entry point of a
module written here and prints what it saw as JSON.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap

import pytest

from piezo_force_control.bringup.forked import entry_point

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CHILD_MODULE = '''
import atexit, json, os, signal, sys, time

def report():
    with open(os.environ['REPORT'], 'w') as out:
        json.dump({'argv': sys.argv, 'env': dict(os.environ), 'pid': os.getpid(),
                   'sid': os.getsid(0), 'pgid': os.getpgid(0),
                   'stdin': os.readlink('/proc/self/fd/0'),
                   'comm': open('/proc/self/comm').read().strip(),
                   'sigterm_default': signal.getsignal(signal.SIGTERM) == signal.SIG_DFL},
                  out)
    print('to stdout'); print('to stderr', file=sys.stderr)
    return 3

def fail():
    raise RuntimeError('boom in the child')

def message():
    sys.exit('a message')

def wait():
    print('waiting', flush=True)
    try:
        time.sleep(30)
    except KeyboardInterrupt:
        return 7
    return 0
'''

DRIVER = '''
import atexit, json, os, signal, sys, time
from piezo_force_control.bringup.forked import ForkedProcess, can_fork
atexit.register(lambda: open(os.environ['PARENT_ATEXIT'], 'a').write(str(os.getpid()) + ' '))
case, work = sys.argv[1], sys.argv[2]
print('can_fork', can_fork(), file=sys.stderr)
out = os.open(os.path.join(work, 'out.log'), os.O_WRONLY | os.O_CREAT, 0o644)
err = os.open(os.path.join(work, 'err.log'), os.O_WRONLY | os.O_CREAT, 0o644)
env = {'REPORT': os.path.join(work, 'report.json'), 'PYTHONPATH': work, 'ONLY': 'this'}
child = ForkedProcess('childmod:' + case, ['/somewhere/lib/pkg/mynode', '--ros-args', '-p', 'a:=1'],
                      env, out, err, cwd=work)
if case == 'wait':
    deadline = time.monotonic() + 20
    while 'waiting' not in open(os.path.join(work, 'out.log')).read():
        assert time.monotonic() < deadline
        time.sleep(0.01)
    child.send_signal(signal.SIGINT)
try:
    child.wait(0.001 if case == 'timeout' else None)
except Exception as exc:
    print(json.dumps({'timeout': type(exc).__name__}))
    child.send_signal(signal.SIGTERM)
    child.wait(20)
print(json.dumps({'pid': child.pid, 'code': child.returncode, 'poll': child.poll()}))
'''


def _fork(tmp_path, case: str) -> tuple[dict, subprocess.CompletedProcess]:
    (tmp_path / 'childmod.py').write_text(CHILD_MODULE)
    (tmp_path / 'driver.py').write_text(DRIVER)
    env = dict(os.environ, PARENT_ATEXIT=str(tmp_path / 'atexit.txt'),
               PYTHONPATH=os.pathsep.join([ROOT, str(tmp_path)]))
    proc = subprocess.run([sys.executable, str(tmp_path / 'driver.py'), case, str(tmp_path)],
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc


def test_the_child_is_the_executable_s_process(tmp_path):
    result, proc = _fork(tmp_path, 'report')
    assert 'can_fork True' in proc.stderr          # a fresh interpreter, one thread
    assert result['code'] == 3 and result['poll'] == 3
    seen = json.loads((tmp_path / 'report.json').read_text())
    assert seen['pid'] == result['pid']
    assert seen['argv'] == ['/somewhere/lib/pkg/mynode', '--ros-args', '-p', 'a:=1']
    assert seen['env'] == {'REPORT': str(tmp_path / 'report.json'),
                           'PYTHONPATH': str(tmp_path), 'ONLY': 'this'}   # exactly it
    assert seen['sid'] == seen['pid'] == seen['pgid']      # its own session and group
    assert seen['stdin'] == '/dev/null'
    assert seen['comm'] == 'mynode'
    assert seen['sigterm_default']
    assert (tmp_path / 'out.log').read_text() == 'to stdout\n'
    assert (tmp_path / 'err.log').read_text() == 'to stderr\n'
    # the parent's atexit ran once, in the parent only (the child left with os._exit)
    written = (tmp_path / 'atexit.txt').read_text().split()
    assert len(written) == 1 and written[0] != str(result['pid'])


@pytest.mark.parametrize('case, code, stderr', [
    ('fail', 1, r'RuntimeError: boom in the child'),
    ('message', 1, r'^a message$'),
    ('wait', 7, r'^$'),                      # SIGINT is a KeyboardInterrupt in the child
])
def test_exit_codes_and_errors_reach_the_parent(tmp_path, case, code, stderr):
    result, _ = _fork(tmp_path, case)
    assert result['code'] == code
    assert re.search(stderr, (tmp_path / 'err.log').read_text().strip(), re.M)


def test_a_bounded_wait_times_out_like_popen_and_sigterm_ends_it(tmp_path):
    result, proc = _fork(tmp_path, 'timeout')
    first = json.loads(proc.stdout.strip().splitlines()[0])
    assert first == {'timeout': 'TimeoutExpired'}
    assert result['code'] == -signal.SIGTERM


def test_no_fork_once_rclpy_is_loaded():
    """rclpy's tracing library starts threads when it loads: the launcher then execs."""
    code = ('import os\nfrom piezo_force_control.bringup.forked import can_fork\n'
            'a = can_fork()\nimport rclpy\nfrom rclpy.node import Node\n'
            'print(a, can_fork(), len(os.listdir("/proc/self/task")))')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ, PYTHONPATH=ROOT))
    assert proc.returncode == 0, proc.stderr
    before, after, threads = proc.stdout.split()
    assert before == 'True'
    assert after == ('True' if threads == '1' else 'False')


def test_entry_points_are_the_console_scripts_of_setup_py():
    with open(os.path.join(ROOT, 'setup.py'), encoding='utf-8') as stream:
        scripts = dict(re.findall(r"'([\w-]+) = ([\w.]+:\w+)'", stream.read()))
    assert scripts['cantilever'] == 'piezo_force_control.nodes.cantilever:main'
    for name, target in scripts.items():
        assert entry_point(name, 'piezo_force_control') == target
    assert entry_point('no_such_node', 'piezo_force_control') is None
    assert entry_point('cantilever', 'no_such_package') is None


@pytest.mark.ros
@pytest.mark.parametrize('no_fork', ['', '1'])
def test_bringup_forks_its_nodes_and_the_run_is_the_same(tmp_path, no_fork):
    """``piezo-force bringup`` forks cantilever, finger and controller (a fresh process,
    one thread until its probe), or with PIEZO_FORCE_NO_FORK=1 execs them: the lockstep
    is intact and the nodes log as before either way."""
    from piezo_force_control.bringup.launch import DomainLease
    from piezo_force_control.contract import NO_FORK_ENV
    with DomainLease() as lease:
        proc = subprocess.run(
            [sys.executable, '-m', 'piezo_force_control.cli', 'bringup', '--no-record',
             '--duration', '0.02', '--domain-id', str(lease.id), '--log-dir',
             str(tmp_path / 'logs'), '--json', str(tmp_path / 'run.json')],
            capture_output=True, text=True, timeout=180,
            env=dict(os.environ, **{NO_FORK_ENV: no_fork}))
    assert proc.returncode == 0, proc.stderr[-2000:]
    run = json.loads((tmp_path / 'run.json').read_text())
    assert set(run['forked']) == (set() if no_fork else {'cantilever', 'finger',
                                                          'controller'}), run['forked']
    assert run['counters']['cantilever_steps'] == 200
    assert all(run['counters'][k] == 0 for k in ('voltages_late', 'voltages_missing',
                                                   'finger_answers_missing'))
    assert set(run['returncodes'].values()) == {0}
    for node in ('cantilever', 'finger', 'controller'):
        log = (tmp_path / 'logs' / f'{node}.stderr.log').read_text()
        assert f'[{node}]: {node} ready' in log and 'stopped after' in log
    # each node's own ROS log file, named after its own PID
    for pid in run['pids'].values():
        assert any(name.startswith(f'python_{pid}_') or name.startswith(f'mynode_{pid}')
                   or f'_{pid}_' in name for name in os.listdir(tmp_path / 'logs')), pid
