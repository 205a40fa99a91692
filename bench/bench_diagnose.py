"""Benchmark of ``piezo-force diagnose``: the proof suite, speed, and the real recordings.

``run()`` returns a dict (written as JSON by ``python bench/bench_diagnose.py --out FILE``):

- ``suite``: every case of the seeded proof suite
  (:mod:`piezo_force_control.diagnose.suite`: one concealed effect at 2-5 % of the output's
  RMS, or two, or none, under sensor noise, hysteresis and creep), the confusion table
  true effect x named effect (first of the verdict), the rates (named first, held-out fit
  improved, ``none`` on clean recordings) and a Markdown table for the README;
- ``independent``: the independent proof (:mod:`proof.user_path`: reference devices the
  package did not write, recorded through the paper's identification experiments, then
  ``identify`` -> ``diagnose`` through the command line), its confusion table, rates,
  every case's verdict and held-out fits, and the wall time (goal: 30 minutes);
- ``performance``: a 60 s recording at 10 kHz diagnosed through the command line (bag in,
  report and JSON out), wall time and the time inside the diagnosis;
- ``real_data``: the measured recordings shipped in ``data/real/`` (see
  ``bench/real_data_diagnose.py``).

Cases run two at a time (one process each, the diagnosis inside single-process), which
uses the 2 cores better than parallel candidate fits within one case.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from piezo_force_control.diagnose import VOCABULARY, diagnose  # noqa: E402
from piezo_force_control.diagnose.suite import (CaseSpec, generate_case,  # noqa: E402
                                                reduced_specs, suite_specs)


def run_case(spec: CaseSpec) -> dict:
    """Generate and diagnose one case; the row of the benchmark table."""
    t0 = time.perf_counter()
    try:
        case = generate_case(spec)
    except RuntimeError as exc:
        return {'index': spec.index, 'truth': list(spec.effects) or ['none'],
                'error': str(exc)}
    t1 = time.perf_counter()
    d = diagnose(case.recording, case.model, workers=1)
    truth = list(case.spec.effects) or ['none']
    # the held-out fit improves: on average over the outputs, and none gets worse (an
    # effect of one sensor leaves the other output's fit as it was)
    gains = [d.fit_after[k] - d.fit_before[k] for k in d.signals]
    improved = float(np.mean(gains)) > 0.0 and min(gains) > -0.05
    return {
        'index': case.spec.index, 'truth': truth, 'excitation': case.spec.excitation,
        'mode': case.spec.mode, 'object': case.model.get('object.preset'),
        'sizes_percent': {k: round(100 * v, 2) for k, v in case.sizes.items()},
        'variants': case.variants, 'noise_percent': round(100 * case.noise_relative, 3),
        'samples': len(case.recording), 'verdict': d.verdict, 'named_first': d.verdict[0],
        'findings': [(f.effect, round(f.confidence, 3)) for f in d.findings[:4]],
        'fit_before': {k: round(v, 3) for k, v in d.fit_before.items()},
        'fit_after': {k: round(v, 3) for k, v in d.fit_after.items()},
        'improved': bool(improved), 'seconds': round(d.seconds, 2),
        'generate_seconds': round(t1 - t0, 2), 'simulations': d.simulations,
        'description': case.describe()}


def confusion(rows: list[dict]) -> dict:
    """True effect (single-effect and clean cases) x named effect (first of the verdict)."""
    labels = list(VOCABULARY) + ['unexplained']
    table = {t: {n: 0 for n in labels} for t in labels}
    for r in rows:
        if len(r['truth']) != 1:
            continue
        table[r['truth'][0]][r['named_first']] += 1
    return table


def confusion_markdown(table: dict, pairs: list[dict]) -> str:
    labels = list(VOCABULARY) + ['unexplained']
    short = {'object_dynamics': 'object', 'second_mode': 'mode2', 'thermal_drift': 'thermal',
             'sensor_dynamics': 'sensor', 'contact_nonlinearity': 'contact_nl',
             'hysteresis': 'hyst', 'amplifier': 'amp', 'unexplained': 'unexpl.'}
    head = '| true \\ named | ' + ' | '.join(short.get(n, n) for n in labels) + ' | rate |'
    lines = [head, '|' + '---|' * (len(labels) + 2)]
    for t in labels:
        row = table[t]
        total = sum(row.values())
        if not total:
            continue
        cells = [str(row[n]) if row[n] else '.' for n in labels]
        lines.append(f'| {t} | ' + ' | '.join(cells) + f' | {row[t]}/{total} |')
    if pairs:
        both = sum(1 for r in pairs if set(r['truth']) <= set(r['verdict']))
        first = sum(1 for r in pairs if r['named_first'] in r['truth'])
        lines.append('')
        lines.append(f'Two concealed effects: named one of them first in {first}/{len(pairs)}, '
                     f'found both in {both}/{len(pairs)}.')
    return '\n'.join(lines)


def run_suite(specs: list[CaseSpec], processes: int = 2) -> dict:
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context('fork')
    with ProcessPoolExecutor(max_workers=processes, mp_context=ctx) as pool:
        rows = list(pool.map(run_case, specs))
    wall = time.perf_counter() - t0
    failed = [r for r in rows if 'error' in r]
    rows = [r for r in rows if 'error' not in r]
    effect_rows = [r for r in rows if r['truth'] != ['none']]
    single = [r for r in effect_rows if len(r['truth']) == 1]
    pairs = [r for r in effect_rows if len(r['truth']) == 2]
    clean = [r for r in rows if r['truth'] == ['none']]

    def rate(items, pred):
        return round(sum(1 for r in items if pred(r)) / len(items), 4) if items else None

    table = confusion(rows)
    per_effect = {}
    for r in single:
        e = r['truth'][0]
        per_effect.setdefault(e, [0, 0])
        per_effect[e][1] += 1
        per_effect[e][0] += int(r['named_first'] == e)
    return {
        'cases': len(rows), 'not_generated': failed, 'wall_seconds': round(wall, 1),
        'rates': {
            'named_first': rate(effect_rows, lambda r: r['named_first'] in r['truth']),
            'named_first_single': rate(single, lambda r: r['named_first'] == r['truth'][0]),
            'named_first_pairs': rate(pairs, lambda r: r['named_first'] in r['truth']),
            'both_found_pairs': rate(pairs, lambda r: set(r['truth']) <= set(r['verdict'])),
            'held_out_improved': rate(effect_rows, lambda r: r['improved']),
            'none_on_clean': rate(clean, lambda r: r['verdict'] == ['none']),
            'unexplained_on_clean': rate(clean, lambda r: r['verdict'] == ['unexplained']),
            'spurious_extra_effect': rate(effect_rows,
                                          lambda r: bool(set(r['verdict']) - set(r['truth']))),
        },
        'counts': {'single': len(single), 'pairs': len(pairs), 'clean': len(clean)},
        'per_effect_named_first': {e: f'{v[0]}/{v[1]}' for e, v in per_effect.items()},
        'confusion': table,
        'markdown': confusion_markdown(table, pairs),
        'median_case_seconds': float(np.median([r['seconds'] for r in rows])),
        'rows': rows,
    }


def performance(duration_s: float = 60.0, sample_rate: float = 10_000.0) -> dict:
    """A 60 s, 10 kHz recording (voltage steps on a flexible object, the model missing a
    thermal drift of the piezo gain), diagnosed by the command line."""
    from piezo_force_control.params import dump_params_file
    from piezo_force_control.physics import CantileverPlant
    from piezo_force_control.sim.recording import write_simulation_bag

    rng = np.random.default_rng(60)
    n = int(duration_s * sample_rate)
    u = np.zeros(n)
    i = int(0.2 * sample_rate)
    while i < n:
        hold = int(rng.uniform(0.5, 3.0) * sample_rate)
        u[i:i + hold] = rng.uniform(0.0, 60.0)
        i += hold
    model = CantileverPlant({'object.preset': 'flexible'}).params
    truth = dict(model, **{'thermal_drift.enabled': True, 'thermal_drift.amplitude': 0.03,
                           'thermal_drift.time_constant': 40.0})
    res = CantileverPlant(truth, seed=7).simulate(u)
    with tempfile.TemporaryDirectory(prefix='bench_diagnose_') as tmp:
        bag = os.path.join(tmp, 'run60')
        res.t = np.arange(n) / sample_rate
        write_simulation_bag(bag, res, u)
        model_path = os.path.join(tmp, 'model.yaml')
        dump_params_file(model_path, {'cantilever': model})
        out_json = os.path.join(tmp, 'd.json')
        env = dict(os.environ)
        env['PYTHONPATH'] = ROOT + os.pathsep + env.get('PYTHONPATH', '')
        cmd = [sys.executable, '-m', 'piezo_force_control.cli', 'diagnose', bag, '--model',
               model_path, '--json', out_json, '--report', os.path.join(tmp, 'report'),
               '--out', os.path.join(tmp, 'augmented.yaml')]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
        wall = time.perf_counter() - t0
        result = json.load(open(out_json)) if proc.returncode == 0 else None
        progress_lines = [ln for ln in proc.stderr.splitlines() if ln.startswith('[diagnose]')]
        inner = None
        for ln in proc.stdout.splitlines():
            if ln.startswith('verdict:') and '; ' in ln:
                try:
                    inner = float(ln.rsplit('; ', 1)[1].split(' s)')[0])
                except ValueError:
                    pass
    return {'duration_s': duration_s, 'sample_rate_hz': sample_rate, 'samples': n,
            'cli_wall_seconds': round(wall, 2), 'diagnosis_seconds': inner,
            'target_seconds': 60.0, 'met': bool(proc.returncode == 0 and wall <= 60.0),
            'returncode': proc.returncode, 'progress_lines': len(progress_lines),
            'verdict': result['verdict'] if result else None,
            'fit_before': result['fit_before'] if result else None,
            'fit_after': result['fit_after'] if result else None,
            'stderr_tail': proc.stderr.splitlines()[-3:] if proc.returncode else []}


def independent_suite(seed: int = 0) -> dict:
    """The independent proof's whole suite (``python -m proof.user_path``), in a
    temporary folder: confusion, rates, the cases' outcomes, its Markdown and seconds."""
    from proof import user_path
    with tempfile.TemporaryDirectory(prefix='pfc-proof-') as tmp:
        result = user_path.run_suite(user_path.full_cases(seed), Path(tmp))
        markdown = (Path(tmp) / 'confusion.md').read_text()
    conf = result['confusion']
    cases = [{'name': c['case']['name'], 'effect': c['case']['effect'],
              'calibration': c['case']['calibration'], 'test': c['case']['test'],
              'time_base': c['case']['time_base'], 'first': c['first'], 'named': c['named'],
              'verdict': c['verdict'], 'fit_before': c['fit_before'],
              'fit_after': c['fit_after'], 'simulator_fit': c['identified'].get(
                  'simulator_fit'), 'residual': c.get('residual'),
              'seconds': c['seconds'], 'error': c['error']}
             for c in result['cases']]
    e, c = conf['effect_rate'], conf['clean_none_rate']
    x = conf['unexplained_rate']
    return {'rates': {'named_first': e, 'none_on_clean': c, 'unexplained_outside': x,
                      'named_first_percent': 100.0 * e[0] / max(e[1], 1),
                      'none_on_clean_percent': 100.0 * c[0] / max(c[1], 1),
                      'unexplained_outside_percent': 100.0 * x[0] / max(x[1], 1)},
            'confusion': conf['table'], 'cases': cases, 'markdown': markdown,
            'seconds': result['seconds']}


