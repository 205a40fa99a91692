"""Timing helpers for the benchmarks: medians of repeated runs, peak memory in a child."""
from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from typing import Callable


def median_time(fn: Callable[[], object], repeat: int = 5, warmup: int = 1) -> dict:
    """Median and spread of ``fn()``'s wall time (s) over ``repeat`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return {'median_s': statistics.median(times), 'min_s': min(times), 'max_s': max(times),
            'runs': repeat}


def median_of(runs: list[dict], key: str) -> float:
    """Median of ``key`` over the runs that have it (NaN if none do)."""
    values = [run[key] for run in runs if run.get(key) is not None]
    return statistics.median(values) if values else float('nan')


def peak_rss_mb(code: str) -> float:
    """Peak resident memory (MB) of a fresh Python running ``code`` (its own process, so
    the number is not polluted by the caller's allocations). Read from VmHWM: ru_maxrss
    carries the parent's peak across fork and exec on Linux."""
    probe = (code + '\nimport json\n'
             'hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0]\n'
             'print(json.dumps(int(hwm.split()[1]) / 1024.0))')
    out = subprocess.run([sys.executable, '-c', probe], check=True, capture_output=True,
                         text=True)
    return float(json.loads(out.stdout.strip().splitlines()[-1]))
