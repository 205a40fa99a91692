"""Identification speed and memory (issue 5): ``piezo-force identify`` on long recordings.

The recording is the identification experiment (weight test, 0.1 Hz +-50 V sine, 30 V
step held 20 s) repeated, at 10 kHz, as the simulator's bag (voltage, deflection, force,
tip load, /clock). Each length is identified end to end (bag read, uniform grid, segment
detection, every estimator and the simulator fit) in a fresh process, which reports its
wall time per phase and its peak memory (``resource.getrusage(RUSAGE_SELF).ru_maxrss``
and /proc VmHWM). Three lengths show the growth; the goal is 10 min (6 million samples a
signal) in <= 30 s and <= 2 GB.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

MINUTES = (2.5, 5.0, 10.0)
FS = 10_000.0

_GENERATE = '''
import sys
from piezo_force_control.ident.experiments import simulate_experiment, write_experiment_bag
res, u, load = simulate_experiment({}, seed=1, duration=float(sys.argv[2]))
write_experiment_bag(sys.argv[1], res, u, load)
'''

_IDENTIFY = '''
import json, resource, sys, time
t0 = time.perf_counter()
from piezo_force_control.recording import load_recording
from piezo_force_control.ident.identify import identify_recording
from piezo_force_control.params import dump_params_file
t1 = time.perf_counter()
rec = load_recording(sys.argv[1], required=("voltage", "deflection"),
                     signals=("voltage", "deflection", "force", "tip_load"))
t2 = time.perf_counter()
result = identify_recording(rec)
t3 = time.perf_counter()
dump_params_file(sys.argv[2], result.params_sections())
t4 = time.perf_counter()
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0]
print(json.dumps({
    "import_s": t1 - t0, "read_and_grid_s": t2 - t1, "identify_s": t3 - t2,
    "write_s": t4 - t3, "total_s": t4 - t1, "samples": len(rec),
    "ru_maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    "vm_hwm_mb": int(hwm.split()[1]) / 1024.0,
    "identified": {k: v.value for k, v in result.estimates.items()},
    "segments": len(result.segments.all())}))
'''


def _cache_dir() -> str:
    path = os.path.join(tempfile.gettempdir(), 'piezo_force_bench_ident')
    os.makedirs(path, exist_ok=True)
    return path


def recording(minutes: float) -> str:
    """The bag of ``minutes`` of the repeated experiment (generated once, cached)."""
    path = os.path.join(_cache_dir(), f'exp_{minutes:g}min')
    if not os.path.isdir(path):
        subprocess.run([sys.executable, '-c', _GENERATE, path, str(60.0 * minutes)],
                       check=True)
    return path


def identify_in_child(bag: str) -> dict:
    """Identify ``bag`` in a fresh Python (one BLAS thread is set by the library)."""
    out_yaml = os.path.join(_cache_dir(), 'out.yaml')
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, '-c', _IDENTIFY, bag, out_yaml], check=True,
                          capture_output=True, text=True)
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    figures['process_s'] = time.perf_counter() - start
    return figures


def run(quick: bool = False) -> dict:
    """Time and peak memory of identification at 2-3 lengths (``quick``: 1 and 2 min)."""
    lengths = (1.0, 2.0) if quick else MINUTES
    rows = []
    for minutes in lengths:
        bag = recording(minutes)
        fig = identify_in_child(bag)
        fig['minutes'] = minutes
        fig['bag_mb'] = sum(os.path.getsize(os.path.join(bag, f))
                            for f in os.listdir(bag)) / 1e6
        fig['us_per_sample'] = 1e6 * fig['total_s'] / fig['samples']
        rows.append(fig)
    last = rows[-1]
    first = rows[0]
    growth_time = (last['total_s'] / first['total_s']) / (last['samples'] / first['samples'])
    growth_mem = ((last['vm_hwm_mb'] - 150) / max(first['vm_hwm_mb'] - 150, 1.0)) / \
        (last['samples'] / first['samples'])
    return {
        'lengths': rows,
        'time_growth_vs_linear': growth_time,
        'memory_growth_vs_linear': growth_mem,
        'goal': '10 min at 10 kHz (6 M samples a signal): <= 30 s and <= 2 GB',
        'goal_met': (not quick and last['total_s'] <= 30.0 and last['vm_hwm_mb'] <= 2048.0),
    }


if __name__ == '__main__':
    print(json.dumps(run(quick='--quick' in sys.argv), indent=2))
