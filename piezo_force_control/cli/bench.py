"""``piezo-force bench``: run the benchmarks in bench/ and write their figures as JSON.

Each ``bench/bench_NAME.py`` has ``run(...) -> dict``; results from one invocation are
measured side by side on the same machine, with the machine's load recorded, because this
machine is shared and noisy. Only from a source checkout (bench/ is not installed).
"""
from __future__ import annotations

import argparse
import importlib
import inspect
import os
import platform
import sys
import time

from ..errors import InputError
from ..files import check_outputs, write_json

HELP = 'run the benchmarks (bench/bench_*.py) and write their figures as JSON'


def _bench_dir() -> str:
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.normpath(os.path.join(here, '..', '..', 'bench'))


def available() -> list[str]:
    folder = _bench_dir()
    if not os.path.isdir(folder):
        return []
    return sorted(f[len('bench_'):-3] for f in os.listdir(folder)
                  if f.startswith('bench_') and f.endswith('.py'))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--out', default='bench/results.json', metavar='FILE',
                        help='JSON results (default bench/results.json)')
    parser.add_argument('--only', metavar='NAMES',
                        help='comma-separated benchmarks (default: all): ' + ', '.join(available()))
    parser.add_argument('--quick', action='store_true',
                        help='shorter runs where a benchmark supports it')
    parser.add_argument('--json', metavar='FILE', help='also write the results here')


def _machine() -> dict:
    load = os.getloadavg()
    return {'python': platform.python_version(), 'machine': platform.machine(),
            'cpus': os.cpu_count(), 'load_average_1_5_15': load,
            'openblas_num_threads': os.environ.get('OPENBLAS_NUM_THREADS')}


def run(args: argparse.Namespace) -> int:
    check_outputs({}, {'--out': args.out, '--json': args.json})
    names = available()
    if not names:
        raise InputError(f'{_bench_dir()}: no bench/ folder (benchmarks run from a source '
                         f'checkout)')
    if args.only:
        wanted = [n.strip() for n in args.only.split(',') if n.strip()]
        unknown = [n for n in wanted if n not in names]
        if unknown:
            raise InputError(f'--only: unknown benchmark {unknown[0]!r} '
                             f'(available: {", ".join(names)})')
        names = wanted
    root = os.path.dirname(_bench_dir())
    if root not in sys.path:
        sys.path.insert(0, root)
    results = {'machine_before': _machine(), 'started': time.strftime('%Y-%m-%dT%H:%M:%S'),
               'quick': bool(args.quick), 'benchmarks': {}}
    for i, name in enumerate(names, start=1):
        print(f'[bench] {i}/{len(names)} {name} ...', file=sys.stderr, flush=True)
        module = importlib.import_module(f'bench.bench_{name}')
        kwargs = {}
        if args.quick and 'quick' in inspect.signature(module.run).parameters:
            kwargs['quick'] = True
        start = time.monotonic()
        try:
            figures = module.run(**kwargs)
        except Exception as exc:           # one broken benchmark must not lose the others
            figures = {'error': f'{type(exc).__name__}: {exc}'}
        results['benchmarks'][name] = {'wall_s': time.monotonic() - start,
                                       'results': figures}
        results['machine_after'] = _machine()
        write_json(args.out, results)      # after each benchmark: a stop loses nothing
        print(f'[bench]     {name} done in {time.monotonic() - start:.1f} s', file=sys.stderr,
              flush=True)
    if args.json:
        write_json(args.json, results)
    print(f'[bench] results in {args.out}', file=sys.stderr)
    return 0
