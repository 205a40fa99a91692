"""``piezo-force demo``: the simulated gripper through the paper's experiments.

Open loop (Section III, Fig. 6, 7, 10-12) on the simulated cantilever: each experiment is
written as a bag, plotted, and summarized beside the paper's numbers.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import time

from ..errors import InputError
from ..params import load_params_file
from ..physics import PAPER_ALPHA_E, PAPER_ALPHA_O, PAPER_SP
from ..report import plots
from ..sim import experiments
from ..sim.recording import write_simulation_bag
from ._common import write_json

HELP = "run the simulated gripper through the paper's experiments (bags, PNG plots, table)"
MARKER = '.piezo-force-demo'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--out', default='demo_out', metavar='DIR',
                        help='output folder (bags/, plots/, summary.json); a previous demo '
                             'folder is replaced')
    parser.add_argument('--model', default=None, metavar='MODEL.yaml',
                        help='simulator params file (default: the package\'s cantilever.yaml)')
    parser.add_argument('--json', metavar='FILE', help='also write the summary here')


def default_model() -> str:
    here = os.path.dirname(os.path.abspath(__file__))
    source = os.path.join(here, '..', '..', 'config', 'cantilever.yaml')
    if os.path.exists(source):
        return os.path.normpath(source)
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('piezo_force_control'), 'config',
                        'cantilever.yaml')


def prepare_output(out: str) -> None:
    if os.path.exists(out):
        if not os.path.isdir(out) or (os.listdir(out)
                                      and not os.path.exists(os.path.join(out, MARKER))):
            raise InputError(f'{out}: exists and is not a demo folder (choose another --out)')
        shutil.rmtree(out)
    os.makedirs(os.path.join(out, 'bags'))
    os.makedirs(os.path.join(out, 'plots'))
    with open(os.path.join(out, MARKER), 'w', encoding='utf-8') as stream:
        stream.write('written by piezo-force demo\n')


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def run_open_loop(params: dict, out: str) -> list[dict]:
    """The open-loop experiments; returns summary rows (quantity, simulated, paper)."""
    rows = []
    steps = [('slow sine 0.1 Hz, +-50 V (Fig. 10)', experiments.slow_sine),
             ('weight test 20.72 mN (Fig. 11)', experiments.weight_test),
             ('voltage step 20 V (Fig. 12)', experiments.step_response),
             ('creep, 30 V step on the rigid object, 60 s (Fig. 7)', experiments.creep)]
    for i, (title, fn) in enumerate(steps, start=1):
        start = time.monotonic()
        _say(f'[demo] {i}/{len(steps) + 1} {title} ...')
        exp = fn(params)
        extra = {'cantilever/tip_load': exp.tip_load} if exp.tip_load is not None else None
        write_simulation_bag(os.path.join(out, 'bags', exp.name), exp.result, exp.voltage,
                             extra_float64=extra)
        f = exp.figures
        png = os.path.join(out, 'plots', f'{exp.name}.png')
        if exp.name == 'slow_sine':
            plots.hysteresis_loop(exp, png, PAPER_ALPHA_O, PAPER_ALPHA_E)
            rows += [('alpha_o [nm/V]', f['alpha_o_m_per_v'] * 1e9, PAPER_ALPHA_O * 1e9),
                     ('alpha_e [nm/V]', f['alpha_e_m_per_v'] * 1e9, PAPER_ALPHA_E * 1e9)]
        elif exp.name == 'weight_test':
            plots.time_series(exp, png, 'Fig. 11: weight test (U = 0)')
            rows.append(('sp [um/mN]', f['sp_m_per_n'] * 1e3, PAPER_SP * 1e3))
        elif exp.name == 'step_response':
            plots.time_series(exp, png, 'Fig. 12: step response and alpha_o D(s) (dashed)',
                              model=f['model_deflection_m'], model_label='D(s), paper a, b')
            rows.append(('step: rms deviation from D(s) [%]', 100 * f['rms_error_vs_D'],
                         None))
        else:
            plots.time_series(exp, png, 'Fig. 7: creep of the force after a voltage step',
                              quantity='force')
            rows.append(('creep over 60 s [% of step]', 100 * f['creep_fraction'], None))
        _say(f'[demo]     done in {time.monotonic() - start:.1f} s -> {png}')
    _say(f'[demo] {len(steps) + 1}/{len(steps) + 1} harmonic analysis, flexible and rigid '
         f'(Fig. 6) ...')
    data = experiments.harmonic(params)
    plots.harmonic(data, os.path.join(out, 'plots', 'harmonic.png'))
    for preset in ('flexible', 'rigid'):
        mag = data[preset]
        rows.append((f'{preset}: gain at 1 Hz, +-5 V around 30 V [mN/V]', mag[0] * 1e3,
                     None))
    return rows


def print_table(rows) -> None:
    width = max(len(r[0]) for r in rows)
    print(f'{"quantity":<{width}}  {"simulated":>12}  {"paper":>10}')
    for name, value, paper in rows:
        ptxt = f'{paper:10.4g}' if paper is not None else f'{"-":>10}'
        print(f'{name:<{width}}  {value:12.4g}  {ptxt}')


def run(args: argparse.Namespace) -> int:
    model = args.model or default_model()
    params = load_params_file(model, 'cantilever')
    from ..physics import CantileverPlant
    CantileverPlant(params, where=model)           # validate before writing anything
    prepare_output(args.out)
    started = time.monotonic()
    rows = run_open_loop(params, args.out)
    print_table(rows)
    summary = {'model': model, 'rows': [{'quantity': n, 'simulated': v, 'paper': p}
                                        for n, v, p in rows],
               'elapsed_s': time.monotonic() - started}
    write_json(os.path.join(args.out, 'summary.json'), summary)
    if args.json:
        write_json(args.json, summary)
    _say(f'[demo] finished in {summary["elapsed_s"]:.1f} s; bags and plots in {args.out}/')
    return 0
