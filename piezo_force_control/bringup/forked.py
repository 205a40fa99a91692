"""Start a package's node executable by forking this process instead of exec'ing it.

A node process spends most of its start-up importing Python, numpy, scipy, numba and the
package's physics: 0.7-1.1 s of CPU each on this 2-core machine, three times over when
bringup starts cantilever, finger and controller at once. ``piezo-force bringup`` has
imported all of that already for its parameter checks, so it forks and the child imports
only the node's module and rclpy (0.1 s) and builds its node.

The child is what ``ros2 run`` would start, apart from the interpreter it did not exec:
its own session and process group, stdin from /dev/null, stdout and stderr to the given
files, exactly the given environment (``ROS_DOMAIN_ID``, ``ROS_LOG_DIR``, the Fast DDS
profile, ...), ``sys.argv`` as the executable's (the node's name in error lines comes
from it), the default SIGINT/SIGTERM handling, its thread name (``comm``, as ``ps`` and
``top`` show it) the executable's. It never returns into the parent's code: it leaves
with ``os._exit`` (the parent's ``atexit`` handlers, which stop the parent's launchers,
must not run in it).

Forking is safe only while this process has one thread (a thread holding a lock at the
fork leaves it held in the child forever): :func:`can_fork` checks the kernel's own
count (``/proc/self/task``), and any thread makes
:class:`~piezo_force_control.bringup.launch.Launcher` exec the executable as before.
Loading rclpy's extension starts two (LTTng-UST's listeners, of ``ros_tracetools``), so
the parent must not import rclpy before its last fork: bringup makes its graph probe,
its first rclpy import, after the nodes are started.
"""
from __future__ import annotations

import ctypes
import gc
import importlib
import os
import signal
import subprocess
import sys
import time
import traceback
from typing import Mapping, Sequence

__all__ = ['ForkedProcess', 'entry_point', 'can_fork', 'call_in_child']

_PR_SET_NAME = 15


def can_fork() -> bool:
    """True if this process may fork a node: Linux, and one thread (the kernel's count)."""
    if not sys.platform.startswith('linux') or not hasattr(os, 'fork'):
        return False
    try:
        return len(os.listdir('/proc/self/task')) == 1
    except OSError:
        return False


_ENTRY_POINTS: dict[str, dict[str, str]] = {}


def entry_point(executable: str, package: str) -> str | None:
    """``'module:function'`` of ``package``'s console script ``executable`` (the one its
    ``lib/<package>/<executable>`` script loads), from the installed distribution's
    metadata; None if it has none."""
    if package not in _ENTRY_POINTS:
        from importlib.metadata import PackageNotFoundError, distribution
        scripts: dict[str, str] = {}
        for name in dict.fromkeys((package.replace('_', '-'), package)):
            try:
                dist = distribution(name)
            except PackageNotFoundError:
                continue
            scripts = {ep.name: ep.value for ep in dist.entry_points
                       if ep.group == 'console_scripts'}
            break
        _ENTRY_POINTS[package] = scripts
    return _ENTRY_POINTS[package].get(executable)


def _load(entry: str):
    module, _, function = entry.partition(':')
    target = importlib.import_module(module)
    for part in function.split('.'):
        target = getattr(target, part)
    return target


def call_in_child(function, *args) -> str:
    """``function(*args)`` (which returns None or raises) in a forked child, so that what
    it imports stays there (rclpy's threads would forbid this process's next fork).
    Returns '' if it returned, else the first line of the exception it raised (its
    message for an :class:`~piezo_force_control.errors.InputError`, else type and
    message). Without fork (another platform, or threads here already) it runs here."""
    from ..errors import InputError
    if not can_fork():
        try:
            function(*args)
        except InputError as exc:
            return str(exc).splitlines()[0] if str(exc) else 'InputError'
        return ''
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, ValueError, OSError):
            pass
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:                              # the child: never returns
        code = 0
        try:
            os.close(read)
            try:
                function(*args)
                answer = ''
            except InputError as exc:
                answer = str(exc).splitlines()[0] if str(exc) else 'InputError'
            except BaseException as exc:  # noqa: BLE001 - said to the parent, one line
                answer = f'{type(exc).__name__}: {exc}'.splitlines()[0]
            os.write(write, ('.' + answer).encode('utf-8', errors='replace'))
        except BaseException:  # noqa: BLE001 - the child must end here
            code = 1
        finally:
            os._exit(code)
    os.close(write)
    chunks = []
    try:
        while True:
            chunk = os.read(read, 65536)
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(read)
        os.waitpid(pid, 0)
    answer = b''.join(chunks).decode('utf-8', errors='replace')
    if not answer.startswith('.'):
        raise RuntimeError(f'{getattr(function, "__name__", function)}: the checking '
                           f'process ended without an answer')
    return answer[1:]


