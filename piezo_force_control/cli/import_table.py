"""``piezo-force import``: a DAQ table (CSV, whitespace columns, .npy) -> a bag.

The bag has the contract's topics (``/cantilever/voltage`` V, ``/cantilever/deflection`` m,
``/cantilever/force`` N as WrenchStamped force.x, ``/cantilever/tip_load`` N; absolute
names, as ``ros2 bag record`` stores them, ``--extra`` topics too) with the
table's time as log time (and header stamp), so lab recordings made outside ROS go
through ``piezo-force identify`` like any recording.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import NamedTuple

import numpy as np

from .. import contract
from ..bag import BagWriter
from ..errors import InputError
from ..recording import SIGNAL_TOPICS
from ..ident.table import UNITS, read_npy_signal, read_table, unit_factor
from ..files import check_outputs, write_json
from ._common import finite_float

HELP = 'turn a DAQ table (CSV, whitespace columns, .npy) into a bag with the contract topics'

SIGNALS = ('voltage', 'deflection', 'force', 'tip_load')

EPILOG = """\
columns: a header name (case-insensitive) or a number counted from 1 (like cut/awk/MATLAB).
time: --time COL (with --time-unit) or --rate HZ (sample k at k/HZ s). Units convert to SI
(--voltage-unit mV, --deflection-unit um, ...): an SI prefix (G M k m u n p) on the SI
unit, case-sensitive (MV is 1e6 V, mV 1e-3 V). One source per topic: a signal flag and an
--extra on the same topic are refused. --scale NAME=FACTOR multiplies a signal
afterwards (e.g. --scale deflection=-1 for an inverted sensor axis).

.npy inputs: TABLE is the voltage array; --deflection-npy FILE the displacement array.
A 4-D array (samples, channels, realisations, periods), e.g. the fine-steering-mirror
benchmark, takes --channel/--output-channel, --realisation (from 0) and --periods
(all, or 0,1,...; concatenated in time). Needs --rate.

examples (the measured data in data/real/):
  piezo-force import hysteresis_v_150_1hz.csv --out act --time 2 --deflection 3 \\
      --deflection-unit um --voltage 4
  piezo-force import Model_Vi_Do.dat --out mm --rate 200 --voltage 1 --deflection 5 \\
      --deflection-unit um
  piezo-force import u_300mV_train.npy --deflection-npy y_300mV_train.npy --rate 6400 \\
      --channel 0 --realisation 0 --out fsm
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument('table', metavar='TABLE', help='CSV / whitespace table / .npy file')
    parser.add_argument('--out', required=True, metavar='BAG', help='bag directory to write')
    parser.add_argument('--json', metavar='FILE', help='write a summary as JSON')
    timing = parser.add_mutually_exclusive_group(required=True)
    timing.add_argument('--time', metavar='COL', help='time column')
    timing.add_argument('--rate', type=finite_float, metavar='HZ', help='sample rate (Hz)')
    parser.add_argument('--time-unit', default='s',
                        help='unit of the time column (s, ms, us, ...; default s)')
    for signal in SIGNALS:
        opt = signal.replace('_', '-')
        parser.add_argument(f'--{opt}', metavar='COL', help=f'{signal} column')
        si = next(iter(UNITS[signal]))
        parser.add_argument(f'--{opt}-unit', metavar='UNIT',
                            help=f'unit of the {signal} column (an SI prefix on {si}, '
                                 f'case-sensitive: k{si}, m{si}, u{si}, ...; default {si})')
    parser.add_argument('--scale', action='append', default=[], metavar='NAME=FACTOR',
                        help='multiply a signal by FACTOR after the unit (repeatable)')
    parser.add_argument('--extra', action='append', default=[], metavar='TOPIC=COL',
                        help='also write a column as a Float64 topic, as is (repeatable)')
    parser.add_argument('--deflection-npy', metavar='FILE',
                        help='.npy input: the displacement array')
    parser.add_argument('--channel', type=int, default=0,
                        help='.npy 4-D: input channel (from 0)')
    parser.add_argument('--output-channel', type=int,
                        help='.npy 4-D: output channel (from 0; default --channel)')
    parser.add_argument('--realisation', type=int, default=0,
                        help='.npy 4-D: realisation (from 0)')
    parser.add_argument('--periods', default='all', help='.npy 4-D: periods, all or 0,1,..')


