"""Run a computation in a worker process that is killed when it overruns a time limit.

SLICOT's SB10AD can loop forever in compiled code on an ill-posed problem (D12 rank
deficient): no Python-level timeout can interrupt it, so every synthesis runs in a worker
process, and the caller kills that worker (by its PID) on time-out.

Why a ``subprocess`` worker and not ``multiprocessing``: ``fork`` is unsafe in a process
with threads alive (a running rclpy node), and the ``forkserver``/``spawn`` contexts
re-import the caller's ``__main__`` script in every child, which breaks any script
without an ``if __name__ == '__main__'`` guard. ``python -m
piezo_force_control.control._worker`` is started with fork+exec (thread-safe), imports
only numpy and slycot (about 0.3 s), and then serves requests over pipes, so later
syntheses pay about a millisecond of overhead. One idle worker is kept for reuse; a
worker that timed out or failed is killed and replaced. On Linux a worker also dies with
the thread that started it (PR_SET_PDEATHSIG), so it can never outlive its parent.
The worker runs with one BLAS thread (see :class:`_Worker`).
"""
from __future__ import annotations

import atexit
import os
import pickle
import select
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

from ..errors import SynthesisError

__all__ = ['run_with_time_limit', 'ChildRun', 'prestart_worker', 'shutdown_workers']

_HEADER = struct.Struct('!Q')
_MODULE = 'piezo_force_control.control._worker'
_lock = threading.Lock()
_idle: list['_Worker'] = []
_MAX_IDLE = 1


class _Timeout(Exception):
    pass


class _Died(Exception):
    pass


def _package_root() -> str:
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.dirname(os.path.dirname(here))


class _Worker:
    """One worker process and its pipes."""

    def __init__(self) -> None:
        env = dict(os.environ)
        root = _package_root()
        env['PYTHONPATH'] = root + (os.pathsep + env['PYTHONPATH']
                                    if env.get('PYTHONPATH') else '')
        # One BLAS thread: SB10AD works on 5x5 matrices, and OpenBLAS threads on a busy
        # 2-core machine made it 10-100x slower (0.04 s -> 0.3-3 s, measured).
        env.update(OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1', MKL_NUM_THREADS='1')
        self.owner = threading.current_thread()
        self.proc = subprocess.Popen([sys.executable, '-m', _MODULE],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     env=env, close_fds=True)
        self.ready = False
        self.pid = self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def reusable(self) -> bool:
        return self.ready and self.alive() and self.owner.is_alive()

    def _read_exact(self, size: int, deadline: float) -> bytes:
        fd = self.proc.stdout.fileno()
        chunks, got = [], 0
        while got < size:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                raise _Timeout
            readable, _, _ = select.select([fd], [], [], remaining)
            if not readable:
                raise _Timeout
            chunk = os.read(fd, size - got)
            if not chunk:
                raise _Died
            chunks.append(chunk)
            got += len(chunk)
        return b''.join(chunks)

    def read(self, deadline: float):
        (size,) = _HEADER.unpack(self._read_exact(_HEADER.size, deadline))
        return pickle.loads(self._read_exact(size, deadline))

    def send(self, obj) -> None:
        data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
        try:
            self.proc.stdin.write(_HEADER.pack(len(data)) + data)
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            raise _Died from None

    def wait_ready(self, deadline: float) -> None:
        if not self.ready:
            status, _pid, _ = self.read(deadline)
            if status != 'ready':
                raise _Died
            self.ready = True

    def kill(self) -> None:
        """End this worker by its PID (SIGKILL) and reap it."""
        if self.alive():
            self.proc.kill()
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:  # pragma: no cover
            pass
        for stream in (self.proc.stdin, self.proc.stdout):
            try:
                stream.close()
            except OSError:
                pass

    def close(self) -> None:
        """Ask an idle worker to exit (EOF on stdin), kill it if it does not."""
        try:
            self.proc.stdin.close()
            self.proc.wait(2.0)
        except (OSError, subprocess.TimeoutExpired):
            pass
        self.kill()


def _acquire() -> _Worker:
    with _lock:
        while _idle:
            worker = _idle.pop()
            if worker.reusable():
                return worker
            worker.kill()
    return _Worker()


def _release(worker: _Worker) -> None:
    with _lock:
        if worker.reusable() and len(_idle) < _MAX_IDLE:
            _idle.append(worker)
            return
    worker.close()


def prestart_worker() -> None:
    """Start an idle worker now (e.g. when a node starts), so the first synthesis does
    not pay the 0.3 s start-up."""
    worker = _acquire()
    try:
        worker.wait_ready(time.perf_counter() + 30.0)
    except (_Timeout, _Died):
        worker.kill()
        return
    _release(worker)


def shutdown_workers() -> None:
    """End all idle workers (registered with atexit)."""
    with _lock:
        workers = list(_idle)
        _idle.clear()
    for worker in workers:
        worker.close()


atexit.register(shutdown_workers)


@dataclass(frozen=True)
class ChildRun:
    """Result of :func:`run_with_time_limit`: payload and timings (s)."""

    payload: Any
    wall_time: float        # request sent (incl. worker start if any) to reply read
    compute_time: float     # measured inside the worker
    worker_started: bool    # a new worker process was started for this call

    @property
    def overhead(self) -> float:
        """Process start + transfer cost: wall_time - compute_time."""
        return max(0.0, self.wall_time - self.compute_time)


def run_with_time_limit(job: str, args: tuple, time_limit: float,
                        what: str = 'synthesis') -> ChildRun:
    """Run ``_worker.JOBS[job](*args)`` in a worker process within ``time_limit`` s.

    The limit covers everything, including the start of a new worker.

    Raises
    ------
    SynthesisError
        On time-out (the worker is killed), when the job raises (its exception, one
        line) or the worker dies (exit code).
    """
    if not (isinstance(time_limit, (int, float)) and time_limit > 0):
        raise SynthesisError(f'{what}: time limit must be > 0 s, got {time_limit!r}')
    start = time.perf_counter()
    deadline = start + float(time_limit)
    for attempt in range(2):
        worker = _acquire()
        started = not worker.ready
        try:
            worker.wait_ready(deadline)
            worker.send((job, args))
            status, payload, compute = worker.read(deadline)
        except _Timeout:
            worker.kill()
            raise SynthesisError(
                f'{what}: no result within the time limit of {time_limit:g} s (worker '
                f'killed); the problem may be ill-posed (e.g. no control-effort weight, '
                f'D12 rank deficient) or the limit too short') from None
        except (_Died, EOFError, pickle.UnpicklingError):
            try:
                code = worker.proc.wait(1.0)
            except subprocess.TimeoutExpired:
                code = None
            worker.kill()
            # a reused worker can have been killed with the thread that started it:
            # retry once with a fresh worker if time remains
            if attempt == 0 and not started and time.perf_counter() < deadline:
                continue
            raise SynthesisError(f'{what}: the worker process died (exit code '
                                 f'{code})') from None
        except BaseException:
            worker.kill()
            raise
        _release(worker)
        if status != 'ok':
            raise SynthesisError(f'{what} failed: {payload}')
        return ChildRun(payload, time.perf_counter() - start, compute, started)
    raise SynthesisError(f'{what}: the worker process died')  # pragma: no cover
