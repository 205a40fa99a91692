"""The process launcher and domain allocator (piezo_force_control.bringup.launch), with the
``echo`` node started through the ament index as ``ros2 run`` does."""
from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from piezo_force_control.errors import InputError
from piezo_force_control.bringup.launch import (VALID_DOMAIN_IDS, DomainLease, Launcher,
                                                NodeCrashed, find_executable, pid_alive,
                                                ros_arguments)
from piezo_force_control.fastdds import leaked_shm

READY = r'echo ready'


# --- helpers -----------------------------------------------------------------------

class Pinger:
    """Publishes ``ping`` and collects ``pong`` on a test-process node."""

    def __init__(self, node):
        from std_msgs.msg import Float64
        self.node = node
        self.msg = Float64
        self.replies: list[float] = []
        self.pub = node.create_publisher(Float64, 'ping', 10)
        self.sub = node.create_subscription(Float64, 'pong',
                                            lambda m: self.replies.append(m.data), 10)

    def wait_matched(self, timeout: float = 15.0) -> bool:
        from piezo_force_control.nodes._running import wait_for_matched
        return (wait_for_matched(self.node, self.pub, 1, timeout)
                and wait_for_matched(self.node, self.sub, 1, timeout))

    def ping(self, value: float, timeout: float = 10.0, retry: float = 0.5) -> float | None:
        """The first reply to ``value`` (re-sent every ``retry`` s: until the echo's
        publisher has matched our subscription, its answers go nowhere)."""
        import time

        from piezo_force_control.nodes._running import spin_until
        before = len(self.replies)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.pub.publish(self.msg(data=value))
            if spin_until(self.node.executor, lambda: len(self.replies) > before,
                          min(retry, max(0.0, deadline - time.monotonic()))):
                return self.replies[before]
        return None


def our_leftovers(processes) -> list[str]:
    """Shared-memory files that the started processes owned and leaked: still there,
    with no live owner and no live process mapping them."""
    return leaked_shm(name for process in processes for name in process.shm_files)


# --- no ROS ------------------------------------------------------------------------

def test_domain_leases_are_unique_across_processes():
    leases = [DomainLease() for _ in range(6)]
    try:
        ids = [lease.id for lease in leases]
        assert len(set(ids)) == 6
        assert all(i in VALID_DOMAIN_IDS and i != 0 for i in ids)
        code = textwrap.dedent('''
            import json
            from piezo_force_control.bringup.launch import DomainLease
            leases = [DomainLease() for _ in range(6)]
            print(json.dumps([lease.id for lease in leases]))
        ''')
        env = dict(os.environ)
        env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
        out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                             text=True, timeout=60, check=True).stdout
        others = json.loads(out.strip().splitlines()[-1])
        assert len(set(others)) == 6
        assert not set(others) & set(ids)
    finally:
        for lease in leases:
            lease.release()
    # released ids can be taken again (the lock goes with the fd)
    again = DomainLease(candidates=[ids[0]])
    assert again.id == ids[0]
    again.release()


def test_ros_arguments_command_line(tmp_path):
    params = tmp_path / 'p.yaml'
    params.write_text('echo:\n  ros__parameters:\n    gain: 2.0\n')
    args = ros_arguments(node_name='echo2', namespace='gripper1', params_file=params,
                         parameters={'gain': 3.0, 'crash_on_nan': True, 'mode': 'lockstep',
                                     'label': '1.0', 'n': 4, 'v': [1.0, 2.5]},
                         remappings={'ping': 'in'})
    assert args == ['--ros-args', '-r', '__node:=echo2', '-r', '__ns:=/gripper1',
                    '-r', 'ping:=in', '--params-file', str(params),
                    '-p', 'gain:=3.0', '-p', 'crash_on_nan:=true', '-p', 'mode:="lockstep"',
                    '-p', 'label:="1.0"', '-p', 'n:=4', '-p', 'v:=[1.0, 2.5]']
    assert ros_arguments() == []
    with pytest.raises(InputError, match='missing.yaml: params file not found'):
        ros_arguments(params_file=tmp_path / 'missing.yaml')


def test_find_executable_uses_the_ament_index():
    from ament_index_python.packages import get_package_prefix
    path = find_executable('echo')
    assert path == os.path.join(get_package_prefix('piezo_force_control'), 'lib',
                                'piezo_force_control', 'echo')
    assert os.access(path, os.X_OK)
    with pytest.raises(InputError, match='no executable "no_such_node"'):
        find_executable('no_such_node')


