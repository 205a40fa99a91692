"""The ``controller`` node: step time in the node callback vs in-process, the fast path's
latency against a plain EventsExecutor callback (also while it re-designs), and the
lockstep rate of the cantilever + controller processes against the ping-pong ceiling.

Measured in one run, alternately (the machine is shared: single runs vary by 2x):

- ``in_process_step_us``: ``ForceController.step`` in a Python loop (numba kernel);
- ``node``: ``step``, whole callback (parse, step, publish) and ``publish`` alone inside
  the node's force callback, from its own counters on /diagnostics (lockstep runs);
- ``ping_pong``: this process plays the lockstep cantilever (/clock + force out, voltage
  in) against the controller process; round-trip times beside the two-process
  EventsExecutor ping-pong with the ``echo`` node (``bench_ros.two_process``, the plain
  callback): the difference is what the node's fast path (own thread, parse, step,
  publish, /clock callback) adds;
- ``retune``: the same ping-pong while the controller re-designs (``model.alpha_o``
  changed back and forth through the parameter service), for the node's scheme
  (``loop-thread``: fast path in its own thread and executor, design in a worker process)
  and the two alternatives it was chosen over (``design-in-thread``: design in the node
  process; ``one-executor``: fast path and parameter services in one executor);
- ``lockstep``: ``cantilever`` + ``controller`` processes (config files, hysteresis and
  creep on, 8 mN hold) in steps/s, as a ratio to the ceiling and to the cantilever driven
  by a bare raw-message driver (``bench_ros.cantilever_lockstep``), with the
  controller's ``use_sim_time`` true (as a bringup sets it) and false.
"""
from __future__ import annotations

import os
import re
import shutil
import statistics
import sys
import tempfile
import time

try:
    import bench  # noqa: F401
except ImportError:                                    # run as a script from bench/
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import bench_ros  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONTROLLER = os.path.join(ROOT, 'config', 'controller.yaml')
CANTILEVER = os.path.join(ROOT, 'config', 'cantilever.yaml')
RATE = 10_000.0
WARMUP = 300
READY = r'controller ready'


def _stats_us(durations_ns: list[int]) -> dict:
    us = sorted(d / 1e3 for d in durations_ns)
    n = len(us)
    if not n:
        return {'n': 0}
    return {'n': n, 'median_us': statistics.median(us), 'p90_us': us[int(0.9 * (n - 1))],
            'p99_us': us[int(0.99 * (n - 1))], 'max_us': us[-1]}


def in_process_step(n: int = 200_000, batches: int = 5) -> dict:
    """``ForceController.step`` (numba) on the design of config/controller.yaml, µs."""
    from piezo_force_control.control.designer import design_in_process
    from piezo_force_control.params import load_params_file
    ctrl = design_in_process(load_params_file(CONTROLLER, 'controller')).controller()
    ctrl.step(0.0, 0.008)
    step = ctrl.step
    times = []
    for _ in range(batches):
        start = time.perf_counter()
        for _ in range(n):
            step(0.0079, 0.008)
        times.append((time.perf_counter() - start) / n)
    return {'median_us': 1e6 * statistics.median(times), 'min_us': 1e6 * min(times)}


class _Diagnostics:
    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticArray
        self.items: list[dict] = []
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on, 50)

    def _on(self, msg) -> None:
        for status in msg.status:
            self.items.append({kv.key: kv.value for kv in status.values}
                              | {'_name': status.name})

    def last(self, name: str, where=lambda d: True) -> dict | None:
        found = [d for d in self.items if d['_name'] == name and where(d)]
        return found[-1] if found else None


def _node_timing(loop_diag: dict | None) -> dict:
    """µs per step / callback / publish inside the node, from its cumulative counters."""
    if not loop_diag or int(loop_diag.get('timed_steps_total', 0)) == 0:
        return {}
    n = int(loop_diag['timed_steps_total'])
    return {'samples': n, 'step_us': int(loop_diag['step_ns_total']) / n / 1e3,
            'callback_us': int(loop_diag['callback_ns_total']) / n / 1e3,
            'publish_us': int(loop_diag['publish_ns_total']) / n / 1e3}


