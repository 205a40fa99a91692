"""``piezo-force demo``: the simulated gripper through the paper's experiments.

1. Open loop (Section III, Fig. 6, 7, 10-12) on the simulated cantilever, in-process: each
   experiment is written as a bag, plotted, and summarized beside the paper's numbers.
2. Closed loop on the gripper graph (Section V, Fig. 15, 16): the ``cantilever``,
   ``finger``, ``controller`` and ``recorder`` nodes as separate processes, in lockstep
   sim time (``piezo-force bringup``), through the grasp script of
   ``config/gripper.yaml``: approach a very flexible object, detect the contact, squeeze
   it at 8 mN with the H-infinity loop (Fig. 15), a multisine around the set-point
   (Fig. 16), release, open; then the same on a very rigid object. Each run's bag is read
   back for the figures and checked against the in-process gripper (same seed: the
   graph reproduces it sample for sample).

The output folder (``--out``) is new, empty, or one a previous demo wrote: the demo
writes only its own names (:func:`own_names`: ``bags/NAME``, ``plots/NAME.png``,
``logs/grasp_OBJECT``, ``summary.json`` and the marker file listing them), replaces the
ones a previous demo listed, and leaves every other file alone. A non-empty folder without
the marker, or a file of someone else at one of the demo's names, is refused before
anything is written.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time

from .. import contract
from ..errors import InputError
from ..params import load_params_file
from ..physics import PAPER_ALPHA_E, PAPER_ALPHA_O, PAPER_SP
from ..report import plots
from ..ident import experiments
from ..sim.recording import write_simulation_bag
from ..files import check_outputs, write_json

HELP = "run the simulated gripper through the paper's experiments (bags, PNG plots, table)"
#: the objects grasped on the gripper graph (the paper's two and a soft one)
GRAPH_PRESETS = ('soft', 'flexible', 'rigid')
#: N/m, the in-process stiffness sweep (fixed design vs matched to the object)
SWEEP_STIFFNESS = (200.0, 300.0, 1000.0, 4000.0, 2.0e4, 5.0e4, 1.0e5)
#: the open-loop experiments, in their order (each a bag and a plot of that name)
OPEN_LOOP = ('slow_sine', 'weight_test', 'step_response', 'creep')
#: the marker file of a demo folder: JSON, the names the demo wrote there
MARKER = '.piezo-force-demo'


def own_names(parts: str) -> list[str]:
    """The names (relative to ``--out``, ``/``-separated) the demo writes for ``parts``
    (``all``, ``open-loop`` or ``graph``): files and whole bag or log directories."""
    names = ['summary.json']
    if parts in ('all', 'open-loop'):
        names += [f'bags/{n}' for n in OPEN_LOOP]
        names += [f'plots/{n}.png' for n in OPEN_LOOP + ('harmonic',)]
    if parts in ('all', 'graph'):
        names += [f'{folder}/grasp_{p}' for folder in ('bags', 'logs') for p in GRAPH_PRESETS]
        names += ['plots/grasp_fig15.png', 'plots/grasp_fig16.png',
                  'plots/stiffness_sweep.png']
    return names


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--out', default='demo_out', metavar='DIR',
                        help='output folder (bags/, plots/, logs/, summary.json): new, '
                             'empty, or a previous demo\'s, whose own files are replaced '
                             '(any other file is left alone)')
    parser.add_argument('--model', default=None, metavar='MODEL.yaml',
                        help='simulator params file (default: the package\'s cantilever.yaml)')
    parser.add_argument('--json', metavar='FILE', help='also write the summary here')
    parser.add_argument('--parts', choices=('all', 'open-loop', 'graph'), default='all',
                        help='open-loop: the in-process experiments only; graph: the '
                             'gripper graph only (default: all)')


def default_model() -> str:
    here = os.path.dirname(os.path.abspath(__file__))
    source = os.path.join(here, '..', '..', 'config', 'cantilever.yaml')
    if os.path.exists(source):
        return os.path.normpath(source)
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('piezo_force_control'), 'config',
                        'cantilever.yaml')


def _previous_names(out: str) -> list[str]:
    """The names a previous demo wrote in ``out`` (its marker's list; of a marker without
    one, every name a demo writes), only ever names a demo writes."""
    known = own_names('all')
    try:
        with open(os.path.join(out, MARKER), encoding='utf-8') as stream:
            listed = json.load(stream).get('names')
    except (OSError, ValueError, AttributeError):
        listed = None
    if not isinstance(listed, list):
        return known
    return [n for n in known if n in listed]


def _remove(path: str) -> None:
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path)
    elif os.path.lexists(path):
        os.unlink(path)


def prepare_output(out: str, parts: str = 'all') -> None:
    """Make ``out`` ready for the demo's names (:func:`own_names`), deleting nothing the
    demo did not write.

    Raises
    ------
    InputError
        ``out`` is not a directory, is a non-empty folder without the demo's marker, or
        holds something at one of the names to write that the previous demo did not list
        (all checked before anything is removed or written).
    """
    planned = own_names(parts)
    previous: list[str] = []
    if os.path.lexists(out):
        if not os.path.isdir(out):
            raise InputError(f'--out {out}: exists and is not a folder')
        if os.listdir(out):
            if not os.path.isfile(os.path.join(out, MARKER)):
                raise InputError(f'--out {out}: not empty and not a demo folder (no '
                                 f'{MARKER}; choose a new or empty --out)')
            previous = _previous_names(out)
    for name in planned:
        if name not in previous and os.path.lexists(os.path.join(out, name)):
            raise InputError(f'--out {out}: {name} was not written by piezo-force demo '
                             f'(move it or choose another --out)')
    for name in previous:
        _remove(os.path.join(out, name))
    for folder in ('bags', 'plots'):
        os.makedirs(os.path.join(out, folder), exist_ok=True)
    write_json(os.path.join(out, MARKER), {'written_by': 'piezo-force demo',
                                           'names': planned})


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def run_open_loop(params: dict, out: str, total: int | None = None) -> list[dict]:
    """The open-loop experiments; returns summary rows (quantity, simulated, paper)."""
    rows = []
    steps = [('slow sine 0.1 Hz, +-50 V (Fig. 10)', experiments.slow_sine),
             ('weight test 20.72 mN (Fig. 11)', experiments.weight_test),
             ('voltage step 20 V (Fig. 12)', experiments.step_response),
             ('creep, 30 V step on the rigid object, 60 s (Fig. 7)', experiments.creep)]
    for i, (title, fn) in enumerate(steps, start=1):
        start = time.monotonic()
        _say(f'[demo] {i}/{total or len(steps) + 1} {title} ...')
        exp = fn(params)
        extra = ({contract.TIP_LOAD.name: exp.tip_load} if exp.tip_load is not None
                 else None)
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
    _say(f'[demo] {len(steps) + 1}/{total or len(steps) + 1} harmonic analysis, flexible '
         f'and rigid '
         f'(Fig. 6) ...')
    data = experiments.harmonic(params)
    plots.harmonic(data, os.path.join(out, 'plots', 'harmonic.png'))
    for preset in ('flexible', 'rigid'):
        mag = data[preset]
        rows.append((f'{preset}: gain at 1 Hz, +-5 V around 30 V [mN/V]', mag[0] * 1e3,
                     None))
    return rows


class _GraphFailed(Exception):
    pass


def _bag_arrays(path: str) -> dict:
    """The grasp run's samples from its bag, in sample order (force by its stamp)."""
    import numpy as np

    from ..bag import read_bag
    rec = read_bag(path, strict=True)
    force = rec[contract.FORCE.name]
    order = np.argsort(force.stamp_ns, kind='stable')
    out = {'t': force.stamp_ns[order] * 1e-9, 'force': force.values[order]}
    for key, topic in (('finger', contract.FINGER_POSITION),
                       ('finger_reference', contract.FINGER_REFERENCE),
                       ('force_reference', contract.FORCE_REFERENCE),
                       ('voltage', contract.VOLTAGE)):
        out[key] = rec[topic.name].values
    n = min(v.size for v in out.values())
    out = {k: v[:n] for k, v in out.items()}
    out['counts'] = dict(rec.counts)
    return out