class ForkedProcess:
    """A node executable's ``main()`` run in a forked child (the subset of
    :class:`subprocess.Popen` that the launcher uses: ``pid``, ``returncode``,
    :meth:`poll`, :meth:`wait`, :meth:`send_signal`).

    Parameters
    ----------
    entry : str
        ``'module:function'``, the console script's target, imported in the child (a node
        module imports rclpy, whose tracing library starts two threads when it loads:
        this process must not have loaded it before the last fork).
    argv : list of str
        The child's ``sys.argv`` (the executable's path first, then its arguments).
    env : mapping
        The child's whole environment.
    stdout, stderr : int
        File descriptors the child writes to.
    cwd : str, optional
        The child's working directory.
    """

    def __init__(self, entry: str, argv: Sequence[str], env: Mapping[str, str],
                 stdout: int, stderr: int, cwd: str | None = None):
        self.args = list(argv)
        self.returncode: int | None = None
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()               # or the child writes the parent's buffer again
            except (AttributeError, ValueError, OSError):
                pass
        gc.freeze()                          # the parent's objects stay shared pages
        try:
            pid = os.fork()
        except OSError:
            gc.unfreeze()
            raise
        if pid == 0:                         # the child: never returns
            _child(entry, self.args, dict(env), stdout, stderr, cwd)
        gc.unfreeze()
        self.pid = pid

    def poll(self) -> int | None:
        """The exit code (negative: the signal that ended it) once reaped, else None."""
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:        # reaped elsewhere: as Popen does
                self.returncode = 0
            else:
                if pid == self.pid:
                    self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the exit (at most ``timeout`` s: then :class:`subprocess.TimeoutExpired`)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        delay = 0.0005
        while self.poll() is None:
            if deadline is not None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise subprocess.TimeoutExpired(self.args, timeout)
                delay = min(delay, remaining)
            time.sleep(delay)
            delay = min(delay * 2, 0.05)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` unless it was reaped (its PID may be someone else's by then)."""
        if self.poll() is None:
            os.kill(self.pid, sig)


def _child(entry: str, argv: list[str], env: dict[str, str], stdout: int, stderr: int,
           cwd: str | None) -> None:
    """The forked child: become the executable's process, import and call its entry
    point, ``_exit``."""
    try:
        os.setsid()
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.close(devnull)
        os.dup2(stdout, 1)
        os.dup2(stderr, 2)
        if cwd is not None:
            os.chdir(cwd)
        os.environ.clear()
        os.environ.update(env)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for sig in (signal.SIGTERM, signal.SIGCHLD, signal.SIGHUP):
            signal.signal(sig, signal.SIG_DFL)
        sys.argv = list(argv)
        try:
            ctypes.CDLL(None).prctl(_PR_SET_NAME,
                                    os.path.basename(argv[0]).encode()[:15], 0, 0, 0)
        except (OSError, AttributeError):
            pass
        try:
            result = _load(entry)()
        except SystemExit as exc:
            result = exc.code
        if result is None:
            code = 0
        elif isinstance(result, int):
            code = result
        else:                                # sys.exit('message'): printed, exit 1
            print(result, file=sys.stderr)
            code = 1
    except KeyboardInterrupt:
        code = 130
    except BaseException:  # noqa: BLE001 - the child must end here, whatever happened
        traceback.print_exc()
        code = 1
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (AttributeError, ValueError, OSError):
                pass
        os._exit(code & 0xFF if code >= 0 else 1)
