"""DAQ tables -> signals in SI units (the library behind ``piezo-force import``).

Accepted inputs:

- text tables: CSV (``,`` or ``;``), tab- or space-separated columns (``.dat``, ``.txt``),
  with or without a header row (detected: a first row with a non-numeric field). Columns
  are chosen by header name (case-insensitive) or by number, counted from 1 as in
  ``cut``/``awk``/MATLAB. Empty cells and ``nan`` become NaN (kept, counted; ``identify``
  drops them);
- numpy ``.npy``: a 1-D array (one signal), a 2-D array (rows = samples, columns chosen by
  number from 1), or the benchmark layout (N samples, channels, realisations, periods),
  from which one channel and realisation are taken and the periods concatenated in time.
"""
from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..files import check_input

#: SI prefixes a unit may carry (case-sensitive: ``M`` = 1e6, ``m`` = 1e-3); ``u``, the
#: micro sign and the Greek mu all mean 1e-6
SI_PREFIXES = {'G': 1e9, 'M': 1e6, 'k': 1e3, '': 1.0, 'm': 1e-3, 'u': 1e-6, '\u00b5': 1e-6,
               '\u03bc': 1e-6, 'n': 1e-9, 'p': 1e-12}
#: the SI unit of each signal a table may hold
SI_UNITS = {'time': 's', 'voltage': 'V', 'deflection': 'm', 'force': 'N', 'tip_load': 'N'}
#: quantity -> {unit name: factor to SI}, every prefix on the SI unit, SI first
UNITS = {quantity: {prefix + unit: factor for prefix, factor in
                    sorted(SI_PREFIXES.items(), key=lambda kv: kv[0] != '')}
         for quantity, unit in SI_UNITS.items()}


def unit_factor(quantity: str, unit: str | None, flag: str) -> float:
    """SI factor of ``unit`` for ``quantity``: an SI prefix on the SI unit, matched
    case-sensitively (``MV`` is 1e6 V, ``mV`` 1e-3 V).

    Raises
    ------
    InputError
        Naming ``flag`` and the accepted units, for an unknown unit (``mv``, ``parsec``;
        a unit that only differs in case names the ones it may have meant).
    """
    if unit is None:
        return 1.0
    table = UNITS[quantity]
    text = unit.strip()
    if text in table:
        return table[text]
    accepted = ', '.join(u for u in table if not u.startswith(('\u00b5', '\u03bc')))
    near = [u for u in table if u.lower() == text.lower()]
    hint = (f'; units are case-sensitive: did you mean {" or ".join(near)}?' if near
            else '')
    raise InputError(f'{flag}: unknown unit {unit!r} for {quantity} '
                     f'(one of {accepted}){hint}')


@dataclass
class Table:
    """Columns of a text table as float arrays, with the header names if any."""

    path: str
    columns: list[np.ndarray]
    names: list[str] = field(default_factory=list)
    rows: int = 0

    def column(self, spec: str, flag: str) -> np.ndarray:
        """Column by header name or number (from 1)."""
        return self.columns[self.index(spec, flag)]

    def index(self, spec: str, flag: str) -> int:
        text = str(spec).strip()
        if text.lstrip('-').isdigit():
            k = int(text)
            if k < 1:
                raise InputError(f'{flag}: columns are numbered from 1, got {k}')
            if k > len(self.columns):
                raise InputError(f'{self.path}: {flag} {k}: the table has '
                                 f'{len(self.columns)} columns')
            return k - 1
        lowered = [n.strip().lower() for n in self.names]
        if text.lower() in lowered:
            return lowered.index(text.lower())
        have = ', '.join(self.names) if self.names else \
            f'no header: give a number 1..{len(self.columns)}'
        raise InputError(f'{self.path}: {flag}: no column {text!r} (columns: {have})')


def _is_number(cell: str) -> bool:
    cell = cell.strip()
    if not cell:
        return True
    try:
        float(cell)
        return True
    except ValueError:
        return False


def _sniff(path: str, first_lines: list[str]) -> tuple[str | None, bool]:
    """(delimiter or None for whitespace, has_header)."""
    sample = [ln for ln in first_lines if ln.strip() and not ln.lstrip().startswith('#')]
    if not sample:
        raise InputError(f'{path}: no data rows')
    line = sample[0]
    delim = None
    for cand in (',', ';', '\t'):
        if cand in line:
            delim = cand
            break
    cells = next(csv.reader([line], delimiter=delim)) if delim else line.split()
    header = not all(_is_number(c) for c in cells)
    return delim, header


