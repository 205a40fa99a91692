"""Output files, written so that a reader never sees a partial one, and never over an input.

One place for the package's input and output rules (the subcommands, the identifier
node, the diagnosis report, the benchmarks):

- :func:`check_input`: an input is a regular file (or, where a bag is read, a directory);
  a FIFO, socket or device is refused before it is opened (a read of a FIFO waits for a
  writer forever, a device never ends);

- :func:`check_outputs`: before anything is read or written, every output is checked
  against every input (the same file, a hard link, a bag directory and its .mcap, a file
  inside an input bag directory) and its location is checked (the folder exists or can be
  created, is writable, is not under /proc, /sys or /dev; a file output is not a directory);
- :func:`atomic_output`: a file appears complete or not at all (temp + rename); the temp
  file is removed on any exception, ``KeyboardInterrupt`` included, and so on SIGTERM once
  :func:`terminate_as_interrupt` is installed (the CLI does);
- :func:`write_json`: numpy values become Python ones, non-finite floats ``null`` (JSON
  has no NaN), written through :func:`atomic_output`.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import stat
from typing import Any, Iterator, Mapping

import numpy as np

from .errors import InputError

__all__ = ['jsonable', 'write_json', 'check_input', 'check_outputs', 'atomic_output',
           'Terminated', 'terminate_as_interrupt', 'temp_name']

#: trees no output may go into (kernel interfaces, devices)
_SPECIAL_TREES = ('/proc', '/sys', '/dev')


def jsonable(value: Any) -> Any:
    """numpy scalars/arrays to Python; non-finite floats to None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def temp_name(path: str | os.PathLike) -> str:
    """The temporary name an atomic write of ``path`` uses (next to it: same file system)."""
    return f'{os.fspath(path)}.tmp{os.getpid()}'


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[str]:
    """Yield a temporary path to write; renamed to ``path`` when the block ends cleanly.

    On any exception (``KeyboardInterrupt`` and :class:`Terminated` included) the
    temporary file is removed and ``path`` keeps its old content, or stays absent.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    tmp = temp_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_json(path: str | os.PathLike, payload: dict) -> None:
    """Write ``payload`` as JSON atomically: a reader never sees a partial file."""
    with atomic_output(path) as tmp:
        with open(tmp, 'w', encoding='utf-8') as stream:
            json.dump(jsonable(payload), stream, indent=2)
            stream.write('\n')


# ---------------------------------------------------------------- checks up front

#: the file types an input must not be, by their stat test
_NOT_REGULAR = ((stat.S_ISFIFO, 'a FIFO (named pipe)'), (stat.S_ISSOCK, 'a socket'),
                (stat.S_ISCHR, 'a character device'), (stat.S_ISBLK, 'a block device'))


def check_input(path: str | os.PathLike, what: str = 'file', flag: str | None = None,
                directory_ok: bool = False) -> None:
    """Refuse an input that is not a regular file, before it is opened.

    Parameters
    ----------
    path
        The input (symbolic links followed). A missing path passes: the reader names it.
    what
        What the input should be (``'params file'``, ``'CSV'``), for the message.
    flag
        The option or argument that named it, the message's prefix.
    directory_ok
        A directory is an accepted input (a bag directory); else it is refused too.

    Raises
    ------
    InputError
        ``[FLAG: ]PATH: is a FIFO (named pipe), expected a regular file (WHAT)``, and the
        same for a socket, a device or (unless ``directory_ok``) a directory.
    """
    path = os.fspath(path)
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return
    prefix = f'{flag}: ' if flag else ''
    if stat.S_ISDIR(mode):
        if directory_ok:
            return
        raise InputError(f'{prefix}{path}: is a directory, expected a {what}')
    for test, kind in _NOT_REGULAR:
        if test(mode):
            raise InputError(f'{prefix}{path}: is {kind}, expected a regular file ({what})')


def _real(path: str) -> str:
    return os.path.realpath(os.path.abspath(path))


def _inside(path: str, folder: str) -> bool:
    """``path`` equals ``folder`` or lies under it (both real paths)."""
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def _same_file(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _check_location(flag: str, path: str, kind: str) -> None:
    """The output's folder exists (or can be created) and is writable; no special tree."""
    real = _real(path)
    tree = next((t for t in _SPECIAL_TREES if _inside(real, t)), None)
    if tree is not None:
        raise InputError(f'{flag}: {path}: cannot write under {tree} (not a place for '
                         f'output files)')
    if kind == 'file' and os.path.isdir(real):
        raise InputError(f'{flag}: {path}: is a directory (expected a file name)')
    if kind == 'file' and os.path.exists(real) and not os.path.isfile(real):
        raise InputError(f'{flag}: {path}: exists and is not a regular file')
    if kind == 'dir' and os.path.exists(real) and not os.path.isdir(real):
        raise InputError(f'{flag}: {path}: exists and is not a directory')
    ancestor = os.path.dirname(real)
    while not os.path.exists(ancestor):
        ancestor = os.path.dirname(ancestor)
    if not os.path.isdir(ancestor):
        raise InputError(f'{flag}: {path}: {ancestor} is not a directory')
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise InputError(f'{flag}: {path}: {ancestor} is not writable')


def check_outputs(inputs: Mapping[str, str | os.PathLike | None],
                  outputs: Mapping[str, str | os.PathLike | None],
                  directories: tuple[str, ...] = ()) -> None:
    """Refuse, before anything is read or written, an output that would destroy an input.

    Parameters
    ----------
    inputs
        ``{flag or argument name: path}`` of everything read (files or bag directories);
        ``None`` entries are skipped.
    outputs
        ``{flag: path}`` of everything written; ``None`` entries are skipped.
    directories
        The flags in ``outputs`` that name a directory (a bag, a report folder); the
        others name files.

    Raises
    ------
    InputError
        Naming the input flag: an input that is a FIFO, socket or device
        (:func:`check_input`; a directory is left to its reader). Naming the output
        flag: the same file as an input (also by a hard link or a
        symbolic link), an input bag directory or a file inside one, a directory that holds
        an input, two outputs on one path, or a location that cannot be written.
    """
    given_in = {flag: os.fspath(p) for flag, p in inputs.items() if p is not None}
    given_out = {flag: os.fspath(p) for flag, p in outputs.items() if p is not None}
    for flag, path in given_in.items():
        check_input(path, 'input', flag, directory_ok=True)
    seen: dict[str, str] = {}
    for flag, path in given_out.items():
        kind = 'dir' if flag in directories else 'file'
        real = _real(path)
        for in_flag, in_path in given_in.items():
            in_real = _real(in_path)
            clash = (_same_file(real, in_real) or real == in_real
                     or (os.path.isdir(in_real) and _inside(real, in_real))
                     or _inside(in_real, real) and (kind == 'dir' or os.path.isdir(real)))
            if clash:
                raise InputError(f'{flag}: {path}: must not overwrite the input {in_flag} '
                                 f'{in_path} (choose another output)')
        if real in seen:
            raise InputError(f'{flag}: {path}: the same path as {seen[real]}')
        seen[real] = flag
        _check_location(flag, path, kind)


# ---------------------------------------------------------------- SIGTERM

class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every ``except BaseException`` cleanup runs."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


def terminate_as_interrupt() -> Any:
    """Turn SIGTERM into :class:`Terminated` in this (main) thread; returns the old handler."""
    return signal.signal(signal.SIGTERM, _raise_terminated)