def test_stop_escalates_to_sigterm_sigkill_and_kills_the_group(tmp_path):
    ignore_int = ('import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); '
                  'print("up", flush=True); time.sleep(120)')
    ignore_all = ('import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); '
                  'signal.signal(signal.SIGTERM, signal.SIG_IGN); '
                  'print("up", flush=True); time.sleep(120)')
    # 2 s per stage: the shell that obeys SIGINT must be scheduled within it on a loaded
    # machine (0.5 s failed twice in a full run at load 4-7)
    with Launcher(log_dir=tmp_path, stop_timeout=2.0) as launch:
        stubborn = launch.start_command([sys.executable, '-c', ignore_int], name='stubborn')
        deaf = launch.start_command([sys.executable, '-c', ignore_all], name='deaf')
        # a shell whose child would outlive it if only the PID were killed
        parent = launch.start_command(['bash', '-c', 'sleep 120 & echo $! ; wait'],
                                      name='parent')
        for process in (stubborn, deaf):
            assert process.wait_for_output('up', 30), process.output()
        grandchild = int(parent.wait_for_output(r'(\d+)', 30).group(1))
        assert pid_alive(grandchild)
        report = launch.stop()
    results = {r.name: r for r in report.results}
    assert results['stubborn'].returncode == -signal.SIGTERM
    assert results['stubborn'].stopped_with == 'SIGTERM'
    assert results['deaf'].returncode == -signal.SIGKILL
    assert results['deaf'].stopped_with == 'SIGKILL'
    assert results['parent'].stopped_with == 'SIGINT'
    assert not report.ok and len(report.failures()) == 3 - (results['parent'].returncode == 0)
    assert not any(pid_alive(pid) for pid in launch.pids)
    assert not pid_alive(grandchild)
    assert launch.stop() is report          # idempotent


