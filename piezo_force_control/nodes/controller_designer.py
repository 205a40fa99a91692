"""Controller designs off the control path: :func:`design_controller` in a worker process.

The ``controller`` node re-designs when a parameter changes while the loop runs. A design
takes 0.3-1 s, of which about 0.3 s is CPU time in *this* process (reduction,
discretization and the sampled-loop checks; only SB10AD runs in the synthesis worker of
:mod:`piezo_force_control.control.timelimit`). Run in a thread of the node, that Python work
holds the GIL: during re-designs the loop's force->voltage round trips had a p99 of 3.6 ms
instead of 0.6 ms and half the throughput (bench/bench_controller_node.py, ``retune``).
So the whole design runs in a worker process (``python -m`` this module, started with
fork+exec like the synthesis worker, no rclpy, niced below the loop), and the node only
waits on a pipe, GIL released.

:class:`DesignResult` is what comes back: the resolved parameters, the discrete controller
matrices, the :meth:`ControllerDesign.summary` figures and warnings, and
:meth:`DesignResult.controller` builds the :class:`ForceController` exactly as
:meth:`ControllerDesign.controller` does (same matrices, same options).

No rclpy here.
"""
from __future__ import annotations

import os
import pickle
import select
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

from ..errors import InputError, SynthesisError

__all__ = ['DesignResult', 'DesignWorker', 'design_in_process']

_HEADER = struct.Struct('!Q')
_MODULE = 'piezo_force_control.nodes.controller_designer'
#: niceness of the worker (and of its synthesis worker): below the loop's priority
DESIGN_NICE = 10
#: s the worker gets beyond ``synthesis.time_limit`` (its start-up, reduction, checks)
DESIGN_MARGIN = 30.0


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
        from ..control.runtime import ForceController
        p = dict(self.params) if params is None else {**self.params, **params}
        options = dict(voltage_min=p['voltage_min'], voltage_max=p['voltage_max'],
                       reference_min=p['reference_min'], max_force=p['max_force'],
                       antiwindup=p['antiwindup.enabled'],
                       antiwindup_bandwidth=p['antiwindup.bandwidth'],
                       safe_voltage=p['safe_voltage'], name=self.kind)
        options.update(overrides)
        return ForceController(self.A, self.B, self.C, self.D, self.dt, **options)


def design_in_process(params: Mapping[str, Any], where: str = '') -> DesignResult:
    """:func:`design_controller` here, as a :class:`DesignResult` (InputError /
    SynthesisError as it raises them)."""
    from ..control import design_controller
    start = time.perf_counter()
    design = design_controller(params, where, allow_unknown=False, emit_warnings=False)
    return DesignResult.from_design(design, time.perf_counter() - start)


# --- the worker process -------------------------------------------------------------

def _write_frame(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)) + data)
    stream.flush()


def _read_frame(stream):
    header = stream.read(_HEADER.size)
    if len(header) < _HEADER.size:
        return None
    (size,) = _HEADER.unpack(header)
    data = stream.read(size)
    return pickle.loads(data) if len(data) == size else None


def _serve() -> int:
    """Worker main: ``(params, where)`` requests in, ``(status, payload)`` replies out."""
    try:                       # die with the node thread that started us (Linux)
        import ctypes
        import signal
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() == 1:
            return 0
    except Exception:  # noqa: BLE001 - best effort
        pass
    try:                       # background work: the control loop gets the CPU first
        os.nice(DESIGN_NICE)
    except OSError:  # pragma: no cover
        pass
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr                    # stray prints must not corrupt the pipe
    from ..control import design_controller  # noqa: F401  (warm: imports control, scipy)
    from ..control.timelimit import prestart_worker
    prestart_worker()                          # and the synthesis worker
    _write_frame(stdout, ('ready', os.getpid()))
    while True:
        request = _read_frame(stdin)
        if request is None:
            return 0
        params, where = request
        try:
            reply = ('ok', design_in_process(params, where))
        except InputError as exc:
            reply = ('input', str(exc).strip().splitlines()[0])
        except SynthesisError as exc:
            reply = ('synthesis', str(exc).strip().splitlines()[0])
        except BaseException as exc:  # noqa: BLE001 - report every failure
            reply = ('error', f'{type(exc).__name__}: {exc}'.splitlines()[0])
        _write_frame(stdout, reply)


