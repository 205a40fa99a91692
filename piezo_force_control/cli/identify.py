"""``piezo-force identify``: the cantilever's parameters from a recording, as one params file.

Reads a rosbag2 directory or a bare .mcap (also from ``ros2 bag record``: extra topics,
wall-clock log times, jitter, zstd), finds the experiments (slow sine, step, weight test;
or takes them from ``--sine/--step/--weight``), runs the estimators of Section III and
writes one params file with a ``cantilever:`` section (the simulator, identified blocks
replaced) and a ``controller:`` section (``model.alpha_o``, ``model.alpha_e``,
``model.sp``, ``model.a``, ``model.b`` where identified).
"""
from __future__ import annotations

import argparse
import datetime
import sys

from .. import contract
from ..errors import InputError
from ..recording import SIGNAL_TOPICS, load_recording
from ..ident.identify import PARAMETERS, identify_recording
from ..ident.result import DEFAULT_MAX_RELATIVE_UNCERTAINTY
from ..params import dump_params_file
from ..files import check_outputs, write_json
from ._common import finite_float, time_window

#: the signals identify reads
IDENTIFY_SIGNALS = ('voltage', 'deflection', 'force', 'tip_load')

HELP = 'identify alpha_o, alpha_e, sp, a, b (and the simulator blocks) from a bag'

EPILOG = f"""\
topics: {contract.VOLTAGE} (Float64, V), {contract.DEFLECTION} (Float64, m), optional
{contract.FORCE} (WrenchStamped force.x, N) and {contract.TIP_LOAD} (Float64, N: the load
hung at the tip in the weight test; without it give --weight-force N). Relative names
match a namespaced bag by suffix.

segments (found by themselves unless given, T0:T1 in s from the recording start):
  step   the voltage jumps by > 5 % of its range within 3 samples and holds >= 20 samples
  sine   >= 2 complete monotonic branches of similar span and duration (reversals by
         > 10 % of the range); the run-in quarter period is left out
  weight the voltage held constant while the tip load changes (or, with --weight-force,
         the deflection shows a sharp two-level step)
  excitation (broadband, e.g. a multisine): D(s) from its frequency response when there
         is no step

A parameter the recording cannot give is null with the reason (JSON) and keeps its
default in the params file; nothing is made up. Uncertainties are 1 sigma.
exit status: 0 done, 2 bad input (unreadable or damaged bag, missing topic, bad flag).
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument('bag', metavar='BAG', help='rosbag2 directory or .mcap file')
    parser.add_argument('--out', required=True, metavar='PARAMS.yaml',
                        help='params file to write (cantilever: and controller: sections)')
    parser.add_argument('--json', metavar='FILE', help='write the estimates as JSON')
    for kind in ('sine', 'step', 'weight'):
        parser.add_argument(f'--{kind}', metavar='T0:T1', type=time_window,
                            help=f'time window of the {kind} experiment (s from the start)')
    parser.add_argument('--weight-force', type=finite_float, metavar='N',
                        help='tip load of the weight test (N) when there is no tip_load topic')
    parser.add_argument('--namespace', metavar='NS', help='topic namespace, e.g. /gripper1')
    for signal in IDENTIFY_SIGNALS:
        topic = SIGNAL_TOPICS[signal].name
        parser.add_argument(f'--{signal.replace("_", "-")}-topic', metavar='TOPIC',
                            default=topic, help=f'{signal} topic (default {topic})')
    parser.add_argument('--allow-damaged', action='store_true',
                        help='use the readable part of a truncated/corrupt bag')
    parser.add_argument('--no-simulator-fit', action='store_true',
                        help='skip fitting the simulator\'s Bouc-Wen and creep blocks')
    parser.add_argument('--max-relative-uncertainty', type=finite_float,
                        default=DEFAULT_MAX_RELATIVE_UNCERTAINTY, metavar='R',
                        help='report a parameter as not identifiable above this relative '
                             '1-sigma uncertainty (default %(default)s)')


def _header(result, bag: str) -> str:
    ok = [n for n, e in result.estimates.items() if e.ok]
    missing = [f'{n} ({e.reason})' for n, e in result.estimates.items() if not e.ok]
    lines = [f'identified by piezo-force identify from {bag}',
             f'on {datetime.datetime.now().isoformat(timespec="seconds")}',
             f'controller model identified: {", ".join(ok) or "nothing"}']
    for m in missing:
        lines.append(f'not identified, controller default kept: {m}')
    names = result.identified_cantilever_names()
    lines.append('cantilever identified: ' + (', '.join(names) or 'nothing')
                 + '; every other cantilever parameter is the default')
    lines += result.cantilever_notes()
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    check_outputs({'BAG': args.bag}, {'--out': args.out, '--json': args.json})
    if args.weight_force is not None and not args.weight_force > 0:
        raise InputError(f'--weight-force: must be > 0 N, got {args.weight_force}')
    if not args.max_relative_uncertainty > 0:
        raise InputError('--max-relative-uncertainty: must be > 0')
    windows = {kind: getattr(args, kind) for kind in ('sine', 'step', 'weight')
               if getattr(args, kind)}
    topics = {signal: getattr(args, f'{signal}_topic') for signal in IDENTIFY_SIGNALS}
    rec = load_recording(args.bag, topics, args.namespace, args.allow_damaged,
                         required=('voltage', 'deflection'), signals=IDENTIFY_SIGNALS,
                         namespace_label='--namespace')
    result = identify_recording(rec, windows, args.weight_force,
                                fit_simulator_blocks=not args.no_simulator_fit,
                                max_relative_uncertainty=args.max_relative_uncertainty)
    dump_params_file(args.out, result.params_sections(), header=_header(result, args.bag))
    payload = result.as_json()
    payload['params_file'] = args.out
    if args.json:
        write_json(args.json, payload)
    for line in result.summary_lines():
        print(line, file=sys.stderr)
    found = ', '.join(f'{s["kind"]} {s["start_s"]:.4g}-{s["stop_s"]:.4g} s'
                      for s in payload['segments']) or 'none'
    print(f'segments: {found}', file=sys.stderr)
    n_ok = sum(1 for n in PARAMETERS if result.estimates[n].ok)
    print(f'{n_ok} of {len(PARAMETERS)} controller parameters identified -> {args.out}',
          file=sys.stderr)
    return 0
