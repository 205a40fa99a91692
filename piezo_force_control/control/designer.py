"""Controller designs off the control path: :func:`design_controller` in a worker process.

The ``controller`` node re-designs when a parameter changes while the loop runs. A design
takes 0.3-1 s, of which about 0.3 s is CPU time in *this* process (reduction,
discretization and the sampled-loop checks; only SB10AD runs in the synthesis worker of
:mod:`piezo_force_control.control.timelimit`). Run in a thread of the node, that Python work
holds the GIL: during re-designs the loop's force->voltage round trips had a p99 of 3.6 ms
instead of 0.6 ms and half the throughput (bench/bench_controller_node.py, ``retune``).
So the whole design runs in a worker process (``python -m`` this module, the protocol of
:mod:`.worker_process` like the synthesis worker, no rclpy, niced below the loop), and the
node only waits on a pipe, GIL released.

:class:`DesignResult` is what comes back: the resolved parameters, the discrete controller
matrices, the :meth:`ControllerDesign.summary` figures and warnings, and
:meth:`DesignResult.controller` builds the :class:`ForceController` exactly as
:meth:`ControllerDesign.controller` does (same matrices, same options).

No rclpy here.
"""
from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

from ..errors import InputError, SynthesisError, one_line
from .worker_process import (WorkerDied, WorkerProcess, WorkerTimeout, die_with_parent,
                             quiet_interrupts, read_frame, write_frame)

__all__ = ['DesignResult', 'DesignWorker', 'design_in_process', 'design_within_time_limit']

_MODULE = 'piezo_force_control.control.designer'
#: niceness of the worker (and of its synthesis worker): below the loop's priority
DESIGN_NICE = 10
#: s the worker gets beyond ``synthesis.time_limit`` (its start-up, reduction, checks)
DESIGN_MARGIN = 30.0
#: s a fresh worker may take to start (imports of scipy, python-control, slycot, done at
#: its first request), not counted in a design's time limit
STARTUP_LIMIT = 120.0


@dataclass
class DesignResult:
    """A finished design, in plain numbers (picklable, no python-control objects)."""

    kind: str
    params: dict[str, Any]
    A: Any
    B: Any
    C: Any
    D: float
    dt: float
    summary: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0            # wall time of the design, s (worker side)
    from_cache: bool = False        # loaded from :mod:`.design_cache`, not designed here

    @property
    def loop_rate(self) -> float:
        """Hz."""
        return 1.0 / self.dt

    @classmethod
    def from_design(cls, design, seconds: float = 0.0) -> 'DesignResult':
        """From a :class:`~piezo_force_control.control.ControllerDesign`."""
        import numpy as np
        K = design.K_discrete
        return cls(kind=design.kind, params=dict(design.params),
                   A=np.asarray(K.A, float).copy(), B=np.asarray(K.B, float).copy(),
                   C=np.asarray(K.C, float).copy(),
                   D=float(np.asarray(K.D, float).reshape(-1)[0]), dt=float(K.dt),
                   summary=design.summary(), warnings=list(design.warnings),
                   seconds=seconds)

    def controller(self, params: Mapping[str, Any] | None = None, **overrides):
        """A :class:`ForceController` running this design with the params' limits, as
        :meth:`ControllerDesign.controller` builds it; ``params`` replaces the runtime
        limits (voltage, reference, safe voltage, anti-windup) without a new design."""
        from .runtime import ForceController, runtime_options
        p = dict(self.params) if params is None else {**self.params, **params}
        options = runtime_options(p, self.kind)
        options.update(overrides)
        return ForceController(self.A, self.B, self.C, self.D, self.dt, **options)


def _rebuild_state_space(A, B, C, D, dt, inputs, outputs, states, name):
    import control as ct
    return ct.ss(A, B, C, D, dt, inputs=inputs, outputs=outputs, states=states, name=name)


