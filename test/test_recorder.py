"""The ``recorder`` node, started as ``ros2 run`` does (ament index, own domain), fed at a
known rate and count by an rclpy publisher in the test process (the sim-time test: by a
publisher process with the recorder's deep-SHM Fast DDS profile, see FEEDER).

- wall time, default topics: every message recorded (no loss at 3 kHz x 3 topics), the bag
  opens with rosbags' AnyReader, the mcap reader and read_bag with the right topics, types,
  counts, values and time span; a topic that appears later is picked up; counts are on
  /diagnostics and in the shutdown log; parameters are refused at runtime;
- sim time, namespaced (``-r __ns:=/g1``): log time = the /clock sim time, /g1 recorded,
  /g2 not;
- SIGKILL: the bag still opens and holds every complete chunk (idle kill: exactly the
  flushed ones; mid-stream kill: at most the last chunk and what was in flight missing);
- an existing ``output`` and a bad parameter are refused with exit code 2 and one line;
- no process and no Fast DDS shared-memory segment of the recorder left behind (a
  clean exit removes its own; after SIGKILL the launcher removes them).
"""
from __future__ import annotations

import os
import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from ros_probes import DiagnosticsLog

from piezo_force_control.bag import read_bag, repair_bag
from piezo_force_control.bag.metadata import load_metadata

pytestmark = pytest.mark.ros

READY = r'recorder ready'
SIM_T0_NS = 1_000_000_000          # sim time of step 0 (1 s, so that 0 = "no clock" shows)
STEP_NS = 100_000                  # 10 kHz sim steps


# --- helpers ---------------------------------------------------------------------------

def deep_qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                      reliability=ReliabilityPolicy.RELIABLE)


class Feed:
    """Publishers on the test node, paced by the wall clock."""

    def __init__(self, node):
        self.node = node
        self.pubs: dict[str, object] = {}

    def add(self, topic: str, msg_type):
        self.pubs[topic] = self.node.create_publisher(msg_type, topic, deep_qos())
        return self.pubs[topic]

    def wait_matched(self, topics, count: int = 1, timeout: float = 30.0) -> None:
        from piezo_force_control.nodes._running import wait_for_matched
        for topic in topics:
            assert wait_for_matched(self.node, self.pubs[topic], count, timeout), \
                f'{topic}: no recorder subscription after {timeout} s'

    def run(self, steps: int, rate_hz: float, publish_step, stop_after=None) -> int:
        """Call ``publish_step(k)`` for k < steps at ``rate_hz``; ``stop_after(k)`` true
        ends early. Returns the steps done."""
        t0 = time.monotonic()
        for k in range(steps):
            due = t0 + k / rate_hz
            while time.monotonic() < due:
                pass
            publish_step(k)
            if stop_after is not None and stop_after(k):
                return k + 1
        return steps

    def wait_acked(self, timeout: float = 20.0) -> None:
        from rclpy.duration import Duration
        for topic, pub in self.pubs.items():
            assert pub.wait_for_all_acked(Duration(seconds=timeout)), f'{topic}: not acked'


def start_recorder(launcher, bag: Path, **kwargs):
    parameters = {'output': str(bag), 'discovery_interval': 0.2, 'diagnostics_period': 0.2}
    parameters.update(kwargs.pop('parameters', {}))
    rec = launcher.start('recorder', parameters=parameters, **kwargs)
    assert rec.wait_for_output(READY, 60), rec.output()
    return rec


def own_segments(processes) -> list[str]:
    """The Fast DDS shared-memory segments (``fastrtps_<16 hex>``, one per participant)
    that the processes created and that are still in /dev/shm. (Port files are shared by
    every participant of a domain and re-opened by live peers, so they are not counted.)"""
    present = set(os.listdir('/dev/shm'))
    return sorted(name for p in processes for name in p.shm_files
                  if re.match(r'^fastrtps_[0-9a-z]{16}$', name) and name in present)


def stop_with_sigint(launcher, process, timeout: float = 20.0) -> int:
    """SIGINT, wait for the exit code (the node's own clean-up, no launcher help)."""
    process.send_signal(signal.SIGINT)
    return launcher.wait_for_exit(process, timeout)


