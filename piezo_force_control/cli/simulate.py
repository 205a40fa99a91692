"""``piezo-force simulate``: the simulated cantilever in-process, written to a bag.

The bag's ``cantilever/voltage`` is the voltage the plant got: a command outside the
amplifier's range (``amplifier.voltage_min``..``voltage_max`` of the params file, +-100 V
by default) is clipped, as the amplifier does, and a warning line says how many samples
were clipped and the range they spanned (also in the JSON summary).
"""
from __future__ import annotations

import argparse
import os
import sys

from .. import contract
from ..errors import InputError
from ..params import load_params_file, seed_range
from ..physics import PRESET_NAMES, CantileverPlant
from ..sim.recording import write_simulation_bag
from ..sim.signals import clip_to_amplifier, read_signal_csv
from ..files import check_outputs, write_json

HELP = ('simulate the cantilever into a bag: open loop for a voltage CSV (t,voltage in s,V), '
        'or closed loop for a force reference CSV (t,force in s,N) with a controller')


#: why simulate refuses a CSV time before 0
CSV_TIME_REASON = 'they become the bag\'s log times, which cannot be negative'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--model', required=True, metavar='MODEL.yaml',
                        help='simulator params file (its "cantilever" section)')
    parser.add_argument('--object', choices=PRESET_NAMES,
                        help='micro-object preset (default: the params file\'s)')
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument('--voltage', metavar='CSV',
                        help='open loop: voltage signal, columns t,voltage (s, V); held '
                             'between rows')
    source.add_argument('--reference', metavar='CSV',
                        help='closed loop: force set-point, columns t,force (s, N); needs '
                             '--controller')
    parser.add_argument('--controller', metavar='CONTROLLER.yaml',
                        help='controller params file (its "controller" section), designed '
                             'as the controller node does')
    parser.add_argument('--out', required=True, metavar='BAG', help='bag directory to write')
    parser.add_argument('--seed', type=int, help='noise seed (default: the params file\'s)')
    parser.add_argument('--json', metavar='FILE', help='write a summary as JSON')


def load_plant(model: str, object_preset: str | None, seed: int | None) -> CantileverPlant:
    params = load_params_file(model, 'cantilever')
    if object_preset is not None:
        params['object.preset'] = object_preset
    return CantileverPlant(params, seed=seed, where=model)


def check_output_free(path: str) -> None:
    if os.path.exists(path):
        raise InputError(f'{path}: already exists (choose another --out or remove it)')


def load_controller(path: str, sample_period: float):
    """The controller node's design from its params file, at the plant's rate (lockstep:
    one voltage per force sample)."""
    from ..control.designer import design_within_time_limit
    params = load_params_file(path, 'controller')
    design = design_within_time_limit(params, where=path, allow_unknown=True)
    rate = design.loop_rate
    if abs(rate * sample_period - 1.0) > 1e-9:
        raise InputError(f'{path}: loop_rate: {rate:g} Hz differs from the plant\'s '
                         f'sample_rate {1.0 / sample_period:g} Hz (one voltage per sample)')
    return design


def run(args: argparse.Namespace) -> int:
    check_outputs({'--model': args.model, '--voltage': args.voltage,
                   '--reference': args.reference, '--controller': args.controller},
                  {'--out': args.out, '--json': args.json}, directories=('--out',))
    if args.seed is not None and seed_range(args.seed):
        raise InputError(f'--seed: {seed_range(args.seed)}, got {args.seed}')
    plant = load_plant(args.model, args.object, args.seed)
    if args.reference and not args.controller:
        raise InputError('--reference: needs --controller CONTROLLER.yaml')
    if args.voltage and args.controller:
        raise InputError('--controller: only with --reference (closed loop)')
    check_output_free(args.out)
    extra = {}
    if args.voltage:
        signal = read_signal_csv(args.voltage, 'voltage', min_time=0.0,
                                 min_time_reason=CSV_TIME_REASON)
        t, command = signal.zoh(plant.sample_period)
        clipped = clip_to_amplifier(command, plant.params)
        result = plant.simulate(clipped.applied)
        source = f'--voltage {args.voltage}'
    else:
        from ..sim.closed_loop import run_closed_loop
        signal = read_signal_csv(args.reference, 'force', min_time=0.0,   # before the
                                 min_time_reason=CSV_TIME_REASON)         # seconds of design
        design = load_controller(args.controller, plant.sample_period)
        t, reference = signal.zoh(plant.sample_period)
        loop = run_closed_loop(plant, design.controller(), reference)
        result = loop.sim
        clipped = clip_to_amplifier(loop.voltage_command, plant.params)
        source = f'--controller {args.controller}: the voltage command'
        extra[contract.absolute(contract.FORCE_REFERENCE)] = reference
    result.t = t
    warning = clipped.warning(source)
    if warning:
        print(f'piezo-force simulate: warning: {warning}', file=sys.stderr, flush=True)
    write_simulation_bag(args.out, result, clipped.applied, extra_float64=extra)
    summary = {'samples': int(t.size), 'duration_s': float(t[-1] - t[0]),
               'mode': 'open_loop' if args.voltage else 'closed_loop',
               'sample_rate_hz': 1.0 / plant.sample_period, 'seed': plant.seed,
               'object': plant.params['object.preset'],
               'force_max_n': float(result.force.max()),
               'deflection_max_m': float(result.deflection.max()), 'bag': args.out,
               'voltage_clipped_samples': clipped.count,
               'amplifier_range_v': [clipped.low, clipped.high]}
    print(f'simulated {summary["mode"].replace("_", " ")} {summary["duration_s"]:.3f} s '
          f'({t.size} samples at '
          f'{summary["sample_rate_hz"]:.0f} Hz, object {summary["object"]}, seed {plant.seed}) '
          f'-> {args.out}', file=sys.stderr)
    if args.json:
        write_json(args.json, summary)
    return 0