def test_context_manager_stops_processes_on_exception(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with Launcher(log_dir=tmp_path) as launch:
            sleeper = launch.start_command([sys.executable, '-c', 'import time; time.sleep(120)'],
                                           name='sleeper')
            raise KeyboardInterrupt
    assert sleeper.returncode is not None
    assert not pid_alive(sleeper.pid)


# --- with ROS ----------------------------------------------------------------------

@pytest.mark.ros
def test_echo_node_runs_and_sigint_stops_it_with_exit_0(launcher, ros_node):
    echo = launcher.start('echo', parameters={'gain': 2.0})
    assert echo.argv[0] == find_executable('echo')
    assert echo.wait_for_output(READY, 30), echo.output()
    pinger = Pinger(ros_node)
    assert pinger.wait_matched()
    assert pinger.ping(1.25) == 2.5
    assert pinger.ping(-4.0) == -8.0
    launcher.check()                         # still running: no exception
    result = launcher.stop_process(echo)
    assert result.returncode == 0, result.describe()
    assert result.stopped_with == 'SIGINT'
    assert re.search(r'echo stopping after [2-9]\d* pings', echo.output()), echo.output()
    assert 'Traceback' not in echo.output()
    assert echo.shm_files, 'the launcher saw no shared memory of the node'
    assert our_leftovers([echo]) == []


@pytest.mark.ros
def test_two_domains_do_not_see_each_other(tmp_path):
    import rclpy
    from piezo_force_control.nodes._running import close_executor, make_executor

    with DomainLease() as lease_a, DomainLease() as lease_b, \
            Launcher(domain_id=lease_a.id, log_dir=tmp_path / 'a') as launch_a, \
            Launcher(domain_id=lease_b.id, log_dir=tmp_path / 'b') as launch_b:
        assert lease_a.id != lease_b.id
        echo_a = launch_a.start('echo', parameters={'gain': 1.0})
        echo_b = launch_b.start('echo', parameters={'gain': 10.0})
        probes = []
        try:
            for label, lease in (('a', lease_a), ('b', lease_b)):
                context = rclpy.Context()
                rclpy.init(context=context, domain_id=lease.id)
                node = rclpy.create_node(f'probe_{label}', context=context)
                executor = make_executor('events', context=context)
                executor.add_node(node)          # node.executor is a weak reference
                probes.append((context, executor, node, Pinger(node)))
            (_, _, node_a, ping_a), (_, _, node_b, ping_b) = probes
            assert ping_a.wait_matched() and ping_b.wait_matched()
            assert ping_b.ping(1.0) == 10.0
            assert ping_a.ping(1.0) == 1.0
            assert ping_b.ping(2.0) == 20.0
            # each probe got only its own echo's answers, and sees one echo only
            assert set(ping_a.replies) == {1.0} and set(ping_b.replies) == {10.0, 20.0}
            assert node_a.count_publishers('pong') == 1
            assert node_b.count_publishers('pong') == 1
            # node names travel on their own discovery topic and can lag the matched
            # endpoints under load: wait (bounded) for the graph to list them
            deadline = time.monotonic() + 15.0
            while ('echo' not in [n for n, _ in node_a.get_node_names_and_namespaces()]
                   and time.monotonic() < deadline):
                time.sleep(0.05)
            assert [n for n, _ in node_a.get_node_names_and_namespaces()].count('echo') == 1
        finally:
            for context, executor, node, _ in probes:
                close_executor(executor, [node])
                context.try_shutdown()
        report_a, report_b = launch_a.stop(), launch_b.stop()
    assert report_a.ok and report_b.ok, report_a.summary() + report_b.summary()
    assert our_leftovers([echo_a]) == []
    assert our_leftovers([echo_b]) == []


@pytest.mark.ros
def test_crashing_node_is_reported_with_its_stderr(launcher, ros_node):
    echo = launcher.start('echo', parameters={'crash_on_nan': True})
    assert echo.wait_for_output(READY, 30), echo.output()
    pinger = Pinger(ros_node)
    assert pinger.wait_matched()
    assert pinger.ping(3.0) == 3.0
    pinger.pub.publish(pinger.msg(data=math.nan))
    assert launcher.wait_for_exit(echo, 30) is not None
    # wait_for_exit marked it as expected; a fresh check must name it as crashed:
    echo.stop_requested = False
    with pytest.raises(NodeCrashed) as info:
        launcher.check()
    message = str(info.value)
    assert f'echo (pid {echo.pid}): exit code 1' in message
    assert 'RuntimeError: echo: NaN ping received with crash_on_nan set' in message
    report = launcher.stop()
    assert not report.ok
    assert report.returncodes == {'echo': 1}
    assert 'Traceback (most recent call last)' in report.summary()
    assert our_leftovers([echo]) == []


@pytest.mark.ros
def test_sigkilled_node_leaks_no_shared_memory(launcher, ros_node):
    echo = launcher.start('echo')
    assert echo.wait_for_output(READY, 30), echo.output()
    pinger = Pinger(ros_node)
    assert pinger.wait_matched()
    assert pinger.ping(5.0) == 5.0
    segments = set(echo.shm_files)
    assert any('port' not in n for n in segments), segments   # its participant segment
    assert segments <= set(os.listdir('/dev/shm'))
    os.kill(echo.pid, signal.SIGKILL)        # no chance to clean up after itself
    assert echo.wait(30) == -signal.SIGKILL
    assert segments <= set(os.listdir('/dev/shm')), 'expected a leak to clean'
    report = launcher.stop()
    assert report.returncodes == {'echo': -signal.SIGKILL}
    own_segments = {name for name in segments if 'port' not in name}
    assert own_segments <= set(report.shm_removed)       # removed although we map them
    assert our_leftovers([echo]) == []                    # ports we still map stay


@pytest.mark.ros
@pytest.mark.slow
def test_repeated_start_stop_leaves_nothing_behind(launcher, ros_node):
    """Ten start / ping / SIGINT cycles (and one SIGKILL) in one domain: every exit is
    clean and no PID or owned shared-memory file outlives its cycle."""
    processes = []
    for cycle in range(10):
        echo = launcher.start('echo', parameters={'gain': float(cycle + 1)})
        processes.append(echo)
        assert echo.wait_for_output(READY, 30), echo.output()
        pinger = Pinger(ros_node)
        assert pinger.wait_matched()
        assert pinger.ping(2.0) == 2.0 * (cycle + 1)
        ros_node.destroy_subscription(pinger.sub)
        ros_node.destroy_publisher(pinger.pub)
        if cycle == 5:
            os.kill(echo.pid, signal.SIGKILL)
            assert echo.wait(30) == -signal.SIGKILL
        result = launcher.stop_process(echo)
        assert result.returncode == (-signal.SIGKILL if cycle == 5 else 0), result.describe()
        assert not pid_alive(echo.pid)
        assert our_leftovers([echo]) == []
    assert len({p.name for p in processes}) == 10          # echo, echo-1, ... echo-9


@pytest.mark.ros
def test_nodes_stop_when_their_launcher_is_killed(ros_env, tmp_path):
    """A launcher killed with SIGKILL cannot stop its nodes: they notice and exit."""
    code = textwrap.dedent(f'''
        import time
        from piezo_force_control.bringup.launch import Launcher
        launch = Launcher(log_dir={str(tmp_path)!r})
        echo = launch.start('echo')
        assert echo.wait_for_output('echo ready', 60)
        print(echo.pid, flush=True)
        time.sleep(120)
    ''')
    parent = subprocess.Popen([sys.executable, '-c', code], env=ros_env, text=True,
                              stdout=subprocess.PIPE, start_new_session=True)
    echo_pid = None
    try:
        echo_pid = int(parent.stdout.readline())
        assert pid_alive(echo_pid)
        parent.kill()
        parent.wait(30)
        deadline = time.monotonic() + 30
        while pid_alive(echo_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not pid_alive(echo_pid)
        assert 'echo stopping after 0 pings' in (tmp_path / 'echo.stderr.log').read_text()
    finally:
        parent.kill()
        parent.wait(30)
        parent.stdout.close()
        if echo_pid is not None and pid_alive(echo_pid):
            os.kill(echo_pid, signal.SIGKILL)