def _relative_difference(a, b) -> float:
    """max |a - b| / max |b| over the common samples."""
    import numpy as np
    n = min(len(a), len(b))
    a, b = np.asarray(a[:n], float), np.asarray(b[:n], float)
    scale = float(np.max(np.abs(b))) if n else 0.0
    diff = float(np.max(np.abs(a - b))) if n else 0.0
    return diff / scale if scale > 0 else diff


def run_graph_part(out: str, first: int, total: int) -> tuple[list, dict]:
    """The grasp script on the gripper graph, flexible then rigid object."""
    import numpy as np

    from ..bringup.graph import run_graph
    from ..bringup.setup import GripperSetup, run_in_process
    from ..control.grasp import grasp_figures, multisine_magnitude
    rows, summary = [], {'objects': {}}
    fig15, fig16 = {}, {}
    frequencies = None
    for i, preset in enumerate(GRAPH_PRESETS):
        start = time.monotonic()
        _say(f'[demo] {first + i}/{total} gripper graph, {preset} object: grasp at 8 mN '
             f'(Fig. 15) + multisine (Fig. 16), 4 processes in lockstep ...')
        bag = os.path.join(out, 'bags', f'grasp_{preset}')
        setup = GripperSetup.default(object_preset=preset, bag=bag)
        graph = run_graph(setup, log_dir=os.path.join(out, 'logs', f'grasp_{preset}'),
                          own_process_profile=True, fork_nodes=True,
                          progress=lambda m: _say(f'[demo]     {m}'))
        if not graph.ok:
            raise _GraphFailed(f'{preset} grasp: {graph.error} (logs in {graph.log_dir})')
        data = _bag_arrays(bag)
        n = data['t'].size
        ref, seq = run_in_process(setup, steps=n)
        repro = max(_relative_difference(data['force'], ref.force),
                    _relative_difference(data['finger'], ref.finger_position),
                    _relative_difference(data['voltage'], ref.voltage_command))
        events = {p: k for k, p in seq.events}
        k0 = seq.step_sample
        if seq.phase == 'aborted' or k0 is None:
            raise _GraphFailed(f'{preset} grasp aborted: {seq.reason}')
        k1 = events.get('analysis', events.get('release', n))
        fig = grasp_figures(data['t'], data['force'], k0, k1, seq.setpoint)
        fig['peak_force_grasp_n'] = float(np.max(data['force']))
        if 'analysis' in events:
            a0 = events['analysis'] + seq.n_run_in
            w = slice(a0, a0 + seq.n_analysis)
            frequencies = seq.frequencies
            mag = multisine_magnitude(data['t'][w], data['force'][w],
                                      data['force_reference'][w], frequencies)
            fig16[f'{preset} object'] = mag
            fig['magnitude'] = dict(zip(map(float, frequencies), map(float, mag)))
        fig15[preset] = (data, k0, seq.contact_sample)
        summary['objects'][preset] = {
            'figures': fig, 'reproduction_max_relative_difference': repro,
            'samples': n, 'phase': seq.phase, 'graph': graph.as_dict(),
            'events_s': {p: k * seq.T for k, p in seq.events},
            'bag_counts': data['counts']}
        rows += [(f'{preset}: response time (5 %) [ms]', fig['response_time_s'] * 1e3, 10.0),
                 (f'{preset}: overshoot [%]', fig['overshoot'] * 100, 0.0),
                 (f'{preset}: static error [%]', fig['static_error'] * 100, None),
                 (f'{preset}: peak force of the step [mN]', fig['peak_force_n'] * 1e3, None),
                 (f'{preset}: graph vs in-process, max rel. diff', repro, None),
                 (f'{preset}: graph lockstep rate [steps/s]', graph.steps_per_s, None)]
        _say(f'[demo]     {preset}: {graph.steps} steps in {graph.wall_s:.1f} s '
             f'({graph.steps_per_s:.0f} steps/s), response '
             f'{fig["response_time_s"] * 1e3:.1f} ms, overshoot {fig["overshoot"] * 100:.3f} '
             f'%, reproduction {repro:.1e}; {time.monotonic() - start:.1f} s -> {bag}')
    _plot_grasps(fig15, os.path.join(out, 'plots', 'grasp_fig15.png'))
    if fig16:
        plots.closed_loop_magnitude(frequencies, fig16,
                                    os.path.join(out, 'plots', 'grasp_fig16.png'),
                                    title='Fig. 16: |Fm/Fmc| on the gripper graph '
                                          '(multisine around 8 mN)')
    return rows, summary