def _parse_slow(path: str, text_lines, delim, header, ncols, bad_hint) -> np.ndarray:
    """Line-by-line parse for tables numpy refuses (empty cells): NaN for empty/nan cells,
    InputError naming the first bad cell."""
    rows = []
    start = 1 if header else 0
    data_lines = [(i + 1, ln) for i, ln in enumerate(text_lines)
                  if ln.strip() and not ln.lstrip().startswith('#')]
    for line_no, line in data_lines[start:]:
        cells = next(csv.reader([line], delimiter=delim)) if delim else line.split()
        row = []
        for j in range(ncols):
            cell = cells[j].strip() if j < len(cells) else ''
            if cell == '' or cell.lower() == 'nan':
                row.append(math.nan)
                continue
            try:
                row.append(float(cell))
            except ValueError:
                raise InputError(f'{path}: line {line_no}: column {j + 1}: not a number '
                                 f'({cell!r})') from None
        rows.append(row)
    return np.asarray(rows, dtype=float).reshape(-1, ncols)


def read_table(path: str | os.PathLike) -> Table:
    """Every column of a text table (CSV or whitespace, header optional) as floats."""
    path = os.fspath(path)
    check_input(path, 'text table')
    try:
        with open(path, encoding='utf-8', errors='strict') as stream:
            text = stream.read()
    except OSError as exc:
        raise InputError(f'{path}: cannot read: {exc.strerror}') from None
    except UnicodeDecodeError:
        raise InputError(f'{path}: not a text table (binary file?)') from None
    lines = text.splitlines()
    delim, header = _sniff(path, lines[:50])
    data_lines = [ln for ln in lines if ln.strip() and not ln.lstrip().startswith('#')]
    names: list[str] = []
    if header:
        first = data_lines[0]
        names = [c.strip() for c in (next(csv.reader([first], delimiter=delim))
                                     if delim else first.split())]
    body = data_lines[1:] if header else data_lines
    if not body:
        raise InputError(f'{path}: no data rows')
    first_cells = next(csv.reader([body[0]], delimiter=delim)) if delim else body[0].split()
    ncols = max(len(first_cells), len(names))
    try:
        arr = np.loadtxt(io.StringIO('\n'.join(body)), delimiter=delim, ndmin=2,
                         dtype=float, comments='#')
        if arr.shape[1] != ncols:
            raise ValueError
    except ValueError:
        arr = _parse_slow(path, lines, delim, header, ncols, None)
    if not names:
        names = []
    return Table(path, [arr[:, j].copy() for j in range(arr.shape[1])], names, arr.shape[0])


def read_npy_signal(path: str | os.PathLike, column: int | None = None,
                    channel: int = 0, realisation: int = 0, periods: str = 'all',
                    flag: str = '') -> np.ndarray:
    """One signal from a .npy file (layouts in the module doc); indices from 0 for channel,
    realisation and period (as numpy and the benchmark's documentation count them), column
    numbers from 1 as for text tables."""
    path = os.fspath(path)
    check_input(path, '.npy file')
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f'{path}: not a readable .npy array ({exc})') from None
    if arr.dtype.kind not in 'fiu':
        raise InputError(f'{path}: numeric array expected, got dtype {arr.dtype}')
    arr = np.asarray(arr, dtype=float)
    if arr.ndim == 1:
        return arr
    if arr.ndim == 2:
        k = 1 if column is None else int(column)
        if not 1 <= k <= arr.shape[1]:
            raise InputError(f'{path}: {flag} column {k}: the array has {arr.shape[1]} '
                             f'columns (numbered from 1)')
        return arr[:, k - 1]
    if arr.ndim == 4:
        n, nch, nr, npd = arr.shape
        for name, value, size in (('--channel', channel, nch),
                                  ('--realisation', realisation, nr)):
            if not 0 <= value < size:
                raise InputError(f'{path}: {name} {value}: the array has {size} '
                                 f'(shape {arr.shape}: samples, channels, realisations, '
                                 f'periods; counted from 0)')
        if periods == 'all':
            chosen = list(range(npd))
        else:
            try:
                chosen = [int(p) for p in str(periods).split(',')]
            except ValueError:
                raise InputError(f'--periods: expected "all" or numbers like 0,1, '
                                 f'got {periods!r}') from None
            bad = [p for p in chosen if not 0 <= p < npd]
            if bad:
                raise InputError(f'{path}: --periods {bad[0]}: the array has {npd} periods '
                                 f'(counted from 0)')
        return np.concatenate([arr[:, channel, realisation, p] for p in chosen])
    raise InputError(f'{path}: array of shape {arr.shape}: expected 1-D, 2-D (samples x '
                     f'columns) or 4-D (samples, channels, realisations, periods)')