class _LockstepDriver:
    """This process as the lockstep cantilever: /clock + force (serialized templates, as
    the cantilever node sends them), the next sample from the voltage callback."""

    def __init__(self, node, total: int):
        from geometry_msgs.msg import WrenchStamped
        from rclpy.task import Future
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64

        from piezo_force_control.nodes._wire import CdrTemplate
        from piezo_force_control.nodes.cantilever import (DATA_QOS, _force_packer,
                                                          _set_clock_nanosec, _set_clock_sec)
        self.total = total
        self.k = 0
        self.sent = 0
        self.rtt: list[int] = []
        self.done_at: list[float] = []
        self.done = Future()
        self._pack_force = _force_packer('force_cantilever_tip')
        self._clock = CdrTemplate(Clock(), {'sec': ('i', _set_clock_sec),
                                            'nanosec': ('I', _set_clock_nanosec)})
        self.clock_pub = node.create_publisher(Clock, '/clock', 10)
        self.force_pub = node.create_publisher(WrenchStamped, 'cantilever/force', DATA_QOS)
        self.sub = node.create_subscription(Float64, 'cantilever/voltage', self._on_voltage,
                                            DATA_QOS, raw=True)

    def matched(self) -> bool:
        return self.force_pub.get_subscription_count() >= 1 and \
            self.sub.get_publisher_count() >= 1

    def send(self) -> None:
        sec, nanosec = divmod(int(self.k * 1e9 / RATE), 1_000_000_000)
        self.clock_pub.publish(self._clock.pack(sec=sec, nanosec=nanosec))
        self.sent = time.perf_counter_ns()
        self.force_pub.publish(self._pack_force(sec, nanosec, 0.0079 + 1e-5 * (self.k % 7)))

    def _on_voltage(self, data: bytes) -> None:
        now = time.perf_counter_ns()
        self.rtt.append(now - self.sent)
        self.done_at.append(time.monotonic())
        self.k += 1
        if self.k >= self.total:
            if not self.done.done():
                self.done.set_result(True)
            return
        self.send()


def controller_ping_pong(work: str, round_trips: int, scheme: str = 'loop-thread',
                         retunes: int = 0) -> dict:
    """Round trips force -> voltage against the controller process (optionally while it
    re-designs ``retunes`` times)."""
    from piezo_force_control.nodes._params import RemoteParameters
    from piezo_force_control.nodes._running import spin_rounds
    from piezo_force_control.nodes.controller import SCHEME_ENV
    from piezo_force_control.bringup.launch import DomainLease, Launcher
    total = WARMUP + round_trips if not retunes else 10 ** 9
    with DomainLease() as lease, Launcher(domain_id=lease.id, log_dir=os.path.join(
            work, f'pp_{scheme}_{retunes}')) as launch:
        proc = launch.start('controller', params_file=CONTROLLER, env={SCHEME_ENV: scheme},
                            parameters={'reference': 0.008, 'diagnostics_rate': 2.0,
                                        'sensor_timeout': 10.0})
        if not proc.wait_for_output(READY, 60):
            raise RuntimeError(f'controller did not start: {proc.output()[-800:]}')
        with bench_ros.ros_session(lease.id, 'bench_driver') as (_, node, executor):
            diag = _Diagnostics(node)
            driver = _LockstepDriver(node, total)
            if not spin_rounds(executor, driver.matched, 60):
                raise RuntimeError('controller not matched within 60 s')
            driver.send()
            windows = []
            if retunes:
                remote = RemoteParameters(node, executor, '/controller', timeout=60)
                spin_rounds(executor, lambda: driver.k >= WARMUP, 60)
                for i in range(retunes):
                    spin_rounds(executor, lambda: False, 0.4)
                    start = time.monotonic()
                    (result,) = remote.set({'model.alpha_o': 530e-9 if i % 2 == 0
                                            else 502e-9})
                    windows.append((start, time.monotonic()))
                    if not result.successful:
                        raise RuntimeError(f'retune refused: {result.reason}')
                spin_rounds(executor, lambda: False, 0.4)
                end = time.monotonic()
            elif not spin_rounds(executor, driver.done.done, 120):
                raise RuntimeError(f'ping-pong: {driver.k}/{total} round trips')
            else:
                end = time.monotonic()
            spin_rounds(executor, lambda: diag.last('controller: force loop') is not None
                        and int(diag.last('controller: force loop')['samples']) >= driver.k,
                        5)
            loop_diag = diag.last('controller: force loop')
        report = launch.stop()
        if not report.ok:
            raise RuntimeError(report.summary())
    out: dict = {'scheme': scheme, 'node': _node_timing(loop_diag)}
    rtt, done_at = driver.rtt[WARMUP:], driver.done_at[WARMUP:]
    if not retunes:
        out.update(_stats_us(rtt))
        return out
    inside = [r for r, t in zip(rtt, done_at) if any(a <= t <= b for a, b in windows)]
    outside = [r for r, t in zip(rtt, done_at) if not any(a <= t <= b for a, b in windows)
               and t <= end]
    busy = sum(b - a for a, b in windows)
    out.update({'retunes': retunes, 'retune_s_median': statistics.median(
        b - a for a, b in windows), 'during_retune': _stats_us(inside),
        'outside_retune': _stats_us(outside),
        'round_trips_per_s_during_retune': len(inside) / busy if busy > 0 else None})
    return out