def sweep_object(stiffness: float) -> tuple[float, float, float]:
    """(ke, ce, me) of the sweep: damping and mass log-interpolated from the soft preset
    (300 N/m, 0.07 N s/m, 1e-9 kg) to the rigid one (1e5 N/m, 1 N s/m, 1e-7 kg)."""
    import math
    x = math.log(stiffness / 300.0) / math.log(1e5 / 300.0)
    return stiffness, 0.07 * (1.0 / 0.07) ** x, 1e-9 * 100.0 ** x


def run_stiffness_sweep(out: str, step: int, total: int) -> tuple[list, dict]:
    """8 mN grasps in-process over :data:`SWEEP_STIFFNESS`, the fixed design and the one
    matched to the object at the squeeze; a PNG and rows for the table."""
    from ..bringup.setup import grasp_on_object
    from ..control.object_matching import ObjectMatchedBank
    from .. import params as params_module
    _say(f'[demo] {step}/{total} stiffness sweep in-process: {len(SWEEP_STIFFNESS)} objects '
         f'from {SWEEP_STIFFNESS[0]:g} to {SWEEP_STIFFNESS[-1]:g} N/m, fixed and matched '
         f'design ...')
    from ..bringup.setup import config_path
    bank = ObjectMatchedBank(params_module.load_params_file(config_path('controller.yaml'),
                                                            'controller'))
    sweep = {'stiffness_n_per_m': list(SWEEP_STIFFNESS), 'fixed': [], 'matched': []}
    for ke in SWEEP_STIFFNESS:
        obj = sweep_object(ke)
        for kind, b in (('fixed', None), ('matched', bank)):
            run = grasp_on_object(*obj, bank=b)
            fig = run['figures']
            entry = {'response_time_s': fig.get('response_time_s'),
                     'overshoot': fig.get('overshoot'), 'static_error': fig.get('static_error'),
                     'setpoint_n': fig.get('setpoint_n'), 'phase': run['phase'],
                     'decision': run['decision']}
            sweep[kind].append(entry)
        m, f = sweep['matched'][-1], sweep['fixed'][-1]
        _say(f'[demo]     {ke:8.0f} N/m: fixed {f["response_time_s"] * 1e3:5.1f} ms, matched '
             f'{m["response_time_s"] * 1e3:5.1f} ms'
             + (f' ({m["decision"]["reason"]})' if m['decision'] and m['decision']['reason']
                else ''))
    _plot_sweep(sweep, os.path.join(out, 'plots', 'stiffness_sweep.png'))
    rows = []
    # the objects on which 8 mN is feasible (the matcher's decision says; the others hold
    # a lowered set-point and are no measure of "the same performances")
    feasible = [not (m['decision'] and not m['decision']['feasible'])
                for m in sweep['matched']]
    span = [k for k, ok in zip(SWEEP_STIFFNESS, feasible) if ok]
    for kind in ('fixed', 'matched'):
        times = [e['response_time_s'] for e, ok in zip(sweep[kind], feasible)
                 if ok and e['response_time_s']]
        rows.append((f'sweep {span[0]:g}-{span[-1]:g} N/m, {kind}: slowest response [ms]',
                     max(times) * 1e3, 10.0))
        rows.append((f'sweep {span[0]:g}-{span[-1]:g} N/m, {kind}: slowest / fastest',
                     max(times) / min(times), 1.0))
    return rows, sweep


