"""Input signals from CSV files, validated, and their zero-order-hold resampling."""
from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..files import check_input

#: most samples a resampled signal may have: 2e7 (2000 s at 10 kHz) is 160 MB per float64
#: array, and a simulation holds about ten such arrays
MAX_SAMPLES = 20_000_000


@dataclass
class Signal:
    """A sampled signal: time ``t`` (s, strictly increasing) and ``values`` (SI)."""

    t: np.ndarray
    values: np.ndarray
    name: str = ''
    source: str = ''         # the file it came from, for error messages

    def zoh(self, sample_period: float, t_end: float | None = None) -> tuple[np.ndarray,
                                                                               np.ndarray]:
        """Samples every ``sample_period`` (s) from the first time to ``t_end`` (default:
        the last time), each holding the latest value at or before it.

        Raises
        ------
        InputError
            More than :data:`MAX_SAMPLES` samples would be needed (the span and rate are
            named with the count).
        """
        t0 = float(self.t[0])
        t_end = float(self.t[-1]) if t_end is None else float(t_end)
        count = (t_end - t0) / sample_period + 1
        if not count <= MAX_SAMPLES:
            where = self.source or self.name or 'signal'
            raise InputError(f'{where}: {t_end - t0:g} s at sample_rate '
                             f'{1.0 / sample_period:g} Hz needs {count:.3g} samples, more '
                             f'than the {MAX_SAMPLES:g} allowed (shorten the signal or lower '
                             f'sample_rate)')
        n = int(math.floor((t_end - t0) / sample_period + 1e-9)) + 1
        grid = t0 + sample_period * np.arange(n)
        idx = np.searchsorted(self.t, grid + 1e-12 * sample_period, side='right') - 1
        return grid, self.values[np.clip(idx, 0, None)]


def _bad_row(path: str, columns: tuple[str, ...], indices: list[int]) -> InputError:
    """Locate the first bad value with the csv module, for a one-line error."""
    with open(path, newline='', encoding='utf-8-sig') as stream:
        reader = csv.reader(stream)
        next(reader, None)
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            for name, i in zip(columns, indices):
                if i >= len(row):
                    return InputError(f'{path}: line {line_no}: {name}: missing value')
                cell = row[i].strip()
                try:
                    value = float(cell)
                except ValueError:
                    return InputError(f'{path}: line {line_no}: {name}: not a number '
                                      f'({cell!r})')
                if not math.isfinite(value):
                    return InputError(f'{path}: line {line_no}: {name}: not finite ({cell})')
    return InputError(f'{path}: cannot parse the columns {", ".join(columns)}')


def _line_of_row(path: str, row: int) -> int:
    """The file line (1-based) of data row ``row`` (0-based, after the header), skipping
    the blank and ``#`` comment lines that ``np.loadtxt`` skips."""
    with open(path, newline='', encoding='utf-8-sig') as stream:
        reader = csv.reader(stream)
        next(reader, None)
        k = -1
        for cells in reader:
            cells = [c.strip() for c in cells]
            if not any(cells) or cells[0].startswith('#'):
                continue
            k += 1
            if k == row:
                return reader.line_num
    return row + 2


def read_signal_csv(path: str | os.PathLike, value_column: str,
                    time_column: str = 't', min_time: float | None = None,
                    min_time_reason: str = '') -> Signal:
    """Read ``t,<value_column>`` from a CSV with a header row (other columns ignored).

    ``min_time`` (s): the earliest time the caller can use (``simulate`` writes the times
    as bag log times, which cannot be negative); ``min_time_reason`` says why.

    Raises
    ------
    InputError
        One line naming the file, the line and the field: a missing column, a value that
        is not a finite number, a time that does not increase or lies before ``min_time``,
        fewer than two rows.
    """
    path = os.fspath(path)
    check_input(path, 'CSV file')
    try:
        with open(path, newline='', encoding='utf-8-sig') as stream:    # a BOM dropped
            header = next(csv.reader(stream), None)
    except IsADirectoryError:
        raise InputError(f'{path}: is a directory, expected a CSV file') from None
    except OSError as exc:
        raise InputError(f'{path}: cannot read: {exc.strerror}') from None
    except UnicodeDecodeError:
        raise InputError(f'{path}: not a text CSV file') from None
    if not header:
        raise InputError(f'{path}: empty file (expected a header "{time_column},'
                         f'{value_column}")')
    names = [h.strip().lower() for h in header]
    columns = (time_column, value_column)
    indices = []
    for name in columns:
        if name.lower() not in names:
            raise InputError(f'{path}: missing column "{name}" (columns: '
                             f'{", ".join(h.strip() for h in header)})')
        indices.append(names.index(name.lower()))
    try:
        data = np.loadtxt(path, delimiter=',', skiprows=1, usecols=indices, ndmin=2,
                          dtype=float)
    except ValueError:
        raise _bad_row(path, columns, indices) from None
    if not np.all(np.isfinite(data)):
        raise _bad_row(path, columns, indices)
    if data.shape[0] < 2:
        raise InputError(f'{path}: needs at least two rows of {time_column},{value_column}')
    t, values = data[:, 0], data[:, 1]
    if min_time is not None and t[0] < min_time:
        why = f' ({min_time_reason})' if min_time_reason else ''
        raise InputError(f'{path}: line {_line_of_row(path, 0)}: {time_column}: time must '
                         f'be >= {min_time:g} s{why}, got {t[0]:g}')
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise InputError(f'{path}: line {_line_of_row(path, k)}: {time_column}: time must '
                         f'increase ({t[k]:g} after {t[k - 1]:g})')
    return Signal(t=t, values=values, name=value_column, source=path)


@dataclass(frozen=True)
class Clipped:
    """A commanded voltage limited to the amplifier's range, and what the limit did.

    ``applied`` (V) is what the plant gets (its amplifier clips every command to
    ``[low, high]`` V); ``count`` samples of the command were outside that range, which
    spanned ``given_min``..``given_max`` V.
    """

    applied: np.ndarray
    count: int
    low: float
    high: float
    given_min: float
    given_max: float

    def warning(self, source: str) -> str | None:
        """One line saying what was clipped (None when nothing was)."""
        if not self.count:
            return None
        return (f'{source}: {self.count} of {self.applied.size} samples outside the '
                f'amplifier\'s range {self.low:g}..{self.high:g} V (given '
                f'{self.given_min:g}..{self.given_max:g} V): clipped, the bag records the '
                f'voltage the plant got')


def clip_to_amplifier(command: np.ndarray, params: dict) -> Clipped:
    """The voltage the plant gets for ``command`` (V): clipped to the plant's
    ``amplifier.voltage_min``..``amplifier.voltage_max``, as its amplifier does before any
    other dynamics (so simulating ``applied`` or ``command`` gives the same samples)."""
    command = np.asarray(command, dtype=float)
    low, high = float(params['amplifier.voltage_min']), float(params['amplifier.voltage_max'])
    applied = np.clip(command, low, high)
    count = int(np.count_nonzero(applied != command))
    return Clipped(applied, count, low, high,
                   float(command.min()) if command.size else 0.0,
                   float(command.max()) if command.size else 0.0)