def _reduce_state_space(system):
    """python-control's StateSpace keeps a local lambda (not picklable): send it as its
    matrices, dt and labels, so that a whole ``ControllerDesign`` crosses the pipe."""
    return _rebuild_state_space, (system.A, system.B, system.C, system.D, system.dt,
                                  system.input_labels, system.output_labels,
                                  system.state_labels, system.name)


def _register_state_space_pickling() -> None:
    import copyreg

    import control as ct
    copyreg.pickle(ct.StateSpace, _reduce_state_space)


def design_in_process(params: Mapping[str, Any], where: str = '',
                      allow_unknown: bool = False) -> DesignResult:
    """:func:`design_controller` here, as a :class:`DesignResult` (InputError /
    SynthesisError as it raises them)."""
    from . import design_controller
    start = time.perf_counter()
    design = design_controller(params, where, allow_unknown=allow_unknown,
                               emit_warnings=False)
    return DesignResult.from_design(design, time.perf_counter() - start)


def _full_design(params: Mapping[str, Any], where: str, allow_unknown: bool):
    """The whole :class:`ControllerDesign` (for ``synthesize``'s report) and the
    :class:`LoopRateWarning` messages it emitted."""
    import warnings

    from . import design_controller
    from .discretize import LoopRateWarning
    _register_state_space_pickling()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always', LoopRateWarning)
        design = design_controller(params, where, allow_unknown=allow_unknown)
    return design, [str(w.message) for w in caught
                    if issubclass(w.category, LoopRateWarning)]


# --- the worker process -------------------------------------------------------------

def _serve() -> int:
    """Worker main: ``(params, where)`` requests in, ``(status, payload)`` replies out."""
    die_with_parent()
    quiet_interrupts()
    try:                       # background work: the control loop gets the CPU first
        os.nice(DESIGN_NICE)
    except OSError:  # pragma: no cover
        pass
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr                    # stray prints must not corrupt the pipe
    # The imports wait for the first request: started with the node, this worker's
    # imports (python-control, scipy.signal, slycot and the synthesis worker's: 2-4 s of
    # CPU) took 20-25 % of a lockstep graph's rate on 2 cores, niced or not (1 350-1 550
    # against 1 850-2 060 steps/s, alternated). The client waits for 'ready' before it
    # starts a design's clock, so the first design's time limit excludes them.
    request = read_frame(stdin)
    if request is None:
        return 0
    from . import design_controller  # noqa: F401  (imports control, scipy)
    from .timelimit import prestart_worker
    prestart_worker()                          # and the synthesis worker
    write_frame(stdout, ('ready', os.getpid()))
    while request is not None:
        params, where, full, allow_unknown = request
        try:
            if full:
                reply = ('ok', _full_design(params, where, allow_unknown))
            else:
                reply = ('ok', design_in_process(params, where, allow_unknown))
        except InputError as exc:
            reply = ('input', one_line(exc))
        except SynthesisError as exc:
            reply = ('synthesis', one_line(exc))
        except BaseException as exc:  # noqa: BLE001 - report every failure
            reply = ('error', f'{type(exc).__name__}: {exc}'.splitlines()[0])
        write_frame(stdout, reply)
        request = read_frame(stdin)
    return 0


