"""``piezo-force simulate``: the simulated cantilever in-process, written to a bag."""
from __future__ import annotations

import argparse
import os
import sys

from ..errors import InputError
from ..params import load_params_file
from ..physics import CantileverPlant
from ..sim.recording import write_simulation_bag
from ..sim.signals import read_signal_csv
from ._common import write_json

HELP = 'simulate the cantilever open loop for a voltage CSV (t,voltage in s,V) into a bag'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--model', required=True, metavar='MODEL.yaml',
                        help='simulator params file (its "cantilever" section)')
    parser.add_argument('--object', metavar='NAME',
                        help='micro-object preset: none, flexible, rigid, custom')
    parser.add_argument('--voltage', metavar='CSV', required=True,
                        help='voltage signal, columns t,voltage (s, V); held between rows')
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


def run(args: argparse.Namespace) -> int:
    plant = load_plant(args.model, args.object, args.seed)
    check_output_free(args.out)
    signal = read_signal_csv(args.voltage, 'voltage')
    t, voltage = signal.zoh(plant.sample_period)
    result = plant.simulate(voltage)
    result.t = t
    write_simulation_bag(args.out, result, voltage)
    summary = {'samples': int(t.size), 'duration_s': float(t[-1] - t[0]),
               'sample_rate_hz': 1.0 / plant.sample_period, 'seed': plant.seed,
               'object': plant.params['object.preset'],
               'force_max_n': float(result.force.max()),
               'deflection_max_m': float(result.deflection.max()), 'bag': args.out}
    print(f'simulated {summary["duration_s"]:.3f} s ({t.size} samples at '
          f'{summary["sample_rate_hz"]:.0f} Hz, object {summary["object"]}, seed {plant.seed}) '
          f'-> {args.out}', file=sys.stderr)
    if args.json:
        write_json(args.json, summary)
    return 0
