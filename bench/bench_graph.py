"""The gripper graph's lockstep rate, against the bare rclpy ping-pong ceiling of the same run.

Measured (``run() -> dict``), alternately so that all see the same machine load:

- the ceilings: a Float64 ping-pong between two processes and between two nodes of one
  process, both on the EventsExecutor (:mod:`bench.bench_ros`);
- the gripper graph (cantilever, finger, controller in lockstep, grasp sequence running)
  as separate processes, without and with the recorder, and composed (the same node
  classes in one process), without and with the recorder: steps/s over the run, its
  ratio to the ceiling of its kind (processes: two-process ping-pong; composed:
  one-process ping-pong), and the real-time factor at the 10 kHz loop;
- the recorder: messages written per second during the grasp run, and its CPU share
  (utime + stime of its process over the run's wall time; composed: not separable);
- the message-pattern ceilings (:mod:`bench.bench_skeleton`): the graph's exchange with
  no physics and no controller, in processes and composed, without and with a listener
  in the recorder's place, and the graph's ratio to the skeleton of its kind (what the
  node code costs on top of the contract's messages);
- ``piezo-force bringup --no-record`` as a user runs it (to the first lockstep sample, to
  its exit) and, without ``--quick``, ``piezo-force demo`` once (wall s, set up).

One lockstep step of the graph is one force sample answered by the controller (voltage,
finger reference, force reference) and the finger (its actuation), i.e. at least one round
trip like the ping-pong's, with 8 messages instead of 2.
"""
from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time

try:
    import bench  # noqa: F401
except ImportError:                                    # run as a script from bench/
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

#: a grasp script of about 0.45 s sim time (approach, 8 mN, multisine, release)
SCRIPT = {'grasp.start_delay': 0.002, 'grasp.settle_time': 0.01,
          'grasp.regulate_time': 0.03, 'grasp.hold_time': 0.01,
          'grasp.analysis.frequencies': [10.0, 40.0, 160.0], 'grasp.analysis.duration': 0.3,
          'grasp.analysis.run_in': 0.05, 'grasp.release_time': 0.005,
          'grasp.open_settle': 0.002, 'grasp.open_speed': 5e-3, 'grasp.approach_speed': 5e-4}


#: the message-pattern ceilings (:mod:`bench.bench_skeleton`): ``name: (composed,
#: listener)``, each beside the graph run of its kind (the listener: the recorder's role)
SKELETONS = {'skeleton_processes': (False, False), 'skeleton_processes_listener': (False, True),
             'skeleton_composed': (True, False), 'skeleton_composed_listener': (True, True)}


def _cpu_seconds(pid: int) -> float:
    """utime + stime of a process (and its reaped children), s."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as stream:
            fields = stream.read().rsplit(')', 1)[1].split()
    except OSError:
        return float('nan')
    ticks = os.sysconf('SC_CLK_TCK')
    return (int(fields[11]) + int(fields[12])) / ticks


def graph_rate(work: str, composed: bool, record: bool, name: str) -> dict:
    """One grasp run of the graph: steps/s, and the recorder's figures."""
    from piezo_force_control.bringup.graph import run_graph
    from piezo_force_control.bringup.setup import GripperSetup
    bag = os.path.join(work, f'bag_{name}') if record else None
    setup = GripperSetup.default(object_preset='flexible', gap=4e-6,
                                 overrides={'controller': SCRIPT}, bag=bag)
    cpu = {}

    def started(launcher, processes):
        recorder = processes.get('recorder')
        if recorder is not None:
            cpu.update(pid=recorder.pid, start=_cpu_seconds(recorder.pid),
                       t0=time.monotonic())

    def stopping(launcher, processes):
        if 'pid' in cpu:
            cpu.update(end=_cpu_seconds(cpu['pid']), t1=time.monotonic())

    result = run_graph(setup, composed=composed, log_dir=os.path.join(work, name),
                       fault=started, on_stop=stopping)
    if not result.ok:
        raise RuntimeError(f'{name}: {result.error}')
    out = {'steps': result.steps, 'wall_s': result.wall_s,
           'steps_per_s': result.steps_per_s, 'startup_s': result.startup_s,
           'phase': result.phase,
           'real_time_factor_10khz': result.steps_per_s * setup.sample_period()}
    if record:
        from piezo_force_control.bag import read_bag
        rec = read_bag(bag)
        total = sum(rec.counts.values())
        out['recorded_messages'] = total
        out['recorder_msgs_per_s'] = total / result.wall_s if result.wall_s else None
        if 'end' in cpu:
            out['recorder_cpu_share'] = (cpu['end'] - cpu['start']) / (cpu['t1'] - cpu['t0'])
    return out


def _cli(*args: str) -> list[str]:
    """``piezo-force ARGS`` as a user runs it: the venv's command (make setup writes it),
    else the CLI module in this interpreter."""
    exe = os.path.join(os.path.dirname(sys.executable), 'piezo-force')
    return ([exe] if os.path.exists(exe) else
            [sys.executable, '-m', 'piezo_force_control.cli']) + list(args)