def _scales(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        name, sep, value = item.partition('=')
        name = name.strip().replace('-', '_')
        if not sep or name not in SIGNALS + ('time',):
            raise InputError(f'--scale: expected NAME=FACTOR with NAME one of '
                             f'{", ".join(SIGNALS + ("time",))}, got {item!r}')
        try:
            out[name] = float(value)
        except ValueError:
            raise InputError(f'--scale {item}: FACTOR is not a number') from None
        if not np.isfinite(out[name]) or out[name] == 0:
            raise InputError(f'--scale {item}: FACTOR must be finite and non-zero')
    return out


class _Source(NamedTuple):
    """Where one topic's values come from."""

    label: str              # the flag and its value, e.g. ``--extra probe=3``
    signal: str | None      # the contract signal, or None for an ``--extra``
    column: str             # the table's column (name or number from 1)
    topic: str              # the topic as given


def _topic_sources(args) -> dict[str, _Source]:
    """``{absolute topic: its source}`` of every topic to write, checked before the table
    is read.

    Raises
    ------
    InputError
        Two sources for one topic (a signal flag and an ``--extra``, or two ``--extra``,
        also when one names the topic with and the other without its leading slash),
        naming both sources and the topic; an ``--extra`` that is not ``TOPIC=COL``.
    """
    out: dict[str, _Source] = {}

    def claim(source: _Source) -> None:
        key = contract.absolute(source.topic)
        if key in out:
            raise InputError(f'{out[key].label} and {source.label}: two sources for the '
                             f'topic {key} (give one)')
        out[key] = source

    for signal in SIGNALS:
        spec = getattr(args, signal)
        if spec is not None:
            claim(_Source(f'--{signal.replace("_", "-")} {spec}', signal, spec,
                          SIGNAL_TOPICS[signal].name))
    for item in args.extra:
        topic, sep, spec = item.partition('=')
        if not sep or not topic.strip() or not spec.strip():
            raise InputError(f'--extra: expected TOPIC=COL, got {item!r}')
        claim(_Source(f'--extra {item}', None, spec, topic.strip()))
    return out


def _signals_from_npy(args) -> tuple[dict[str, np.ndarray], list[str]]:
    notes = []
    if args.rate is None:
        raise InputError('--rate: required for .npy inputs (they carry no time)')
    out_ch = args.channel if args.output_channel is None else args.output_channel
    col = int(args.voltage) if args.voltage and str(args.voltage).isdigit() else None
    sig = {'voltage': read_npy_signal(args.table, col, args.channel, args.realisation,
                                      args.periods, '--voltage')}
    if args.deflection_npy:
        sig['deflection'] = read_npy_signal(args.deflection_npy, None, out_ch,
                                            args.realisation, args.periods, '--deflection')
        if sig['deflection'].size != sig['voltage'].size:
            raise InputError(f'{args.deflection_npy}: {sig["deflection"].size} samples, the '
                             f'voltage has {sig["voltage"].size}')
    notes.append(f'npy: channel {args.channel} -> voltage, channel {out_ch} -> deflection, '
                 f'realisation {args.realisation}, periods {args.periods}')
    return sig, notes


def run(args: argparse.Namespace) -> int:
    check_outputs({'TABLE': args.table, '--deflection-npy': args.deflection_npy},
                  {'--out': args.out, '--json': args.json}, directories=('--out',))
    if os.path.exists(args.out):
        raise InputError(f'{args.out}: already exists (choose another --out or remove it)')
    if args.rate is not None and not (np.isfinite(args.rate) and args.rate > 0):
        raise InputError(f'--rate: must be > 0 Hz, got {args.rate}')
    scales = _scales(args.scale)
    is_npy = str(args.table).lower().endswith('.npy')
    sources = _topic_sources(args)
    if is_npy and args.extra:
        raise InputError(f'--extra {args.extra[0]}: only for text tables (a .npy input '
                         f'holds one signal)')
    notes: list[str] = []
    extras: dict[str, np.ndarray] = {}
    if is_npy:
        raw, notes = _signals_from_npy(args)
        n = raw['voltage'].size
        t = np.arange(n) / args.rate
    else:
        table = read_table(args.table)
        n = table.rows
        raw = {}
        for topic, source in sources.items():
            if source.signal is not None:
                raw[source.signal] = table.column(source.column,
                                                  f'--{source.signal.replace("_", "-")}')
            else:
                extras[topic] = table.column(source.column, f'--extra {source.topic}')
        if args.time is not None:
            t = table.column(args.time, '--time') * unit_factor('time', args.time_unit,
                                                                '--time-unit')
        else:
            t = np.arange(n) / args.rate
    if 'voltage' not in raw:
        raise InputError('--voltage: the voltage column is required')
    if 'deflection' not in raw:
        raise InputError('--deflection: the deflection column is required'
                         + (' (--deflection-npy for .npy inputs)' if is_npy else ''))
    t = t * scales.get('time', 1.0)
    bad_t = ~np.isfinite(t)
    if bad_t.any():
        k = int(np.argmax(bad_t))
        raise InputError(f'{args.table}: row {k + 1}: time is not a number')
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise InputError(f'{args.table}: row {k + 1}: time must increase ({t[k]:g} after '
                         f'{t[k - 1]:g})')
    if t[0] < 0:
        notes.append(f'time starts at {t[0]} s: shifted to 0')
        t = t - t[0]
    signals = {}
    nan_counts = {}
    for signal, values in raw.items():
        factor = unit_factor(signal, getattr(args, f'{signal}_unit', None),
                             f'--{signal.replace("_", "-")}-unit') * scales.get(signal, 1.0)
        signals[signal] = values * factor
        nan = int(np.count_nonzero(~np.isfinite(values)))
        if nan:
            nan_counts[signal] = nan
    with BagWriter(args.out, custom_data={'source': os.path.basename(str(args.table))}) as bag:
        for signal, values in signals.items():
            topic = contract.absolute(SIGNAL_TOPICS[signal])
            if signal == 'force':
                bag.write_wrench_force_series(topic, t, values, frame_id='force_cantilever_tip')
            else:
                bag.write_float64_series(topic, t, values)
        for topic, values in extras.items():
            bag.write_float64_series(topic, t, values)
    rate = 1.0 / float(np.median(steps)) if steps.size else float('nan')
    summary = {'bag': args.out, 'source': str(args.table), 'samples': int(n),
               'duration_s': float(t[-1] - t[0]), 'sample_rate_hz': rate,
               'topics': {contract.absolute(SIGNAL_TOPICS[s]): s for s in signals}
               | {k: 'extra' for k in extras},
               'nan_samples': nan_counts, 'notes': notes}
    print(f'imported {n} samples ({summary["duration_s"]:.6g} s at {rate:.6g} Hz; '
          f'{", ".join(signals)}) -> {args.out}', file=sys.stderr)
    if nan_counts:
        print(f'NaN cells kept: {nan_counts}', file=sys.stderr)
    if args.json:
        write_json(args.json, summary)
    return 0
