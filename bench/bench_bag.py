"""Bag I/O speed: vectorized series writing, reading into numpy, streaming (recorder) writes.

- write / read throughput of Float64 and WrenchStamped series (messages/s, medians);
- the identification-sized case: 6 million Float64 messages (10 min at 10 kHz) read in
  time and peak memory (RSS of a fresh process, and its Python/numpy heap by tracemalloc);
- per-message ``write_raw`` throughput, atomic and crash-safe (the recorder's mode);
- rosbags' AnyReader on the same bag, as a reference point.
"""
from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time

import numpy as np

try:
    from bench._timing import median_time
except ImportError:                                    # run as a script from bench/
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from bench._timing import median_time

from piezo_force_control.bag import BagWriter, read_bag

FS = 10_000.0


def _signal(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) / FS
    rng = np.random.default_rng(seed)
    return t, 30 * np.sin(2 * np.pi * 0.1 * t) + 1e-3 * rng.standard_normal(n)


def _series_bag(path: str, n: int, kind: str) -> None:
    t, v = _signal(n)
    with BagWriter(path, overwrite=True) as bag:
        if kind == 'float64':
            bag.write_float64_series('/cantilever/voltage', t, v)
        else:
            bag.write_wrench_force_series('/cantilever/force', t, v * 2.6e-4,
                                          frame_id='force_cantilever_tip')


def _stream(path: str, n: int, crash_safe: bool) -> None:
    hdr = b'\x00\x01\x00\x00'
    payloads = [hdr + struct.pack('<d', 0.5 * k) for k in range(1024)]
    writer = BagWriter(path, crash_safe=crash_safe, overwrite=True)
    write = writer.write_raw
    for k in range(n):
        write('/cantilever/voltage', 'std_msgs/msg/Float64', payloads[k & 1023], k * 100_000)
    writer.close()


def _rosbags_read(path: str) -> int:
    from pathlib import Path
    from rosbags.highlevel import AnyReader
    n = 0
    with AnyReader([Path(path)]) as reader:
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return n


def _vm_hwm_code() -> str:
    # ru_maxrss survives fork+exec on Linux (a child inherits its parent's high-water
    # mark), so a fresh process reads its own peak from /proc/self/status (VmHWM).
    return ('def hwm():\n'
            '    for line in open("/proc/self/status"):\n'
            '        if line.startswith("VmHWM:"):\n'
            '            return int(line.split()[1]) / 1024.0\n')


def _big_read_child(path: str) -> dict:
    """Time and peak memory of reading ``path`` in a fresh process."""
    code = (
        'import json, time, tracemalloc\n' + _vm_hwm_code() +
        'from piezo_force_control.bag import read_bag\n'
        'base = hwm()\n'
        't0 = time.perf_counter()\n'
        f'rec = read_bag({path!r})\n'
        'dt = time.perf_counter() - t0\n'
        'peak = hwm()\n'
        'n = rec["cantilever/voltage"].count\n'
        'del rec\n'
        'tracemalloc.start()\n'
        f'rec = read_bag({path!r})\n'
        'heap = tracemalloc.get_traced_memory()[1] / 2**20\n'
        'print(json.dumps({"seconds": dt, "peak_rss_mb": peak, "rss_after_import_mb": base,'
        ' "tracemalloc_peak_mb": heap, "messages": n}))\n')
    env = {k: v for k, v in os.environ.items() if k != '_ROS_WHEELS_BOOTSTRAP_COMPLETE'}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env['PYTHONPATH'] = root + os.pathsep + env.get('PYTHONPATH', '')
    import json
    out = subprocess.run([sys.executable, '-c', code], check=True, capture_output=True,
                         text=True, env=env, timeout=300)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(quick: bool = False) -> dict:
    n = 200_000 if quick else 1_000_000
    big = 1_000_000 if quick else 6_000_000
    stream_n = 100_000 if quick else 300_000
    work = tempfile.mkdtemp(prefix='bench_bag_')
    try:
        results: dict = {'messages_per_series': n}
        for kind in ('float64', 'wrench'):
            path = os.path.join(work, kind)
            w = median_time(lambda: _series_bag(path, n, kind), repeat=3)
            r = median_time(lambda: read_bag(path), repeat=3)
            results[f'series_write_{kind}'] = {**w, 'msgs_per_s': n / w['median_s']}
            results[f'read_{kind}'] = {**r, 'msgs_per_s': n / r['median_s']}
            results[f'bag_bytes_per_msg_{kind}'] = (
                os.path.getsize(os.path.join(path, f'{kind}_0.mcap')) / n)

        ref_path = os.path.join(work, 'float64')
        small = 100_000
        _series_bag(ref_path, small, 'float64')
        t0 = time.perf_counter()
        _rosbags_read(ref_path)
        rosbags_rate = small / (time.perf_counter() - t0)
        ours = median_time(lambda: read_bag(ref_path), repeat=3)
        results['rosbags_anyreader_msgs_per_s'] = rosbags_rate
        results['speedup_vs_rosbags'] = small / ours['median_s'] / rosbags_rate

        stream = {}
        for crash_safe in (False, True):
            path = os.path.join(work, f'stream{int(crash_safe)}')
            s = median_time(lambda: _stream(path, stream_n, crash_safe), repeat=3)
            stream['crash_safe' if crash_safe else 'atomic'] = {
                **s, 'msgs_per_s': stream_n / s['median_s']}
        results['stream_write_raw'] = stream

        big_path = os.path.join(work, 'big')
        t0 = time.perf_counter()
        _series_bag(big_path, big, 'float64')
        write_s = time.perf_counter() - t0
        child = _big_read_child(big_path)
        results[f'read_{big // 1_000_000}M_float64'] = {
            **child, 'write_seconds': write_s,
            'bag_mb': os.path.getsize(os.path.join(big_path, 'big_0.mcap')) / 1e6,
            'msgs_per_s': big / child['seconds']}
        results['goal'] = ('6 M Float64 messages read in well under 15 s and < 1 GB RAM; '
                           'recorder write_raw well above the ~43k msg/s a composed graph '
                           'produces')
        return results
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == '__main__':
    import json
    print(json.dumps(run(quick='--quick' in sys.argv), indent=2))