def _plot_sweep(sweep: dict, path: str) -> str:
    """Response time, overshoot and static error against the object's stiffness."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    ke = sweep['stiffness_n_per_m']
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for kind, style in (('fixed', 'o--'), ('matched', 's-')):
        rows = sweep[kind]
        for ax, key, scale in zip(axes, ('response_time_s', 'overshoot', 'static_error'),
                                  (1e3, 100, 100)):
            ax.semilogx(ke, [(r[key] or float('nan')) * scale for r in rows], style,
                        label=f'{kind} design')
    for ax, title, spec in zip(axes, ('5 % response time [ms]', 'overshoot [%]',
                                      'static error [%]'), (10.0, 0.5, 0.1)):
        ax.axhline(spec, color='k', lw=0.8, ls=':')
        ax.set_title(title)
        ax.set_xlabel('object stiffness ke [N/m]')
        ax.grid(alpha=0.3, which='both')
        ax.legend(fontsize=8)
    fig.suptitle('8 mN grasps in-process: the paper\'s fixed design vs the design matched '
                 'to the object at the squeeze (dotted: the specs)')
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_grasps(runs: dict, path: str) -> str:
    """Fig. 15 on the gripper: the force step and the finger, both objects."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, len(runs), figsize=(5.5 * len(runs), 6.5), sharex='col',
                             squeeze=False)
    for col, (preset, (data, k0, kc)) in enumerate(runs.items()):
        t = data['t']
        t0 = t[k0]
        w = (t >= t[kc] - 0.02) & (t <= t0 + 0.08)
        ax = axes[0, col]
        ax.plot((t[w] - t0) * 1e3, data['force'][w] * 1e3, lw=1, label='force Fm (measured)')
        ax.plot((t[w] - t0) * 1e3, data['force_reference'][w] * 1e3, 'k:', lw=1,
                label='set-point')
        ax.set_ylabel('force [mN]')
        ax.set_title(f'Fig. 15, {preset} object: 8 mN step after contact')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc='lower right')
        ax = axes[1, col]
        ax.plot((t[w] - t0) * 1e3, data['finger'][w] * 1e6, lw=1, label='finger position')
        ax.plot((t[w] - t0) * 1e3, data['finger_reference'][w] * 1e6, 'k:', lw=1,
                label='finger reference')
        ax.set_xlabel('time from the force step [ms]')
        ax.set_ylabel('finger [um]')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc='lower right')
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def print_table(rows) -> None:
    width = max(len(r[0]) for r in rows)
    print(f'{"quantity":<{width}}  {"simulated":>12}  {"paper":>10}')
    for name, value, paper in rows:
        ptxt = f'{paper:10.4g}' if paper is not None else f'{"-":>10}'
        print(f'{name:<{width}}  {value:12.4g}  {ptxt}')


