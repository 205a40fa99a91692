"""The bare rclpy ping-pong ceiling, and the cantilever node's lockstep rate against it.

A Float64 ``ping`` answered by the ``echo`` node with ``pong``; the next ping goes out from
the pong callback, so one round trip is one lockstep step of a two-node loop (controller
answers force sample with voltage). Measured, after discovery and a warm-up:

- two processes (bench process ⇄ ``echo`` started as ``ros2 run`` does), both on the
  SingleThreadedExecutor, then both on the EventsExecutor;
- one process, both nodes on one EventsExecutor (and on one SingleThreadedExecutor);
- the ``cantilever`` node in lockstep driven by this process as the controller would be
  (one voltage per force sample), as a ratio to the two-process EventsExecutor ping-pong
  measured in the same run (the ceiling a lockstep graph can reach on this machine).

Round trips/s, median and tail round-trip times (µs).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import statistics
import sys
import tempfile
import time

try:
    import bench  # noqa: F401
except ImportError:                                    # run as a script from bench/
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

ROUND_TRIPS = 5000
WARMUP = 300


def _stats(durations_ns: list[int], seconds: float) -> dict:
    us = sorted(d / 1e3 for d in durations_ns)
    n = len(us)
    return {
        'round_trips': n,
        'seconds': seconds,
        'round_trips_per_s': n / seconds if seconds > 0 else None,
        'median_us': statistics.median(us),
        'p90_us': us[int(0.9 * (n - 1))],
        'p99_us': us[int(0.99 * (n - 1))],
        'max_us': us[-1],
    }


class _Pinger:
    """Sends ``ping`` k+1 from the callback of ``pong`` k; times every round trip."""

    def __init__(self, node, total: int):
        from rclpy.task import Future
        from std_msgs.msg import Float64
        self.msg = Float64()
        self.total = total
        self.count = 0
        self.times: list[int] = []
        self.done = Future()
        self.pub = node.create_publisher(Float64, 'ping', 10)
        self.sub = node.create_subscription(Float64, 'pong', self._on_pong, 10)
        self._sent = 0

    def _send(self) -> None:
        self.msg.data = float(self.count)
        self._sent = time.perf_counter_ns()
        self.pub.publish(self.msg)

    def _on_pong(self, msg) -> None:
        self.times.append(time.perf_counter_ns() - self._sent)
        self.count += 1
        if self.count >= self.total:
            self.done.set_result(True)
        else:
            self._send()

    def start(self) -> None:
        self._send()


def _spin_until_done(executor, future, timeout: float) -> bool:
    # Finite spins only: EventsExecutor.spin() without a timeout hangs in rclpy 7.1.6.
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        executor.spin_until_future_complete(future, timeout_sec=min(2.0, timeout))
    return future.done()


def _ping_pong(executor, node, round_trips: int, timeout: float = 120.0) -> dict:
    """Warm-up, then ``round_trips`` timed round trips; the stats dict."""
    from piezo_force_control.nodes._running import wait_for_matched
    warm = _Pinger(node, WARMUP)
    if not (wait_for_matched(node, warm.pub, 1, 30) and wait_for_matched(node, warm.sub, 1, 30)):
        raise RuntimeError('ping-pong: echo not matched within 30 s')
    warm.start()
    if not _spin_until_done(executor, warm.done, timeout):
        raise RuntimeError(f'ping-pong warm-up: {warm.count}/{WARMUP} replies')
    node.destroy_subscription(warm.sub)
    node.destroy_publisher(warm.pub)
    timed = _Pinger(node, round_trips)
    if not (wait_for_matched(node, timed.pub, 1, 30)
            and wait_for_matched(node, timed.sub, 1, 30)):
        raise RuntimeError('ping-pong: echo not matched again within 30 s')
    start = time.perf_counter()
    timed.start()
    if not _spin_until_done(executor, timed.done, timeout):
        raise RuntimeError(f'ping-pong: {timed.count}/{round_trips} replies in {timeout} s')
    return _stats(timed.times, time.perf_counter() - start)


def _set_data(msg, value) -> None:
    msg.data = value


@contextlib.contextmanager
def ros_session(domain_id: int, name: str, kind: str = 'events'):
    """``(context, node, executor)`` of this process in ``domain_id``: a fresh rclpy
    context, one node called ``name`` on executor ``kind``; all shut down after."""
    import rclpy

    from piezo_force_control.nodes._running import close_executor, make_executor
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node(name, context=context)
        executor = make_executor(kind, context=context)
        executor.add_node(node)
        try:
            yield context, node, executor
        finally:
            close_executor(executor, [node])
    finally:
        context.try_shutdown()


def two_process(kind: str, round_trips: int, work: str) -> dict:
    """Bench process ⇄ ``echo`` process, both on executor ``kind``."""
    from piezo_force_control.nodes._running import EXECUTOR_ENV
    from piezo_force_control.bringup.launch import DomainLease, Launcher
    with DomainLease() as lease, Launcher(domain_id=lease.id,
                                          log_dir=os.path.join(work, f'two_{kind}')) as launch:
        echo = launch.start('echo', env={EXECUTOR_ENV: kind})
        if not echo.wait_for_output('echo ready', 60):
            raise RuntimeError(f'echo did not start: {echo.output()[-500:]}')
        with ros_session(lease.id, 'pinger', kind) as (_, node, executor):
            result = _ping_pong(executor, node, round_trips)
        report = launch.stop()
        if not report.ok:
            raise RuntimeError(report.summary())
    return result


def one_process(kind: str, round_trips: int) -> dict:
    """``echo`` and the pinger as two nodes on one executor in this process."""
    from piezo_force_control.nodes.echo import EchoNode
    from piezo_force_control.bringup.launch import DomainLease
    with DomainLease() as lease, ros_session(lease.id, 'pinger', kind) as (context, node,
                                                                            executor):
        echo = EchoNode(context=context)
        executor.add_node(echo)
        result = _ping_pong(executor, node, round_trips)
        executor.remove_node(echo)       # (ros_session closes the executor)
        echo.destroy_node()
    return result


def cantilever_lockstep(steps: int, work: str, raw_driver: bool = False) -> dict:
    """The ``cantilever`` node (config/cantilever.yaml, hysteresis and creep on) in
    lockstep, driven by this process as a controller would be: one Float64 voltage per
    WrenchStamped force sample, on the EventsExecutor; with standard rclpy messages, or
    (``raw_driver``) serialized ones as the cantilever node itself uses."""
    import numpy as np
    from ament_index_python.packages import get_package_share_directory
    from geometry_msgs.msg import WrenchStamped
    from rclpy.task import Future
    from std_msgs.msg import Float64

    from piezo_force_control.nodes._wire import CdrTemplate, wrench_stamped_from_cdr
    from piezo_force_control.nodes._running import wait_for_matched
    from piezo_force_control.bringup.launch import DomainLease, Launcher

    params = os.path.join(get_package_share_directory('piezo_force_control'), 'config',
                          'cantilever.yaml')
    rate = 10_000.0
    total = WARMUP + steps
    voltage = 30.0 + 20.0 * np.sin(2 * np.pi * 5.0 * np.arange(total) / rate)
    with DomainLease() as lease, Launcher(domain_id=lease.id,
                                          log_dir=os.path.join(work, 'cantilever')) as launch:
        node_proc = launch.start('cantilever', params_file=params,
                                 parameters={'clock_mode': 'lockstep', 'sample_rate': rate,
                                             'duration': total / rate})
        with ros_session(lease.id, 'driver') as (_, node, executor):
            arrivals: list[int] = []
            done = Future()
            out = Float64()
            pub = node.create_publisher(Float64, 'cantilever/voltage', 100)

            cdr = CdrTemplate(Float64(), {'data': ('d', _set_data)})
            values = [float(v) for v in voltage]

            def on_force(msg: WrenchStamped) -> None:
                k = len(arrivals)
                arrivals.append(time.perf_counter_ns())
                if k + 1 >= total:
                    done.set_result(True)
                out.data = values[k]
                pub.publish(out)

            def on_force_raw(data: bytes) -> None:
                k = len(arrivals)
                arrivals.append(time.perf_counter_ns())
                wrench_stamped_from_cdr(data)
                if k + 1 >= total:
                    done.set_result(True)
                pub.publish(cdr.pack(data=values[k]))

            sub = node.create_subscription(WrenchStamped, 'cantilever/force',
                                           on_force_raw if raw_driver else on_force, 100,
                                           raw=raw_driver)
            if not (wait_for_matched(node, pub, 1, 60) and wait_for_matched(node, sub, 1, 60)):
                raise RuntimeError(f'cantilever not matched: {node_proc.output()[-500:]}')
            if not _spin_until_done(executor, done, 120.0):
                raise RuntimeError(f'cantilever lockstep: {len(arrivals)}/{total} samples; '
                                   f'{node_proc.output()[-500:]}')
        code = launch.wait_for_exit(node_proc, 30)
        report = launch.stop()
        if code != 0 or not report.ok:
            raise RuntimeError(report.summary())
    timed = arrivals[WARMUP - 1:]
    stats = _stats([b - a for a, b in zip(timed, timed[1:])], (timed[-1] - timed[0]) / 1e9)
    stats = {('steps' if k == 'round_trips' else k.replace('round_trips', 'steps')): v
             for k, v in stats.items()}
    stats['summary'] = node_proc.wait_for_output(r'stopped after .*', 5).group(0)
    return stats


def _median_of(runs: list[dict], key: str) -> float:
    return statistics.median(run[key] for run in runs)


def run(quick: bool = False) -> dict:
    """All measurements; the ceiling and the cantilever are measured alternately
    (``repeats`` times) so that both see the same machine load, and the medians of the
    repeats are compared (the machine is shared: single runs vary by 2x)."""
    round_trips = 1000 if quick else ROUND_TRIPS
    repeats = 1 if quick else 3
    work = tempfile.mkdtemp(prefix='bench_ros_')
    results: dict = {'round_trips': round_trips, 'warmup_round_trips': WARMUP,
                     'repeats': repeats,
                     'message': 'std_msgs/Float64, reliable, depth 10, Fast DDS (SHM)'}
    results['ping_pong_two_process_single'] = two_process('single', round_trips, work)
    results['ping_pong_one_process_events'] = one_process('events', round_trips)
    results['ping_pong_one_process_single'] = one_process('single', round_trips)
    ceilings, cantilevers, raw_drivers = [], [], []
    for _ in range(repeats):
        ceilings.append(two_process('events', round_trips, work))
        cantilevers.append(cantilever_lockstep(round_trips, work))
        raw_drivers.append(cantilever_lockstep(round_trips, work, raw_driver=True))
    median_run = sorted(ceilings, key=lambda r: r['round_trips_per_s'])[len(ceilings) // 2]
    results['ping_pong_two_process_events'] = median_run
    results['ping_pong_two_process_events_runs_per_s'] = [r['round_trips_per_s']
                                                         for r in ceilings]
    ceiling = _median_of(ceilings, 'round_trips_per_s')
    ceiling_median_us = _median_of(ceilings, 'median_us')
    results['ceiling_round_trips_per_s'] = ceiling
    results['events_vs_single_two_process'] = (
        ceiling / results['ping_pong_two_process_single']['round_trips_per_s'])
    for name, runs in (('cantilever_lockstep', cantilevers),
                       ('cantilever_lockstep_raw_driver', raw_drivers)):
        rate = _median_of(runs, 'steps_per_s')
        results[name] = sorted(runs, key=lambda r: r['steps_per_s'])[len(runs) // 2]
        results[name + '_runs_per_s'] = [r['steps_per_s'] for r in runs]
        results[name + '_ratio_to_ceiling'] = rate / ceiling
        results[name + '_median_step_ratio'] = ceiling_median_us / _median_of(runs, 'median_us')
    results['cantilever_lockstep_real_time_factor_10khz'] = (
        _median_of(cantilevers, 'steps_per_s') / 10_000.0)
    shutil.rmtree(work, ignore_errors=True)       # kept only when a step failed
    results['goal'] = ('the ceiling a lockstep multi-process graph is compared against: '
                       'lockstep rate / two-process EventsExecutor ping-pong >= 0.8')
    return results


if __name__ == '__main__':
    import json
    print(json.dumps(run(quick='--quick' in sys.argv), indent=2))