class DesignWorker:
    """Client of one design worker process (started at once, in the background).

    :meth:`design` sends the parameters and waits (GIL released) for the result within
    ``synthesis.time_limit`` + :data:`DESIGN_MARGIN` s; on time-out or death the worker is
    killed by its PID and a fresh one is started for the next request. Call from one
    thread at a time (the node's parameter callback); the worker dies with that thread.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.proc: subprocess.Popen | None = None
        self.ready = False
        self.restarts = 0
        self._start()

    def _start(self) -> None:
        env = dict(os.environ)
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env['PYTHONPATH'] = root + (os.pathsep + env['PYTHONPATH']
                                    if env.get('PYTHONPATH') else '')
        # one BLAS thread: small matrices, and the loop process must keep its core
        env.update(OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1', MKL_NUM_THREADS='1')
        self.proc = subprocess.Popen([sys.executable, '-m', _MODULE], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, env=env, close_fds=True)
        self.ready = False

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def _read_exact(self, size: int, deadline: float) -> bytes:
        fd = self.proc.stdout.fileno()
        chunks, got = [], 0
        while got < size:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError
            readable, _, _ = select.select([fd], [], [], remaining)
            if not readable:
                raise TimeoutError
            chunk = os.read(fd, size - got)
            if not chunk:
                raise EOFError
            chunks.append(chunk)
            got += len(chunk)
        return b''.join(chunks)

    def _read(self, deadline: float):
        (size,) = _HEADER.unpack(self._read_exact(_HEADER.size, deadline))
        return pickle.loads(self._read_exact(size, deadline))

    def design(self, params: Mapping[str, Any], where: str = '',
               timeout: float | None = None) -> DesignResult:
        """Design in the worker. ``timeout`` (s) defaults to the params'
        ``synthesis.time_limit`` + :data:`DESIGN_MARGIN`.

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
        with self._lock:
            if self.proc is None or self.proc.poll() is not None:
                self._start()
                self.restarts += 1
            deadline = time.monotonic() + timeout
            try:
                if not self.ready:
                    status, _ = self._read(deadline)
                    if status != 'ready':
                        raise EOFError
                    self.ready = True
                data = pickle.dumps((dict(params), where), protocol=pickle.HIGHEST_PROTOCOL)
                self.proc.stdin.write(_HEADER.pack(len(data)) + data)
                self.proc.stdin.flush()
                status, payload = self._read(deadline)
            except TimeoutError:
                self._kill()
                raise SynthesisError(f'{where + ": " if where else ""}no design within '
                                     f'{timeout:g} s (designer process killed)') from None
            except (EOFError, OSError, pickle.UnpicklingError):
                code = self.proc.poll()
                self._kill()
                raise SynthesisError(f'{where + ": " if where else ""}the designer process '
                                     f'died (exit code {code})') from None
        if status == 'ok':
            return payload
        if status == 'input':
            raise InputError(payload)
        raise SynthesisError(payload)

    def _kill(self) -> None:
        proc, self.proc, self.ready = self.proc, None, False
        if proc is None:
            return
        if proc.poll() is None:
            proc.kill()
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:  # pragma: no cover
            pass
        for stream in (proc.stdin, proc.stdout):
            try:
                stream.close()
            except OSError:
                pass

    def close(self) -> None:
        """End the worker: EOF on its stdin, then SIGKILL by PID if it lingers."""
        with self._lock:
            if self.proc is not None and self.proc.poll() is None:
                try:
                    self.proc.stdin.close()
                    self.proc.wait(2.0)
                except (OSError, subprocess.TimeoutExpired):
                    pass
            self._kill()


if __name__ == '__main__':
    # Import under the package name: results are pickled as
    # piezo_force_control.nodes.controller_designer.DesignResult, not __main__.DesignResult.
    from piezo_force_control.nodes.controller_designer import _serve as _serve_package
    raise SystemExit(_serve_package())