class DesignWorker:
    """Client of one design worker process (started at once; it imports its libraries
    only at its first request, so that a node's start does not share the CPU with them).

    :meth:`design` sends the parameters and waits (GIL released) for the result within
    ``synthesis.time_limit`` + :data:`DESIGN_MARGIN` s; on time-out or death the worker is
    killed by its PID and a fresh one is started for the next request. Call from one
    thread at a time (the node's parameter callback); the worker dies with that thread.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.worker: WorkerProcess | None = WorkerProcess(_MODULE)
        self.restarts = 0

    @property
    def pid(self) -> int | None:
        return self.worker.pid if self.worker is not None else None

    def design(self, params: Mapping[str, Any], where: str = '',
               timeout: float | None = None, full: bool = False,
               allow_unknown: bool = False):
        """Design in the worker. ``timeout`` (s, from the request; a fresh worker's
        start-up is not counted) defaults to the params' ``synthesis.time_limit`` +
        :data:`DESIGN_MARGIN`. ``full``: return the whole ``ControllerDesign`` and the
        loop-rate warnings instead of a :class:`DesignResult`.

        Raises
        ------
        InputError, SynthesisError
            As :func:`design_controller` raises them; SynthesisError also on time-out
            (worker killed) or a dead worker.
        """
        if timeout is None:
            limit = params.get('synthesis.time_limit', 10.0)
            timeout = (float(limit) if isinstance(limit, (int, float)) else 10.0) + \
                DESIGN_MARGIN
        prefix = f'{where}: ' if where else ''
        with self._lock:
            if self.worker is None or not self.worker.alive():
                if self.worker is not None:
                    self.worker.kill()
                self.worker = WorkerProcess(_MODULE)
                self.restarts += 1
            worker = self.worker
            try:
                # sent first: a fresh worker imports its libraries only once asked
                worker.send((dict(params), where, bool(full), bool(allow_unknown)))
                worker.wait_ready(time.monotonic() + STARTUP_LIMIT)
                deadline = time.monotonic() + timeout
                status, payload = worker.read(deadline)
            except WorkerTimeout:
                self._kill()
                raise SynthesisError(f'{prefix}no design within {timeout:g} s (designer '
                                     f'process killed)') from None
            except WorkerDied:
                code = worker.proc.poll()
                self._kill()
                raise SynthesisError(f'{prefix}the designer process died (exit code '
                                     f'{code})') from None
        if status == 'ok':
            return payload
        if status == 'input':
            raise InputError(payload)
        raise SynthesisError(payload)

    def _kill(self) -> None:
        worker, self.worker = self.worker, None
        if worker is not None:
            worker.kill()

    #: s a closed worker may take to exit before it is killed: an idle one exits at
    #: once; one busy importing or designing reads the EOF only after (a worker that
    #: imported at start held the controller's exit, and the graph's stop, for 2 s)
    CLOSE_GRACE = 0.1

    def close(self) -> None:
        """End the worker: EOF on its stdin, then SIGKILL by PID if it lingers (it holds
        nothing: a design it was writing to the cache is renamed into place whole)."""
        with self._lock:
            worker, self.worker = self.worker, None
            if worker is not None:
                worker.close(self.CLOSE_GRACE)


def design_within_time_limit(params: Mapping[str, Any], where: str = '',
                             full: bool = False, allow_unknown: bool = False):
    """One design from user input (the command line) in a fresh worker, the whole of it
    (synthesis, reduction, discretization, checks) within ``synthesis.time_limit``.

    The parameters are checked here first (fast, one-line InputError); a design that
    overruns is killed with its worker and refused with a SynthesisError naming the limit.
    """
    from .parameters import resolve_controller_params
    resolved = resolve_controller_params(params, where, allow_unknown)
    limit = resolved['synthesis.time_limit']
    if full:
        _register_state_space_pickling()
    worker = DesignWorker()
    try:
        return worker.design(params, where, timeout=limit, full=full,
                             allow_unknown=allow_unknown)
    except SynthesisError as exc:
        if 'no design within' in str(exc):
            prefix = f'{where}: ' if where else ''
            raise SynthesisError(f'{prefix}no design within synthesis.time_limit '
                                 f'({limit:g} s): the design was stopped (loop_rate '
                                 f'{resolved["loop_rate"]:g} Hz)') from None
        raise
    finally:
        worker.close()


if __name__ == '__main__':
    # Import under the package name: results are pickled as
    # piezo_force_control.control.designer.DesignResult, not __main__.DesignResult.
    from piezo_force_control.control.designer import _serve as _serve_package
    raise SystemExit(_serve_package())