def lockstep_pair(work: str, steps: int, use_sim_time: bool = True) -> dict:
    """``cantilever`` + ``controller`` in lockstep (8 mN hold): steps/s from the
    cantilever's own real-time factor, and the controller's in-callback timing."""
    from piezo_force_control.nodes._running import spin_rounds
    from piezo_force_control.bringup.launch import DomainLease, Launcher
    with DomainLease() as lease, Launcher(domain_id=lease.id, log_dir=os.path.join(
            work, f'pair_{use_sim_time}')) as launch:
        ctrl = launch.start('controller', params_file=CONTROLLER, parameters={
            'reference': 0.008, 'diagnostics_rate': 2.0, 'use_sim_time': use_sim_time})
        if not ctrl.wait_for_output(READY, 60):
            raise RuntimeError(f'controller did not start: {ctrl.output()[-800:]}')
        with bench_ros.ros_session(lease.id, 'bench_listener') as (_, node, executor):
            diag = _Diagnostics(node)
            # use_sim_time on the controller only: the cantilever owns /clock (with it
            # set, its own TimeSource would subscribe to its own /clock)
            plant = launch.start('cantilever', params_file=CANTILEVER, parameters={
                'duration': steps / RATE})
            code = None
            deadline = time.monotonic() + 180
            while code is None and time.monotonic() < deadline:
                spin_rounds(executor, lambda: False, 0.2)
                code = plant.poll()
            if code != 0:
                raise RuntimeError(f'cantilever: exit {code}: {plant.output()[-800:]}')
            launch.wait_for_exit(plant, 5)
            spin_rounds(executor, lambda: diag.last(
                'controller: force loop', lambda d: d['samples'] == str(steps)) is not None, 10)
            loop_diag = diag.last('controller: force loop',
                                  lambda d: d['samples'] == str(steps))
        report = launch.stop()
        if not report.ok:
            raise RuntimeError(report.summary())
    # the cantilever's last log line (its final /diagnostics may leave before a late
    # listener is matched): 'stopped after N steps, ... L late, M missing; real-time
    # factor R'
    found = re.search(r'stopped after (\d+) steps.* (\d+) late, (\d+) missing; real-time '
                      r'factor ([0-9.e+-]+)', plant.output())
    if found is None or int(found.group(1)) != steps:
        raise RuntimeError(f'no final cantilever report: {plant.output()[-500:]}')
    return {'steps': steps, 'steps_per_s': float(found.group(4)) * RATE,
            'use_sim_time': use_sim_time, 'voltage_late': int(found.group(2)),
            'voltage_missing': int(found.group(3)), 'node': _node_timing(loop_diag)}


def _retry(fn, *args, attempts: int = 2, **kwargs):
    """``fn(*args, **kwargs)``, once more if it raises (a lost first message of a ping-pong
    chain on a loaded machine stalls that measurement, not the benchmark)."""
    for attempt in range(attempts):
        try:
            return fn(*args, **kwargs)
        except RuntimeError as exc:
            if attempt == attempts - 1:
                raise
            print(f'[bench_controller_node] retrying {fn.__name__}: {exc}', file=sys.stderr)


