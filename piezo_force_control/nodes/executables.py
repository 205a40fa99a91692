"""The package's node executables (``ros2 run piezo_force_control NAME``, the console
scripts of setup.py): each runs its node module's ``main()`` as a process
(:func:`~._running.run_process`: the exit code, without the interpreter's finalization,
where rclpy can abort a cleanly ended node). ``main()`` itself stays callable in-process.
"""
from __future__ import annotations

from importlib import import_module
from typing import Callable

from ._running import run_process

__all__ = ['cantilever', 'finger', 'controller', 'identifier', 'recorder', 'echo',
           'orchestrator']


def _executable(module: str) -> Callable[[], None]:
    """The console script of the node module ``module``: its ``main()`` as a process."""
    def run() -> None:
        run_process(import_module(f'{__package__}.{module}').main)
    run.__name__ = run.__qualname__ = module
    run.__doc__ = f'``ros2 run piezo_force_control {module}``'
    return run


cantilever = _executable('cantilever')
finger = _executable('finger')
controller = _executable('controller')
identifier = _executable('identifier')
recorder = _executable('recorder')
echo = _executable('echo')
orchestrator = _executable('orchestrator')
