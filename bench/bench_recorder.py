"""The ``recorder`` node: throughput without loss, cost in a lockstep loop, CPU share.

Every case starts the recorder as ``ros2 run`` does (through the ament index, own
``ROS_DOMAIN_ID``), waits for discovery, runs, stops it with SIGINT and counts what the
finalized bag holds (:func:`~piezo_force_control.bag.read_bag`) against what was published.
The publisher processes use the recorder's Fast DDS profile (deep shared-memory buffers,
``piezo_force_control.nodes.recorder.FASTDDS_PROFILE_XML``), as a bringup would.

- ``flood``: one publisher process sends ``cantilever/voltage`` (std_msgs/Float64) as fast as
  it can (reliable, keep-last 10000 on both sides); recorded messages/s and losses.
- ``paced``: the same publisher paced at rising rates (one Float64 + one WrenchStamped per
  step): the highest rate recorded without a loss.
- ``ping_pong``: a lockstep-like loop (this process publishes ``ping`` k+1 when ``pong`` k
  arrives from the ``echo`` node process), first without, then with the recorder recording
  both topics: round trips/s with and without, and whether every message was recorded.
  ping and pong are depth-10 publishers (as the echo node has): a sample the transport
  drops for the recorder is overwritten before it can be re-sent, so losses here show
  what shallow publisher queues cost a recorder.
- ``cpu``: a 10 kHz three-topic stream (cantilever/voltage, cantilever/force,
  cantilever/deflection, 30,000 messages/s) for a few seconds: the recorder's CPU share
  (utime + stime from ``/proc/<pid>/stat``, psutil is not installed) in % of one core;
  ``cpu_floor``: the same stream into a bare rclpy node with three raw subscriptions and
  empty callbacks, the middleware's own cost (the floor of any rclpy recorder).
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

#: The publisher process: ``python -c PUBLISHER <rate Hz, 0 = flood> <steps> <topics>``,
#: topics a comma list of v (voltage), f (force), d (deflection). One message of each topic
#: per step, paced in 1 ms bursts. Prints ``start``, then ``done <published> <seconds>``.
PUBLISHER = r'''
import sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from std_msgs.msg import Float64
from geometry_msgs.msg import WrenchStamped
rate, steps, kinds = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3].split(',')
rclpy.init()
node = rclpy.create_node('bench_publisher')
qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                 reliability=ReliabilityPolicy.RELIABLE)
names = {'v': ('cantilever/voltage', Float64), 'f': ('cantilever/force', WrenchStamped),
         'd': ('cantilever/deflection', Float64)}
pubs = [(k, node.create_publisher(names[k][1], names[k][0], qos)) for k in kinds]
deadline = time.monotonic() + 30
while any(p.get_subscription_count() < 1 for _, p in pubs):
    if time.monotonic() > deadline:
        print('not matched', flush=True); sys.exit(3)
    time.sleep(0.01)
time.sleep(0.3)
f64, wrench = Float64(), WrenchStamped()
print('start', flush=True)
t0 = time.monotonic()
sent = 0
for k in range(steps):
    if rate > 0 and k % 10 == 0:
        due = t0 + k / rate
        while True:
            now = time.monotonic()
            if now >= due:
                break
            time.sleep(min(0.001, due - now))
    for kind, pub in pubs:
        if kind == 'f':
            wrench.header.stamp.sec, wrench.header.stamp.nanosec = divmod(k * 100_000, 10**9)
            wrench.wrench.force.x = float(k)
            pub.publish(wrench)
        else:
            f64.data = float(k)
            pub.publish(f64)
        sent += 1
seconds = time.monotonic() - t0
for _, pub in pubs:
    pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
print(f'done {sent} {seconds}', flush=True)
node.destroy_node()
rclpy.shutdown()
'''

CLK_TCK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    """utime + stime (s) of process ``pid`` from ``/proc/<pid>/stat``."""
    with open(f'/proc/{pid}/stat', encoding='ascii') as stat:
        fields = stat.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def _start_recorder(launch, bag: str, topics: list[str], **parameters):
    rec = launch.start('recorder', parameters={'output': bag, 'topics': topics, **parameters})
    if not rec.wait_for_output('recorder ready', 60):
        raise RuntimeError(f'recorder did not start: {rec.output()[-800:]}')
    return rec


def _stop_recorder(launch, rec) -> None:
    result = launch.stop_process(rec)
    if not result.ok:
        raise RuntimeError(result.describe())


def _publish(launch, rate: float, steps: int, kinds: str, name: str, on_start=None,
             on_done=None) -> tuple[int, float]:
    from piezo_force_control.fastdds import FASTDDS_PROFILE_ENV, write_fastdds_profile
    profile = write_fastdds_profile(os.path.join(launch.log_dir, 'fastdds.xml'))
    pub = launch.start_command([sys.executable, '-c', PUBLISHER, str(rate), str(steps), kinds],
                               name=name, env={FASTDDS_PROFILE_ENV: profile})
    if not pub.wait_for_output(r'^start$|not matched', 60) or 'not matched' in pub.output():
        raise RuntimeError(f'publisher did not start: {pub.output()[-800:]}')
    if on_start is not None:
        on_start()
    match = pub.wait_for_output(r'done (\d+) ([0-9.e+-]+)', 600)
    if on_done is not None:
        on_done()
    if not match:
        raise RuntimeError(f'publisher did not finish: {pub.output()[-800:]}')
    launch.wait_for_exit(pub, 30)
    return int(match.group(1)), float(match.group(2))


def _receive_rate(bag: str) -> float | None:
    """Messages per second of wall-clock log time over the whole bag (the recorder's
    receive rate; its ceiling when the publisher outruns it)."""
    from piezo_force_control.bag import read_bag
    rec = read_bag(bag)
    span = (rec.end_ns - rec.start_ns) * 1e-9
    return sum(t.count for t in rec.topics.values()) / span if span > 0 else None


def _recorded(bag: str) -> dict[str, int]:
    from piezo_force_control.bag import read_bag
    return read_bag(bag).counts


def flood(work: str, messages: int) -> dict:
    """One publisher as fast as it can; what the recorder keeps of it."""
    from piezo_force_control.bringup.launch import DomainLease, Launcher
    bag = os.path.join(work, 'flood')
    with DomainLease() as lease, Launcher(domain_id=lease.id,
                                          log_dir=os.path.join(work, 'flood_log')) as launch:
        rec = _start_recorder(launch, bag, ['cantilever/voltage'])
        sent, seconds = _publish(launch, 0, messages, 'v', 'flood_publisher')
        time.sleep(0.2)
        _stop_recorder(launch, rec)
    from piezo_force_control.bag import read_bag
    data = read_bag(bag)['cantilever/voltage']
    span = (data.log_time_ns[-1] - data.log_time_ns[0]) * 1e-9 if data.count > 1 else 0.0
    return {'published': sent, 'publish_rate_per_s': sent / seconds,
            'recorded': data.count, 'lost': sent - data.count,
            'recorded_rate_per_s': data.count / span if span > 0 else None,
            'in_order': bool((data.values[1:] > data.values[:-1]).all())}


def paced(work: str, rates: list[float], seconds: float) -> dict:
    """Rising paced rates (Float64 + WrenchStamped per step): losses at each."""
    from piezo_force_control.bringup.launch import DomainLease, Launcher
    out = {'steps': [], 'max_lossless_messages_per_s': 0.0}
    for rate in rates:
        bag = os.path.join(work, f'paced_{int(rate)}')
        with DomainLease() as lease, Launcher(
                domain_id=lease.id, log_dir=os.path.join(work, f'paced_{int(rate)}_log')) as launch:
            rec = _start_recorder(launch, bag, ['cantilever/voltage', 'cantilever/force'])
            steps = int(rate * seconds)
            sent, took = _publish(launch, rate, steps, 'v,f', 'paced_publisher')
            time.sleep(0.2)
            _stop_recorder(launch, rec)
        recorded = sum(_recorded(bag).values())
        step = {'step_rate_hz': rate, 'published': sent,
                'achieved_messages_per_s': sent / took, 'recorded': recorded,
                'lost': sent - recorded, 'recorded_rate_per_s': _receive_rate(bag)}
        out['steps'].append(step)
        if step['lost'] == 0:
            out['max_lossless_messages_per_s'] = max(out['max_lossless_messages_per_s'],
                                                     step['achieved_messages_per_s'])
        else:
            break
    return out


class _PingPong:
    """Publishes ``ping`` k+1 from the callback of ``pong`` k (one lockstep step per round
    trip); the same entities for every run, so no run waits on a re-discovery."""

    def __init__(self, node):
        from std_msgs.msg import Float64
        self.msg = Float64()
        self.node = node
        self.pub = node.create_publisher(Float64, 'ping', 10)
        self.sub = node.create_subscription(Float64, 'pong', self._on_pong, 10)
        self.remaining = 0
        self.times: list[int] = []
        self._sent = 0

    def _send(self) -> None:
        self.msg.data = float(len(self.times))
        self._sent = time.perf_counter_ns()
        self.pub.publish(self.msg)

    def _on_pong(self, msg) -> None:
        if self.remaining <= 0:
            return
        self.times.append(time.perf_counter_ns() - self._sent)
        self.remaining -= 1
        if self.remaining > 0:
            self._send()

    def run(self, executor, round_trips: int, timeout: float = 120.0) -> dict:
        """``round_trips`` round trips; a ping without answer for 1 s is sent again (only
        the first one, before the echo has matched this writer, can be lost)."""
        self.times, self.remaining = [], round_trips
        start = time.perf_counter()
        deadline = time.monotonic() + timeout
        self._send()
        while self.remaining > 0:
            if time.monotonic() > deadline:
                raise RuntimeError(f'ping-pong: {len(self.times)}/{round_trips} replies')
            before = len(self.times)
            executor.spin_once(timeout_sec=1.0)
            if len(self.times) == before and time.perf_counter_ns() - self._sent > 1e9:
                self._send()
        seconds = time.perf_counter() - start
        us = sorted(t / 1e3 for t in self.times)
        return {'round_trips': len(us), 'seconds': seconds,
                'round_trips_per_s': len(us) / seconds, 'median_us': us[len(us) // 2],
                'p99_us': us[int(0.99 * (len(us) - 1))], 'max_us': us[-1]}


def ping_pong(work: str, round_trips: int, warmup: int = 300, repeats: int = 3) -> dict:
    """bench ⇄ echo lockstep loop, without and with the recorder recording ping and pong."""
    import rclpy
    from piezo_force_control.nodes._running import (close_executor, make_executor,
                                                    wait_for_matched)
    from piezo_force_control.bringup.launch import DomainLease, Launcher
    from piezo_force_control.fastdds import FASTDDS_PROFILE_ENV, write_fastdds_profile
    from piezo_force_control.fastdds import shm_owned_by
    bag = os.path.join(work, 'ping_pong')
    out = {}
    with DomainLease() as lease, Launcher(domain_id=lease.id,
                                          log_dir=os.path.join(work, 'pp_log')) as launch:
        profile = write_fastdds_profile(os.path.join(launch.log_dir, 'fastdds.xml'))
        # the deep-SHM profile for the echo process, and for this one if it has no
        # participant yet (Fast DDS reads the profile once per process)
        os.environ.setdefault(FASTDDS_PROFILE_ENV, profile)
        echo = launch.start('echo', env={FASTDDS_PROFILE_ENV: profile})
        if not echo.wait_for_output('echo ready', 60):
            raise RuntimeError(f'echo did not start: {echo.output()[-500:]}')
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=lease.id)
        try:
            node = rclpy.create_node('pinger', context=context)
            executor = make_executor('events', context=context)
            executor.add_node(node)
            segments = shm_owned_by([os.getpid()])[os.getpid()]
            out['deep_shm_profile_in_bench_process'] = any(
                os.path.getsize(os.path.join('/dev/shm', name)) > 1 << 20
                for name in segments if os.path.exists(os.path.join('/dev/shm', name))
                and not name.startswith('fastrtps_port'))
            loop = _PingPong(node)
            if not (wait_for_matched(node, loop.pub, 1, 30)
                    and wait_for_matched(node, loop.sub, 1, 30)):
                raise RuntimeError('ping-pong: echo not matched within 30 s')
            loop.run(executor, warmup)
            # best of `repeats` runs: the machine is shared, the best run is the least disturbed
            out['without_recorder'] = max((loop.run(executor, round_trips)
                                           for _ in range(repeats)),
                                          key=lambda r: r['round_trips_per_s'])
            rec = _start_recorder(launch, bag, ['ping', 'pong'])
            if not (wait_for_matched(node, loop.pub, 2, 30)
                    and node.count_subscribers('/pong') >= 0):
                raise RuntimeError('recorder did not subscribe to ping')
            deadline = time.monotonic() + 30
            while node.count_subscribers('/pong') < 2:
                if time.monotonic() > deadline:
                    raise RuntimeError('recorder did not subscribe to pong')
                time.sleep(0.05)
            time.sleep(0.5)
            out['with_recorder'] = max((loop.run(executor, round_trips)
                                        for _ in range(repeats)),
                                       key=lambda r: r['round_trips_per_s'])
            close_executor(executor, [node])
        finally:
            context.try_shutdown()
        time.sleep(0.2)
        _stop_recorder(launch, rec)
    counts = _recorded(bag)
    out['recorded'] = counts
    out['repeats_best_of'] = repeats
    out['expected_per_topic'] = round_trips * repeats
    out['lost'] = sum(max(0, round_trips * repeats - counts.get(t, 0))
                      for t in ('/ping', '/pong'))
    out['ratio_with_to_without'] = (out['with_recorder']['round_trips_per_s']
                                    / out['without_recorder']['round_trips_per_s'])
    out['recorded_messages_per_s'] = 2 * out['with_recorder']['round_trips_per_s']
    return out


def cpu(work: str, rate: float, seconds: float) -> dict:
    """CPU share of the recorder recording a ``rate`` Hz three-topic stream."""
    from piezo_force_control.bringup.launch import DomainLease, Launcher
    bag = os.path.join(work, 'cpu')
    marks = {}
    with DomainLease() as lease, Launcher(domain_id=lease.id,
                                          log_dir=os.path.join(work, 'cpu_log')) as launch:
        rec = _start_recorder(launch, bag, ['cantilever/voltage', 'cantilever/force',
                                            'cantilever/deflection'])
        idle0 = (time.monotonic(), cpu_seconds(rec.pid))
        time.sleep(1.0)
        idle1 = (time.monotonic(), cpu_seconds(rec.pid))

        def mark(key):
            marks[key] = (time.monotonic(), cpu_seconds(rec.pid))
        sent, took = _publish(launch, rate, int(rate * seconds), 'v,f,d', 'cpu_publisher',
                              on_start=lambda: mark('start'), on_done=lambda: mark('done'))
        time.sleep(0.2)
        _stop_recorder(launch, rec)
    recorded = sum(_recorded(bag).values())
    (w0, c0), (w1, c1) = marks['start'], marks['done']
    return {'step_rate_hz': rate, 'topics': 3, 'published': sent,
            'achieved_messages_per_s': sent / took, 'recorded': recorded,
            'lost': sent - recorded,
            'cpu_percent_of_one_core': 100.0 * (c1 - c0) / (w1 - w0),
            'cpu_us_per_message': 1e6 * (c1 - c0) / max(1, recorded),
            'idle_cpu_percent': 100.0 * (idle1[1] - idle0[1]) / (idle1[0] - idle0[0]),
            'bag_bytes': sum(os.path.getsize(os.path.join(bag, f)) for f in os.listdir(bag))}


def cpu_floor(work: str, rate: float, seconds: float) -> dict:
    """The middleware's own cost: a bare rclpy node in this process with three raw
    subscriptions (empty callbacks, EventsExecutor) receiving the same stream."""
    import resource
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64
    from piezo_force_control.nodes._running import close_executor, make_executor
    from piezo_force_control.bringup.launch import DomainLease, Launcher

    def own_cpu() -> float:
        usage = resource.getrusage(resource.RUSAGE_SELF)
        return usage.ru_utime + usage.ru_stime

    counts = [0]

    def on_message(data) -> None:
        counts[0] += 1

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                     reliability=ReliabilityPolicy.RELIABLE)
    marks = {}
    with DomainLease() as lease, Launcher(domain_id=lease.id,
                                          log_dir=os.path.join(work, 'floor_log')) as launch:
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=lease.id)
        try:
            node = rclpy.create_node('floor', context=context)
            for topic, kind in (('cantilever/voltage', Float64),
                                ('cantilever/force', WrenchStamped),
                                ('cantilever/deflection', Float64)):
                node.create_subscription(kind, topic, on_message, qos, raw=True)
            executor = make_executor('events', context=context)
            executor.add_node(node)
            import threading
            stop = threading.Event()

            def spin():
                while not stop.is_set():
                    executor.spin_once(timeout_sec=0.1)
            spinner = threading.Thread(target=spin, daemon=True)
            spinner.start()
            sent, took = _publish(
                launch, rate, int(rate * seconds), 'v,f,d', 'floor_publisher',
                on_start=lambda: marks.__setitem__('start', (time.monotonic(), own_cpu())),
                on_done=lambda: marks.__setitem__('done', (time.monotonic(), own_cpu())))
            time.sleep(0.3)
            stop.set()
            spinner.join(5)
            close_executor(executor, [node])
        finally:
            context.try_shutdown()
    (w0, c0), (w1, c1) = marks['start'], marks['done']
    return {'published': sent, 'received': counts[0],
            'cpu_percent_of_one_core': 100.0 * (c1 - c0) / (w1 - w0),
            'cpu_us_per_message': 1e6 * (c1 - c0) / max(1, counts[0])}


def run(quick: bool = False) -> dict:
    work = tempfile.mkdtemp(prefix='bench_recorder_')
    results: dict = {
        'qos': 'reliable, volatile, keep-last depth 10000 (recorder and publisher)',
        'machine_cores': os.cpu_count()}
    results['flood'] = flood(work, 30_000 if quick else 100_000)
    results['paced'] = paced(work, [2000.0, 5000.0, 10000.0, 20000.0],
                             0.5 if quick else 3.0)
    results['ping_pong'] = ping_pong(work, 1000 if quick else 5000)
    results['cpu'] = cpu(work, 10_000.0, 2.0 if quick else 5.0)
    results['cpu_floor_bare_subscriptions'] = cpu_floor(work, 10_000.0, 2.0 if quick else 5.0)
    # The recorder's receive rate over each bag: its ceiling when the flood publisher
    # outran it (flood lost messages), else a lower bound (the publisher was the limit).
    rates = [results['flood']['recorded_rate_per_s']] + [
        step['recorded_rate_per_s'] for step in results['paced']['steps'] if not step['lost']]
    results['recorder_throughput_messages_per_s'] = max(r for r in rates if r)
    results['throughput_note'] = (
        'highest receive rate (messages / wall-clock log-time span) of the flood and the '
        'lossless paced runs; the publisher process shares the 2 cores, so it is a lower '
        'bound of what the recorder alone can take')
    results['recorder_cpu_percent_at_10khz_3_topics'] = \
        results['cpu']['cpu_percent_of_one_core']
    shutil.rmtree(work, ignore_errors=True)
    return results


if __name__ == '__main__':
    import json
    print(json.dumps(run(quick='--quick' in sys.argv), indent=2))