def bringup_command(work: str, name: str) -> dict:
    """``piezo-force bringup --no-record`` (the 0.79 s grasp) as a user runs it, wall s
    from the command's start: to the "all connections matched" line (the lockstep's first
    sample follows at once), and to its exit."""
    import subprocess
    argv = _cli('bringup', '--no-record', '--log-dir', os.path.join(work, name))
    t0 = time.monotonic()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    matched = None
    for line in proc.stdout:
        if matched is None and 'all connections matched' in line:
            matched = time.monotonic() - t0
    code = proc.wait()
    total = time.monotonic() - t0
    if code != 0:
        raise RuntimeError(f'{name}: bringup exit {code}')
    return {'to_first_sample_s': matched, 'total_s': total}


def demo_command(work: str) -> dict:
    """``piezo-force demo`` (set up: the colcon build and the design caches exist), wall s
    from the command's start to its exit, as the README's main job runs it."""
    import subprocess
    argv = _cli('demo', '--out', os.path.join(work, 'demo_out'))
    t0 = time.monotonic()
    proc = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    total = time.monotonic() - t0
    if proc.returncode != 0:
        raise RuntimeError(f'demo: exit {proc.returncode}: {proc.stderr[-500:]}')
    return {'total_s': total}


def run(quick: bool = False) -> dict:
    """Ceilings and graph rates, alternated ``repeats`` times; medians compared."""
    from bench.bench_ros import one_process, two_process
    from bench._timing import median_of
    from bench.bench_skeleton import QUICK_STEPS, STEPS, skeleton_rate
    round_trips = 1000 if quick else 3000
    skeleton_steps = QUICK_STEPS if quick else STEPS
    repeats = 1 if quick else 2
    work = tempfile.mkdtemp(prefix='bench_graph_')
    runs: dict[str, list] = {k: [] for k in ('ceiling_two_process', 'ceiling_one_process',
                                             'processes', 'processes_recorder',
                                             'composed', 'composed_recorder',
                                             'bringup_command', *SKELETONS)}
    for i in range(repeats):
        runs['bringup_command'].append(bringup_command(work, f'cmd_{i}'))
        runs['ceiling_two_process'].append(two_process('events', round_trips, work))
        runs['processes'].append(graph_rate(work, False, False, f'proc_{i}'))
        runs['processes_recorder'].append(graph_rate(work, False, True, f'proc_rec_{i}'))
        runs['ceiling_one_process'].append(one_process('events', round_trips))
        runs['composed'].append(graph_rate(work, True, False, f'comp_{i}'))
        runs['composed_recorder'].append(graph_rate(work, True, True, f'comp_rec_{i}'))
        for name, (composed, listener) in SKELETONS.items():
            runs[name].append(skeleton_rate(work, composed, listener, f'{name}_{i}',
                                            skeleton_steps))

    def median(name: str, key: str) -> float:
        return median_of(runs[name], key)

    two = median('ceiling_two_process', 'round_trips_per_s')
    one = median('ceiling_one_process', 'round_trips_per_s')
    results = {'repeats': repeats, 'round_trips': round_trips, 'runs': runs,
               'ceiling_two_process_round_trips_per_s': two,
               'ceiling_one_process_round_trips_per_s': one}
    for name, ceiling in (('processes', two), ('processes_recorder', two),
                          ('composed', one), ('composed_recorder', one)):
        rate = median(name, 'steps_per_s')
        results[f'{name}_steps_per_s'] = rate
        results[f'{name}_ratio_to_ceiling'] = rate / ceiling
        results[f'{name}_real_time_factor_10khz'] = rate / 10_000.0
    for graph, skeleton in (('processes', 'skeleton_processes'),
                            ('processes_recorder', 'skeleton_processes_listener'),
                            ('composed', 'skeleton_composed'),
                            ('composed_recorder', 'skeleton_composed_listener')):
        rate = median(skeleton, 'steps_per_s')
        results[f'{skeleton}_steps_per_s'] = rate
        results[f'{skeleton}_cpu_us_per_step'] = median(skeleton, 'cpu_us_per_step')
        results[f'{skeleton}_ratio_to_ceiling'] = rate / (one if 'composed' in skeleton
                                                          else two)
        results[f'{graph}_ratio_to_skeleton'] = median(graph, 'steps_per_s') / rate
    results['composed_ratio_to_two_process_ceiling'] = median('composed', 'steps_per_s') / two
    results['bringup_to_first_sample_s'] = median('bringup_command', 'to_first_sample_s')
    results['bringup_total_s'] = median('bringup_command', 'total_s')
    results['processes_startup_s'] = median('processes', 'startup_s')
    if not quick:                      # once, after the alternated runs (~1.5 min)
        results['demo_total_s'] = demo_command(work)['total_s']
    results['recorder_msgs_per_s'] = median('processes_recorder', 'recorder_msgs_per_s')
    results['recorder_cpu_share'] = median('processes_recorder', 'recorder_cpu_share')
    results['goal'] = ('issue 10: bringup to the first sample <= 1.5 s, its whole run <= 4 s, '
                       'the demo <= 25 s; processes with the recorder >= 0.6 of the two-process '
                       'ping-pong ceiling; composed with the recorder >= 1x real time at 10 kHz')
    shutil.rmtree(work, ignore_errors=True)
    return results


if __name__ == '__main__':
    import json
    print(json.dumps(run(quick='--quick' in sys.argv), indent=2, default=str))
