"""The package's node executables (``ros2 run piezo_force_control NAME``, the console
scripts of setup.py): each runs its node module's ``main()`` as a process
(:func:`~._running.run_process`: the exit code, without the interpreter's finalization,
where rclpy can abort a cleanly ended node). ``main()`` itself stays callable in-process.
"""
from __future__ import annotations

from importlib import import_module

from ._running import run_process

__all__ = ['cantilever', 'finger', 'controller', 'identifier', 'recorder', 'echo',
           'orchestrator']


def _run(module: str) -> None:
    run_process(import_module(f'{__package__}.{module}').main)


def cantilever() -> None:
    _run('cantilever')


def finger() -> None:
    _run('finger')


def controller() -> None:
    _run('controller')


def identifier() -> None:
    _run('identifier')


def recorder() -> None:
    _run('recorder')


def echo() -> None:
    _run('echo')


def orchestrator() -> None:
    _run('orchestrator')
