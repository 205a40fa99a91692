"""A crash-safe (recorder-mode) BagWriter in a real process, killed with SIGKILL: the bag
opens with rosbags, the mcap reader and read_bag, holding at least every chunk reported
flushed, each message intact."""
import os
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from piezo_force_control.bag import read_bag, repair_bag

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import struct, sys, time
from piezo_force_control.bag import BagWriter
writer = BagWriter(sys.argv[1], crash_safe=True, chunk_size=32 * 1024, flush_interval_s=0.05)
hdr = b'\x00\x01\x00\x00'
k, last = 0, -1
while True:
    t = k * 100_000                                   # sim time, 10 kHz
    writer.write_raw('/cantilever/voltage', 'std_msgs/msg/Float64',
                     hdr + struct.pack('<d', k * 0.5), t)
    sec, nsec = divmod(t, 10 ** 9)
    writer.write_raw('/cantilever/force', 'geometry_msgs/msg/WrenchStamped',
                     hdr + struct.pack('<iII', sec, nsec, 4) + b'tip\x00'
                     + struct.pack('<6d', k * 1e-6, 0, 0, 0, 0, 0), t)
    if k % 100 == 0:
        writer.write_raw('/clock', 'rosgraph_msgs/msg/Clock',
                         hdr + struct.pack('<iI', sec, nsec), t)
    k += 1
    if writer.chunk_count != last:
        last = writer.chunk_count
        print(writer.chunk_count, writer.flushed_count, flush=True)
    if k % 500 == 0:
        time.sleep(0.002)                             # like a recorder waiting on DDS
'''


def run_and_kill(tmp_path, bag, min_chunks, extra_delay_s):
    script = tmp_path / 'child.py'
    script.write_text(CHILD)
    env = {k: v for k, v in os.environ.items() if k != '_ROS_WHEELS_BOOTSTRAP_COMPLETE'}
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    env['ROS_LOG_DIR'] = str(tmp_path / 'ros_log')
    proc = subprocess.Popen([sys.executable, str(script), str(bag)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    last = (0, 0)
    try:
        selector = selectors.DefaultSelector()
        selector.register(proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + 60
        while last[0] < min_chunks:
            assert time.monotonic() < deadline, 'child made no progress'
            assert proc.poll() is None, proc.stderr.read()
            if selector.select(timeout=1.0):
                line = proc.stdout.readline()
                if line:
                    chunks, flushed = map(int, line.split())
                    last = (chunks, flushed)
        time.sleep(extra_delay_s)          # kill at an arbitrary point, mid-chunk
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()
    return last


def check(rec, at_least):
    volt, force = rec['cantilever/voltage'], rec['cantilever/force']
    assert volt.count + force.count + rec['/clock'].count >= at_least
    k = volt.log_time_ns // 100_000
    assert np.array_equal(k, np.arange(k.size))                # no gap, no duplicate
    assert np.array_equal(volt.values, k * 0.5)
    j = force.stamp_ns // 100_000
    assert np.array_equal(j, np.arange(j.size))
    assert np.array_equal(force.values, j * 1e-6)
    assert np.array_equal(rec['/clock'].fields['clock_ns'], rec['/clock'].log_time_ns)
    return volt.count + force.count + rec['/clock'].count


@pytest.mark.parametrize('delay', [0.0, 0.037])
def test_sigkilled_recorder_leaves_a_readable_bag(tmp_path, delay):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    bag = tmp_path / 'rec'
    chunks, flushed = run_and_kill(tmp_path, bag, min_chunks=12, extra_delay_s=delay)
    assert chunks >= 12 and flushed > 0
    assert not (tmp_path / 'rec.partial').exists()

    rec = read_bag(bag)
    total = check(rec, flushed)
    # rosbags and the mcap reader open it as it is (repair only if the kill hit the one
    # write that replaces the provisional summary, which check_repair covers)
    try:
        with AnyReader([bag]) as reader:
            counts = {}
            for conn, _, raw in reader.messages():
                reader.deserialize(raw, conn.msgtype)
                counts[conn.topic] = counts.get(conn.topic, 0) + 1
        repaired = False
    except Exception:                                            # torn last write
        assert repair_bag(bag).repaired
        repaired = True
        with AnyReader([bag]) as reader:
            counts = {}
            for conn, _, raw in reader.messages():
                counts[conn.topic] = counts.get(conn.topic, 0) + 1
    assert counts == {t: n for t, n in read_bag(bag).counts.items()}
    assert sum(counts.values()) >= flushed
    with open(next(bag.glob('*.mcap')), 'rb') as stream:
        reader = make_reader(stream, validate_crcs=True, decoder_factories=[DecoderFactory()])
        n = sum(1 for _ in reader.iter_decoded_messages())
    assert n == sum(counts.values())
    if not repaired:
        assert n == total
        assert repair_bag(bag).repaired is False