def anyreader_counts(bag: Path, deserialize_topics=()) -> tuple[dict, dict, dict]:
    """(counts, types, decoded messages of ``deserialize_topics``) through rosbags."""
    from rosbags.highlevel import AnyReader
    counts, types, decoded = {}, {}, {t: [] for t in deserialize_topics}
    with AnyReader([bag]) as reader:
        for conn in reader.connections:
            types[conn.topic] = conn.msgtype
        for conn, log_ns, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic in decoded:
                decoded[conn.topic].append((log_ns, reader.deserialize(raw, conn.msgtype)))
    return counts, types, decoded


def mcap_counts(bag: Path) -> tuple[dict, dict]:
    """(counts of decoded messages, summary statistics counts) through the mcap reader."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    (path,) = bag.glob('*.mcap')
    counts: dict[str, int] = {}
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            assert decoded is not None
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        summary = reader.get_summary()
        by_id = {cid: ch.topic for cid, ch in summary.channels.items()}
        stats = {by_id[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}
    return counts, stats


# --- wall time, default topics -----------------------------------------------------------

def test_records_every_message_with_topics_types_counts_and_span(launcher, ros_node, tmp_path):
    from geometry_msgs.msg import WrenchStamped
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64
    from piezo_force_control.nodes._params import RemoteParameters
    bag = tmp_path / 'run1'
    rec = start_recorder(launcher, bag)
    diag = DiagnosticsLog(ros_node)
    feed = Feed(ros_node)
    volt = feed.add('cantilever/voltage', Float64)
    force = feed.add('cantilever/force', WrenchStamped)
    clock = feed.add('/clock', Clock)
    other = feed.add('/not_recorded', Float64)
    feed.wait_matched(['cantilever/voltage', 'cantilever/force', '/clock'])

    # a runtime change is refused, the recorder runs on
    remote = RemoteParameters(ros_node, ros_node.executor, '/recorder')
    (result,) = remote.set({'chunk_size': 4096})
    assert not result.successful and 'read at start-up only' in result.reason

    steps = 3000
    f64, wrench, tick = Float64(), WrenchStamped(), Clock()

    def step(k):
        t = SIM_T0_NS + k * STEP_NS
        f64.data = float(k)
        volt.publish(f64)
        wrench.header.stamp.sec, wrench.header.stamp.nanosec = divmod(t, 10**9)
        wrench.wrench.force.x = k * 1e-6
        force.publish(wrench)
        tick.clock.sec, tick.clock.nanosec = divmod(t, 10**9)
        clock.publish(tick)
        other.publish(f64)

    t_start = time.time_ns()
    assert feed.run(steps, 3000.0, step) == steps          # 3 kHz x 3 recorded topics
    t_end = time.time_ns()

    # a topic that appears later is picked up by the periodic graph scan
    late = feed.add('finger/position', Float64)
    feed.wait_matched(['finger/position'], timeout=20)
    for k in range(100):
        f64.data = 1e-6 * k
        late.publish(f64)
    feed.wait_acked()
    # (acked = in the recorder's reader queue; a re-sent sample may still be on its way
    # when an older status arrives, so wait for the status that has everything)
    status = diag.wait('/recorder', lambda v: all(
        v.get(f'count {topic}') == str(n) for topic, n in (
            ('/finger/position', 100), ('/cantilever/voltage', steps),
            ('/cantilever/force', steps), ('/clock', steps))))
    assert int(status['flushed']) <= int(status['messages'])
    assert status['_level'] == 0 and status['output'] == str(bag)
    assert 'count /not_recorded' not in status

    assert stop_with_sigint(launcher, rec) == 0, rec.output()
    assert rec.shm_files and not own_segments([rec])     # removed by the node itself
    log = rec.output()
    assert f'/cantilever/voltage {steps}' in log and '/finger/position 100' in log, log

    expected = {'/cantilever/voltage': steps, '/cantilever/force': steps, '/clock': steps,
                '/finger/position': 100}
    counts, types, decoded = anyreader_counts(bag, ['/cantilever/voltage', '/cantilever/force'])
    diag_count = counts.pop('/diagnostics')
    assert diag_count >= 2                              # its own status, recorded too
    assert counts == expected
    assert types == {'/cantilever/voltage': 'std_msgs/msg/Float64',
                     '/cantilever/force': 'geometry_msgs/msg/WrenchStamped',
                     '/clock': 'rosgraph_msgs/msg/Clock',
                     '/finger/position': 'std_msgs/msg/Float64',
                     '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    # values in order, none lost or duplicated; wall-clock log times inside the run
    volts = decoded['/cantilever/voltage']
    assert [m.data for _, m in volts] == [float(k) for k in range(steps)]
    log_ns = np.array([t for t, _ in volts])
    assert np.all(np.diff(log_ns) >= 0)
    slack_ns = 3_000_000_000            # a re-sent sample can arrive ~0.6 s late (see FEEDER)
    assert t_start <= log_ns[0] and log_ns[-1] <= t_end + slack_ns
    span = (log_ns[-1] - log_ns[0]) * 1e-9
    assert 0.5 * (steps - 1) / 3000.0 < span < (t_end - t_start + slack_ns) * 1e-9
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
              for _, m in decoded['/cantilever/force']]
    assert stamps == [SIM_T0_NS + k * STEP_NS for k in range(steps)]

    mcap_decoded, stats = mcap_counts(bag)
    assert {k: v for k, v in mcap_decoded.items() if k != '/diagnostics'} == expected
    assert stats == mcap_decoded

    rec_data = read_bag(bag, strict=True)
    assert rec_data['cantilever/force'].count == steps
    assert np.allclose(rec_data['cantilever/force'].values, np.arange(steps) * 1e-6)
    info = load_metadata(bag)
    meta_counts = {t['topic_metadata']['name']: t['message_count']
                   for t in info['topics_with_message_count']}
    assert meta_counts == {**expected, '/diagnostics': diag_count}
    with open(next(bag.glob('*.mcap')), 'rb') as stream:
        from mcap.reader import make_reader
        summary = make_reader(stream).get_summary()
    assert {ci.compression for ci in summary.chunk_indexes} == {'zstd'}
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}


# --- sim time, namespaces --------------------------------------------------------------

#: A publisher process for the sim-time test: ``/clock`` t_k first, then the samples of
#: step k (as the cantilever node does), at a paced rate; with the recorder's Fast DDS
#: profile (deep SHM buffers: no transport drop, so no topic is delayed by a re-send).
FEEDER = r'''
import sys, time
import rclpy
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64
steps, rate = int(sys.argv[1]), float(sys.argv[2])
t0_ns, step_ns = int(sys.argv[3]), int(sys.argv[4])
rclpy.init()
node = rclpy.create_node('feeder')
qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                 reliability=ReliabilityPolicy.RELIABLE)
clock = node.create_publisher(Clock, '/clock', qos)
force1 = node.create_publisher(WrenchStamped, '/g1/cantilever/force', qos)
volt1 = node.create_publisher(Float64, '/g1/cantilever/voltage', qos)
force2 = node.create_publisher(WrenchStamped, '/g2/cantilever/force', qos)
deadline = time.monotonic() + 30
while any(p.get_subscription_count() < 1 for p in (clock, force1, volt1)):
    if time.monotonic() > deadline:
        print('not matched', flush=True)
        sys.exit(3)
    time.sleep(0.01)
time.sleep(0.5)                        # a /g2 subscription would show by now
print(f'g2 subscribers {force2.get_subscription_count()}', flush=True)
tick, wrench, f64 = Clock(), WrenchStamped(), Float64()
start = time.monotonic()
for k in range(steps):
    while time.monotonic() < start + k / rate:
        pass
    sec, nsec = divmod(t0_ns + k * step_ns, 10**9)
    tick.clock.sec, tick.clock.nanosec = sec, nsec
    clock.publish(tick)
    wrench.header.stamp.sec, wrench.header.stamp.nanosec = sec, nsec
    wrench.wrench.force.x = float(k)
    force1.publish(wrench)
    force2.publish(wrench)
    f64.data = float(k)
    volt1.publish(f64)
for pub in (clock, force1, volt1, force2):
    pub.wait_for_all_acked(Duration(seconds=20))
print(f'done {steps}', flush=True)
node.destroy_node()
rclpy.shutdown()
'''


def _mismatch(name: str, got: np.ndarray, want: np.ndarray) -> str:
    bad = np.flatnonzero(got != want)
    if not bad.size:
        return ''
    lag = int(np.max(np.abs(got[bad] - want[bad])) // STEP_NS)
    return f'{name}: {bad.size} log times off (first at step {bad[0]}, up to {lag} steps)'


def test_sim_time_log_times_and_namespace(launcher, tmp_path):
    import sys
    from piezo_force_control.fastdds import FASTDDS_PROFILE_ENV, write_fastdds_profile
    bag = tmp_path / 'g1'
    rec = start_recorder(launcher, bag, namespace='/g1', parameters={'use_sim_time': True})
    assert '/g1/cantilever/force' in rec.output()
    profile = write_fastdds_profile(tmp_path / 'fastdds.xml')
    steps = 2000
    feeder = launcher.start_command(
        [sys.executable, '-c', FEEDER, str(steps), '2000', str(SIM_T0_NS), str(STEP_NS)],
        name='feeder', env={FASTDDS_PROFILE_ENV: profile})
    assert feeder.wait_for_output(r'g2 subscribers \d+|not matched', 60), feeder.output()
    assert 'g2 subscribers 0' in feeder.output(), feeder.output()
    assert feeder.wait_for_output(r'done \d+', 60), feeder.output()
    assert launcher.wait_for_exit(feeder, 20) == 0, feeder.output()
    time.sleep(0.2)
    assert stop_with_sigint(launcher, rec) == 0, rec.output()
    assert not own_segments([rec, feeder])

    data = read_bag(bag, strict=True)
    counts = data.counts
    assert counts['/clock'] == steps
    assert counts['/g1/cantilever/force'] == steps
    assert counts['/g1/cantilever/voltage'] == steps
    assert not any(name.startswith('/g2') for name in data.types)
    sim = SIM_T0_NS + STEP_NS * np.arange(steps)
    # every /clock message logged at exactly its own time
    assert np.array_equal(data['/clock'].log_time_ns, sim)
    assert np.array_equal(data['/clock'].fields['clock_ns'], sim)
    # samples published after /clock t_k are logged at t_k (log time = node sim clock)
    force = data['/g1/cantilever/force']
    volt = data['/g1/cantilever/voltage']
    assert np.array_equal(force.stamp_ns, sim)
    assert np.array_equal(volt.values, np.arange(steps, dtype=float))
    problems = [_mismatch('force', force.log_time_ns, sim),
                _mismatch('voltage', volt.log_time_ns, sim)]
    assert not any(problems), '; '.join(p for p in problems if p)
    counts_any, _, _ = anyreader_counts(bag)
    assert {k: v for k, v in counts_any.items() if k != '/diagnostics'} == {
        '/clock': steps, '/g1/cantilever/force': steps, '/g1/cantilever/voltage': steps}
    assert load_metadata(bag)['custom_data']['log_time'] == 'sim'


# --- SIGKILL -----------------------------------------------------------------------------

RECORD_BYTES = 31 + 12                     # MCAP message record of one Float64 (CDR 12 B)


def _open_after_kill(bag: Path) -> tuple[dict, bool]:
    """AnyReader counts; repair first only if the kill tore the one write of a chunk."""
    try:
        return anyreader_counts(bag)[0], False
    except Exception:                       # noqa: BLE001 - torn last write (rare)
        assert repair_bag(bag).repaired
        return anyreader_counts(bag)[0], True


def test_sigkill_keeps_every_complete_chunk(launcher, ros_node, tmp_path):
    from std_msgs.msg import Float64
    chunk_size = 4096
    per_chunk = chunk_size // RECORD_BYTES + 1          # messages in one chunk at most
    # a: size-only chunks, killed while idle; b: time-flushed, killed mid-stream
    bag_a, bag_b = tmp_path / 'kill_a', tmp_path / 'kill_b'
    common = {'topics': ['cantilever/voltage'], 'chunk_size': chunk_size}
    rec_a = start_recorder(launcher, bag_a, node_name='rec_a',
                           parameters={**common, 'flush_interval': 0.0})
    rec_b = start_recorder(launcher, bag_b, node_name='rec_b',
                           parameters={**common, 'flush_interval': 0.05,
                                       'diagnostics_period': 0.05})
    diag = DiagnosticsLog(ros_node)
    feed = Feed(ros_node)
    volt = feed.add('cantilever/voltage', Float64)
    feed.wait_matched(['cantilever/voltage'], count=2)
    msg = Float64()

    def step(k):
        msg.data = float(k)
        volt.publish(msg)

    first = 3000
    feed.run(first, 3000.0, step)
    feed.wait_acked()
    done = diag.wait('/rec_a', lambda v: v.get('count /cantilever/voltage') == str(first))
    diag.wait('/rec_b', lambda v: v.get('count /cantilever/voltage') == str(first))
    flushed_a = int(done['flushed'])
    assert 0 < first - flushed_a < per_chunk             # the open chunk only
    rec_a.send_signal(signal.SIGKILL)
    assert rec_a.wait(10) == -signal.SIGKILL

    # b: killed while the stream runs (2000 more at 2 kHz from a thread; the kill comes
    # when b's status shows 800 of them, seen within its 50 ms diagnostics period)
    published = [first]

    def stream():
        for k in range(2000):
            if stop.is_set():
                return
            due = t0 + k / 2000.0
            while time.monotonic() < due:
                pass
            step(first + k)
            published[0] = first + k + 1
    stop = threading.Event()
    t0 = time.monotonic()
    publisher = threading.Thread(target=stream, daemon=True)
    publisher.start()
    status = diag.wait('/rec_b', lambda v: int(v['count /cantilever/voltage']) >= first + 800,
                       timeout=20)
    rec_b.send_signal(signal.SIGKILL)
    state = {'flushed_b': int(status['flushed']),
             'count_b': int(status['count /cantilever/voltage']),
             'published_at_kill': published[0]}
    publisher.join(10)
    stop.set()
    sent = published[0]
    assert rec_b.wait(10) == -signal.SIGKILL
    for rec in (rec_a, rec_b):
        launcher.stop_process(rec)                        # reaps, cleans leaked SHM
    assert rec_a.shm_files and not own_segments([rec_a, rec_b])

    counts_a, repaired_a = _open_after_kill(bag_a)
    counts_b, repaired_b = _open_after_kill(bag_b)
    # idle kill: exactly the flushed chunks, nothing more lost
    assert counts_a == {'/cantilever/voltage': flushed_a}
    data_a = read_bag(bag_a)['cantilever/voltage']
    assert np.array_equal(data_a.values, np.arange(flushed_a, dtype=float))
    assert mcap_counts(bag_a)[0] == counts_a
    # mid-stream kill: a prefix of what was published, holding everything reported flushed
    # and, of what it had received, all but at most one chunk (the open one)
    got_b = counts_b['/cantilever/voltage']
    data_b = read_bag(bag_b)['cantilever/voltage']
    assert np.array_equal(data_b.values, np.arange(got_b, dtype=float))
    assert got_b >= state['flushed_b'] > first - per_chunk
    assert got_b >= state['count_b'] - per_chunk, (state, got_b, repaired_b)
    assert state['count_b'] < state['published_at_kill'] < first + 2000    # mid-stream
    assert got_b <= sent
    assert mcap_counts(bag_b)[0] == counts_b
    assert load_metadata(bag_b)['message_count'] <= got_b     # metadata.yaml of the last chunk


# --- refused start-ups -------------------------------------------------------------------

def test_refuses_existing_output_and_bad_parameters(launcher, tmp_path):
    existing = tmp_path / 'taken'
    existing.mkdir()
    (existing / 'keep.txt').write_text('mine')
    rec = launcher.start('recorder', parameters={'output': str(existing)})
    assert launcher.wait_for_exit(rec, 60) == 2
    err = rec.stderr_tail()
    assert err and err[-1].startswith('recorder: error: output: ') and 'already exists' in err[-1]
    assert sorted(os.listdir(existing)) == ['keep.txt']

    bad = launcher.start('recorder', parameters={'output': str(tmp_path / 'new'),
                                                 'compression': 'bz2'})
    assert launcher.wait_for_exit(bad, 60) == 2
    assert 'compression: must be one of zstd, lz4, none' in bad.stderr_tail()[-1]
    assert not (tmp_path / 'new').exists()

    name = launcher.start('recorder', parameters={'output': str(tmp_path / 'new'),
                                                  'topics': ['cantilever/force', 'bad name']})
    assert launcher.wait_for_exit(name, 60) == 2
    assert "topics: 'bad name': invalid topic name" in name.stderr_tail()[-1]
    assert not (tmp_path / 'new').exists()
