"""The ``piezo-force`` command: one subcommand per module of this package.

Each subcommand module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Any :class:`~piezo_force_control.errors.InputError` becomes a
one-line ``piezo-force NAME: error: ...`` on stderr and exit code 2; argparse's own usage
errors exit 2 as well. Ctrl-C exits 130 and SIGTERM 143, both after the cleanup of every
output being written (:func:`~piezo_force_control.files.atomic_output`: no partial file).
"""
from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading

from ..errors import InputError, SynthesisError
from ..files import Terminated, terminate_as_interrupt

#: subcommand name -> module in this package (``import`` is a keyword, hence the alias).
SUBCOMMANDS = {
    'simulate': 'simulate',
    'synthesize': 'synthesize',
    'demo': 'demo',
    'repair': 'repair',
    'bench': 'bench',
    'identify': 'identify',
    'import': 'import_table',
    'diagnose': 'diagnose',
    'bringup': 'bringup',
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole parser, or with ``only`` (a subcommand) just that one's: a command
    imports its own module alone (``bringup`` then starts without the identification's
    and the plots' imports: 3.4 s of them measured)."""
    parser = argparse.ArgumentParser(
        prog='piezo-force',
        description='Simulate, identify, control and diagnose a piezoelectric '
                    'microgripper cantilever (SI units throughout).')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    for name, module_name in SUBCOMMANDS.items():
        if only is not None and name != only:
            continue
        module = importlib.import_module(f'{__name__}.{module_name}')
        child = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(child)
        child.set_defaults(_run=module.run, _name=name)
    return parser


def main(args=None) -> int:
    """Entry point of ``piezo-force``; returns the exit code."""
    argv = sys.argv[1:] if args is None else list(args)
    chosen = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    parser = build_parser(chosen)
    ns = parser.parse_args(argv)
    in_main = threading.current_thread() is threading.main_thread()
    previous = terminate_as_interrupt() if in_main else None
    try:
        code = ns._run(ns)
    except (InputError, SynthesisError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f'piezo-force {ns._name}: error: {message}', file=sys.stderr)
        return 2
    except Terminated:
        print(f'piezo-force {ns._name}: terminated', file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f'piezo-force {ns._name}: interrupted', file=sys.stderr)
        return 130
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)
    return int(code or 0)
