"""One protocol for the package's worker processes: length-prefixed pickles over pipes.

Two workers use it: the synthesis worker (:mod:`._worker`, run by :mod:`.timelimit` so
that SB10AD can be killed when it overruns its time limit) and the design worker
(:mod:`.designer`, which runs a whole design off the controller node's loop). Both are
started as ``python -m MODULE`` with fork+exec (thread-safe in a process with rclpy's
threads alive; ``multiprocessing``'s ``fork`` is not, and its ``spawn`` re-imports the
caller's ``__main__``), with one BLAS thread, and die with the thread that started them
(Linux ``PR_SET_PDEATHSIG``), so no worker outlives its parent.

Server side: :func:`die_with_parent`, :func:`quiet_interrupts`, then :func:`write_frame`
``('ready', pid)`` and a loop of :func:`read_frame` / :func:`write_frame` until EOF.
Client side: :class:`WorkerProcess`.
"""
from __future__ import annotations

import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import time

__all__ = ['WorkerProcess', 'WorkerTimeout', 'WorkerDied', 'read_frame', 'write_frame',
           'die_with_parent', 'quiet_interrupts']

_HEADER = struct.Struct('!Q')


class WorkerTimeout(Exception):
    """No complete answer before the deadline."""


class WorkerDied(Exception):
    """The worker closed its pipe (exited, was killed, or sent garbage)."""


def write_frame(stream, obj) -> None:
    """Write ``obj`` as one length-prefixed pickle and flush."""
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)) + data)
    stream.flush()


def read_frame(stream):
    """One length-prefixed pickle from a blocking ``stream``; None at EOF."""
    header = stream.read(_HEADER.size)
    if len(header) < _HEADER.size:
        return None
    (size,) = _HEADER.unpack(header)
    data = stream.read(size)
    return pickle.loads(data) if len(data) == size else None


def die_with_parent() -> None:
    """Linux: SIGKILL this process when the thread that started it ends (prctl
    PR_SET_PDEATHSIG), so a worker stuck in compiled code never outlives its parent;
    exit at once if the parent is already gone."""
    if not sys.platform.startswith('linux'):
        return
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() == 1:
            os._exit(0)
    except Exception:  # noqa: BLE001 - best effort
        pass


def quiet_interrupts() -> None:
    """Ignore SIGINT: a Ctrl-C in the terminal reaches the whole process group, and the
    parent, not the worker, decides when the worker ends (EOF on its stdin, or a kill)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _package_root() -> str:
    return os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class WorkerProcess:
    """Client of one worker process ``python -m module`` (started at once).

    Parameters
    ----------
    module : str
        The worker's module, run with ``python -m``.
    """

    def __init__(self, module: str) -> None:
        env = dict(os.environ)
        root = _package_root()
        env['PYTHONPATH'] = root + (os.pathsep + env['PYTHONPATH']
                                    if env.get('PYTHONPATH') else '')
        # One BLAS thread: the matrices are tiny, and OpenBLAS threads on a busy 2-core
        # machine made SB10AD 10-100x slower (0.04 s -> 0.3-3 s, measured).
        env.update(OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1', MKL_NUM_THREADS='1')
        self.proc = subprocess.Popen([sys.executable, '-m', module], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, env=env, close_fds=True)
        self.pid = self.proc.pid
        self.ready = False

    def alive(self) -> bool:
        return self.proc.poll() is None

    def _read_exact(self, size: int, deadline: float) -> bytes:
        fd = self.proc.stdout.fileno()
        chunks, got = [], 0
        while got < size:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise WorkerTimeout
            readable, _, _ = select.select([fd], [], [], remaining)
            if not readable:
                raise WorkerTimeout
            chunk = os.read(fd, size - got)
            if not chunk:
                raise WorkerDied
            chunks.append(chunk)
            got += len(chunk)
        return b''.join(chunks)

    def read(self, deadline: float):
        """The next frame, waiting (GIL released) until ``deadline`` (time.monotonic)."""
        (size,) = _HEADER.unpack(self._read_exact(_HEADER.size, deadline))
        try:
            return pickle.loads(self._read_exact(size, deadline))
        except (pickle.UnpicklingError, EOFError, AttributeError, ImportError):
            raise WorkerDied from None

    def send(self, obj) -> None:
        try:
            write_frame(self.proc.stdin, obj)
        except (BrokenPipeError, OSError):
            raise WorkerDied from None

    def wait_ready(self, deadline: float) -> None:
        """Wait for the worker's ``('ready', pid, ...)`` frame (once)."""
        if not self.ready:
            frame = self.read(deadline)
            if not (isinstance(frame, tuple) and frame and frame[0] == 'ready'):
                raise WorkerDied
            self.ready = True

    def kill(self) -> None:
        """End the worker by its PID (SIGKILL), reap it, close the pipes."""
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

    def close(self, grace: float = 2.0) -> None:
        """Ask the worker to exit (EOF on its stdin); kill it if it lingers beyond
        ``grace`` s (a worker still importing its libraries reads the EOF only then)."""
        try:
            self.proc.stdin.close()
            self.proc.wait(grace)
        except (OSError, subprocess.TimeoutExpired):
            pass
        self.kill()