def _median(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def _retune_summary(runs: list[dict]) -> dict:
    """Medians over the runs of one scheme (each run: several re-designs)."""
    def med(part: str, key: str):
        return _median(r[part].get(key) for r in runs)
    return {'runs': len(runs), 'retunes_per_run': runs[0]['retunes'],
            'retune_s': _median(r['retune_s_median'] for r in runs),
            'round_trips_per_s_during_retune': _median(
                r['round_trips_per_s_during_retune'] for r in runs),
            'during_retune': {k: med('during_retune', k)
                              for k in ('median_us', 'p90_us', 'p99_us', 'max_us')},
            'outside_retune': {k: med('outside_retune', k)
                               for k in ('median_us', 'p90_us', 'p99_us', 'max_us')},
            'raw': runs}


def run(quick: bool = False) -> dict:
    """All measurements; see the module docstring."""
    round_trips = 1000 if quick else 4000
    steps = 5000 if quick else 20000
    repeats = 1 if quick else 3
    work = tempfile.mkdtemp(prefix='bench_controller_node_')
    results: dict = {'round_trips': round_trips, 'lockstep_steps': steps,
                     'repeats': repeats, 'in_process_step': in_process_step()}
    ceilings, pings, pairs, pairs_wall, raw = [], [], [], [], []
    for _ in range(repeats):
        ceilings.append(_retry(bench_ros.two_process, 'events', round_trips, work))
        pings.append(_retry(controller_ping_pong, work, round_trips))
        pairs.append(_retry(lockstep_pair, work, steps, use_sim_time=True))
        pairs_wall.append(_retry(lockstep_pair, work, steps, use_sim_time=False))
        raw.append(_retry(bench_ros.cantilever_lockstep, steps, work, raw_driver=True))
    ceiling = _median(r['round_trips_per_s'] for r in ceilings)
    results['ceiling_round_trips_per_s'] = ceiling
    results['ceiling_median_us'] = _median(r['median_us'] for r in ceilings)
    results['ceiling_p99_us'] = _median(r['p99_us'] for r in ceilings)
    results['controller_ping_pong'] = {
        'median_us': _median(r['median_us'] for r in pings),
        'p99_us': _median(r['p99_us'] for r in pings),
        'runs': pings}
    results['fast_path_extra_latency_us'] = (results['controller_ping_pong']['median_us']
                                             - results['ceiling_median_us'])
    node_runs = [r['node'] for r in pairs + pings if r['node']]
    results['node_step_us'] = _median(r['step_us'] for r in node_runs)
    results['node_callback_us'] = _median(r['callback_us'] for r in node_runs)
    results['node_publish_us'] = _median(r['publish_us'] for r in node_runs)
    results['step_in_node_vs_in_process'] = (results['node_step_us']
                                             / results['in_process_step']['median_us'])
    pair_rate = _median(r['steps_per_s'] for r in pairs)
    results['lockstep_steps_per_s'] = pair_rate
    results['lockstep_steps_per_s_use_sim_time_false'] = _median(
        r['steps_per_s'] for r in pairs_wall)
    results['lockstep_ratio_to_ceiling'] = pair_rate / ceiling
    results['lockstep_ratio_to_raw_driver'] = pair_rate / _median(
        r['steps_per_s'] for r in raw)
    results['lockstep_real_time_factor_10khz'] = pair_rate / RATE
    results['lockstep_runs'] = pairs + pairs_wall
    results['lockstep_lost'] = sum(r['voltage_missing'] + r['voltage_late']
                                   for r in pairs + pairs_wall)
    schemes = ('loop-thread', 'design-in-thread', 'one-executor')
    retune_runs: dict[str, list] = {scheme: [] for scheme in schemes}
    for _ in range(repeats if quick else 2):
        for scheme in schemes:                    # alternately: the same machine load
            retune_runs[scheme].append(_retry(controller_ping_pong, work, round_trips,
                                              scheme, retunes=2 if quick else 3))
    results['retune'] = {scheme: _retune_summary(runs) for scheme, runs in
                         retune_runs.items()}
    shutil.rmtree(work, ignore_errors=True)
    results['goal'] = ('fast path: step in the node ~ in-process; lockstep pair >= 0.5 of '
                       'the two-process ping-pong ceiling (it publishes 4 messages per '
                       'step, the ping-pong 2); during a re-design the loop keeps its '
                       'round-trip times (loop-thread) instead of stalling')
    return results


if __name__ == '__main__':
    import json
    print(json.dumps(run(quick='--quick' in sys.argv), indent=2))
