"""``piezo-force diagnose``: why does the simulation not match the recording?

Replays the bag's voltage through the model, locates where the outputs differ, names the
physical effect the model left out, fits the model with it and shows the held-out fit
improve; optionally writes the augmented params file, a report directory and the JSON.
"""
from __future__ import annotations

import argparse
import os
import sys

from .. import contract
from ..errors import InputError
from ..params import load_params_file
from ..files import check_outputs, write_json
from ._common import Progress, finite_float

HELP = ('locate where a recording and the model differ, name the missing physics, fit it '
        'and show the held-out fit improve')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', metavar='BAG',
                        help=f'recording: bag directory or .mcap with {contract.VOLTAGE} and '
                             f'{contract.FORCE} and/or {contract.DEFLECTION}')
    parser.add_argument('--model', required=True, metavar='MODEL.yaml',
                        help='simulator params file (its "cantilever" section)')
    parser.add_argument('--out', metavar='AUGMENTED.yaml',
                        help='write the model with the found blocks switched on and fitted')
    parser.add_argument('--report', metavar='DIR',
                        help='write plots (PNG) and a Markdown summary into DIR (new)')
    parser.add_argument('--json', metavar='FILE',
                        help='write fit_before, fit_after, mismatch_windows, findings, '
                             'verdict as JSON')
    parser.add_argument('--effects', metavar='LIST',
                        help='comma-separated candidate effects to consider (default: all '
                             'of hysteresis, creep, object_dynamics, second_mode, delay, '
                             'amplifier, thermal_drift, sensor_dynamics, '
                             'contact_nonlinearity)')
    parser.add_argument('--max-effects', type=int, default=3, metavar='N',
                        help='add at most N blocks (default 3)')
    parser.add_argument('--min-gain', type=finite_float, default=None, metavar='FRACTION',
                        help='share of the held-out residual energy a block must remove to '
                             'be added (default 0.05)')
    parser.add_argument('--workers', type=int, default=None, metavar='N',
                        help='processes for the candidate fits (default: up to 2)')
    parser.add_argument('--namespace', metavar='NS',
                        help='read the topics under this namespace (e.g. /gripper1)')
    parser.add_argument('--allow-damaged', action='store_true',
                        help='use the readable part of a truncated/corrupt bag (else it is '
                             'refused, naming the damage and what is readable)')
    parser.add_argument('--preroll', type=finite_float, default=None, metavar='S',
                        help='hold the first voltage S seconds before the recording '
                             '(default: 0 if it starts near 0 V, else 2)')
    parser.add_argument('--blocks', type=int, default=16, metavar='N',
                        help='interleaved estimation/held-out blocks (default 16: even ones '
                             'fit, odd ones held out). A single chirp gives the two parts '
                             'different bands: sweep up and down, or use more blocks')
    parser.add_argument('--skip', type=finite_float, default=None, metavar='S',
                        help='simulate but do not score the first S seconds (a burn-in for '
                             'an unknown initial state, e.g. hysteresis memory; default: '
                             'found from the recording, when it starts at rest and then '
                             'jumps into an excitation that is not a held step)')
    parser.add_argument('--quiet', action='store_true', help='no progress lines')


#: the signals diagnose reads (the tip load is not replayed)
DIAGNOSE_SIGNALS = ('voltage', 'force', 'deflection', 'finger_position')


def run(args: argparse.Namespace) -> int:
    from ..diagnose import MIN_GAIN, VOCABULARY, diagnose
    from ..recording import load_recording
    from ..diagnose.report import augmented_params_file, write_report

    check_outputs({'BAG': args.bag, '--model': args.model},
                  {'--out': args.out, '--json': args.json, '--report': args.report},
                  directories=('--report',))
    model = load_params_file(args.model, 'cantilever')
    candidates = None
    if args.effects:
        candidates = [e.strip() for e in args.effects.split(',') if e.strip()]
        for e in candidates:
            if e not in VOCABULARY or e == 'none':
                raise InputError(f'--effects: unknown effect {e!r} (known: '
                                 f'{", ".join(v for v in VOCABULARY if v != "none")})')
    if args.max_effects < 0:
        raise InputError(f'--max-effects: must be >= 0, got {args.max_effects}')
    min_gain = MIN_GAIN if args.min_gain is None else args.min_gain
    if not 0.0 < min_gain < 1.0:
        raise InputError(f'--min-gain: must be within (0, 1), got {min_gain}')
    if args.blocks < 2:
        raise InputError(f'--blocks: must be >= 2, got {args.blocks}')
    if args.workers is not None and args.workers < 1:
        raise InputError(f'--workers: must be >= 1, got {args.workers}')
    if args.report:
        report = os.path.abspath(args.report)
        if os.path.exists(report) and (not os.path.isdir(report) or os.listdir(report)):
            raise InputError(f'{args.report}: already exists (choose another --report or '
                             f'remove it)')
    if args.out and os.path.abspath(args.out) == os.path.abspath(args.model):
        raise InputError(f'{args.out}: --out must not overwrite the model file')
    recording = load_recording(args.bag, namespace=args.namespace, signals=DIAGNOSE_SIGNALS,
                               allow_damaged=args.allow_damaged, namespace_label='--namespace')
    progress = None if args.quiet else Progress('diagnose')
    result = diagnose(recording, model, candidates=candidates, max_effects=args.max_effects,
                      min_gain=min_gain, workers=args.workers, preroll_s=args.preroll,
                      skip_s=args.skip, blocks=args.blocks,
                      progress=progress, where=args.model)
    if args.out:
        augmented_params_file(result, args.model, args.out, source=args.bag)
    if args.report:
        write_report(result, args.report, model_path=args.model,
                     augmented_path=args.out or '')
    if args.json:
        write_json(args.json, result.to_json())
    fits = ', '.join(f'{k} {result.fit_before[k]:.2f} % -> {result.fit_after[k]:.2f} %'
                     for k in result.signals)
    print(f'verdict: {", ".join(result.verdict)} (held-out fit {fits}; '
          f'{result.seconds:.1f} s): {result.sentence}')
    if result.refinements:
        print(f'refinements (re-fits of blocks the model has, kept in the augmented model): '
              f'{", ".join(f"{f.effect} {f.fit_gain:+.2f} points" for f in result.refinements)}')
    for f in result.findings[:4]:
        print(f'  {f.effect:22s} confidence {f.confidence:.2f}  fit {f.fit_gain:+.2f} points'
              f'  {f.evidence[:160]}')
    written = [p for p in (args.out, args.report, args.json) if p]
    if written:
        print(f'wrote {", ".join(written)}', file=sys.stderr)
    return 0