def run(args: argparse.Namespace) -> int:
    model = args.model or default_model()
    check_outputs({'--model': model}, {'--out': args.out, '--json': args.json},
                  directories=('--out',))
    params = load_params_file(model, 'cantilever')
    from ..physics import CantileverPlant
    CantileverPlant(params, where=model)           # validate before writing anything
    prepare_output(args.out, args.parts)
    started = time.monotonic()
    rows = []
    extra = {}
    if args.parts in ('all', 'open-loop'):
        rows += run_open_loop(params, args.out, 5 + len(GRAPH_PRESETS) + 1
                              if args.parts == 'all' else None)
    code = 0
    if args.parts in ('all', 'graph'):
        graphs = len(GRAPH_PRESETS)
        total, first = (5 + graphs + 1, 6) if args.parts == "all" else (graphs + 1, 1)
        try:
            graph_rows, extra = run_graph_part(args.out, first, total)
            rows += graph_rows
        except _GraphFailed as exc:
            print(f'piezo-force demo: error: {exc}', file=sys.stderr, flush=True)
            code = 1
        sweep_rows, extra['stiffness_sweep'] = run_stiffness_sweep(args.out, total, total)
        rows += sweep_rows
    if rows:
        print_table(rows)
    summary = {'model': model, 'rows': [{'quantity': n, 'simulated': v, 'paper': p}
                                        for n, v, p in rows],
               'gripper': extra, 'elapsed_s': time.monotonic() - started}
    write_json(os.path.join(args.out, 'summary.json'), summary)
    if args.json:
        write_json(args.json, summary)
    _say(f'[demo] finished in {summary["elapsed_s"]:.1f} s; bags and plots in {args.out}/')
    return code