def run(full: bool = True, seed: int = 0, real_data: bool = True,
        independent: bool = True) -> dict:
    """The whole benchmark (see module docstring); ``full=False`` runs the reduced suite."""
    specs = suite_specs(seed) if full else reduced_specs(seed)
    out = {'suite': run_suite(specs), 'performance': performance()}
    if independent:
        out['independent'] = independent_suite(seed)
    if real_data:
        try:
            from real_data_diagnose import run_real  # noqa: E402
        except ImportError:
            sys.path.insert(0, HERE)
            from real_data_diagnose import run_real  # noqa: E402
        out['real_data'] = run_real()
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', default=os.path.join(HERE, 'bench_diagnose.json'))
    parser.add_argument('--reduced', action='store_true')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--no-real-data', action='store_true')
    parser.add_argument('--no-independent', action='store_true',
                        help='leave out the independent proof (proof/, ~10 minutes)')
    args = parser.parse_args(argv)
    result = run(full=not args.reduced, seed=args.seed, real_data=not args.no_real_data,
                 independent=not args.no_independent)
    from piezo_force_control.files import write_json
    write_json(args.out, result)
    s = result['suite']
    print(json.dumps(s['rates'], indent=1))
    print(s['markdown'])
    print(json.dumps(result['performance'], indent=1))
    if 'independent' in result:
        print(json.dumps(result['independent']['rates'], indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
