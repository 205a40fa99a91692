"""Start ROS 2 node executables as separate processes and stop them cleanly (no rclpy).

``ros2 launch`` is not installable from PyPI, so tests, ``piezo-force bringup`` and the
benchmarks start the package's nodes with this module instead. It finds an executable the
way ``ros2 run`` does (``<prefix>/lib/<package>/<exe>`` from the ament index), gives every
process the same ``ROS_DOMAIN_ID`` and ``ROS_LOG_DIR``, writes its stdout/stderr to log
files, and on :meth:`Launcher.stop` (or leaving the ``with`` block, also on an exception
or Ctrl-C) ends every process it started: SIGINT, a bounded wait, then SIGTERM and SIGKILL
to the process groups of the PIDs it started, then removes the Fast DDS shared-memory files
that those processes leaked (a node killed with SIGKILL cannot remove its own).

Example
-------
>>> with DomainLease() as domain, Launcher(domain_id=domain.id, log_dir='log') as launch:
...     node = launch.start('cantilever', params_file='config/cantilever.yaml',
...                         namespace='/gripper1', parameters={'clock_mode': 'lockstep'})
...     ...                       # talk to it
...     report = launch.stop()    # SIGINT, wait, escalate; exit codes per node
...     assert report.ok, report.summary()

:func:`allocate_domain_id` / :class:`DomainLease` give each test its own domain, unique
across concurrent processes on this machine (a lock file per domain id).
"""
from __future__ import annotations

import atexit
import contextlib
import errno
import fcntl
import json
import os
import re
import signal
import subprocess
import tempfile
import threading
import time
import weakref
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from ..contract import NO_FORK_ENV, PARENT_PID_ENV
from ..errors import InputError
from ..fastdds import clean_shm, domain_in_use, leftover_candidates, shm_owned_by
from .forked import ForkedProcess, can_fork, entry_point

__all__ = ['PACKAGE', 'BOOTSTRAP_ENV', 'VALID_DOMAIN_IDS', 'find_executable',
           'ros_arguments', 'child_environment', 'DomainLease', 'allocate_domain_id',
           'ManagedProcess', 'ProcessResult', 'LaunchReport', 'Launcher', 'NodeCrashed',
           'LaunchError', 'pid_alive']

PACKAGE = 'piezo_force_control'
#: Set by the pip ROS wheels after they re-exec Python with LD_LIBRARY_PATH; a child that
#: inherits it skips its own bootstrap, which breaks it in any other venv.
BOOTSTRAP_ENV = '_ROS_WHEELS_BOOTSTRAP_COMPLETE'
#: Domain ids whose RTPS ports fit below 65535 with several participants per host (Linux).
VALID_DOMAIN_IDS = tuple(range(0, 102)) + tuple(range(215, 233))

_DOMAIN_LOCK_DIR = os.path.join(tempfile.gettempdir(), 'piezo_force_control-domains')


class LaunchError(RuntimeError):
    """A process could not be started or stopped."""


class NodeCrashed(RuntimeError):
    """A started process exited while it was expected to run (see :meth:`Launcher.check`)."""

    def __init__(self, results: Sequence['ProcessResult']):
        self.results = list(results)
        super().__init__('; '.join(result.describe() for result in self.results))


# --- finding executables, building command lines -------------------------------------

def find_executable(executable: str, package: str = PACKAGE) -> str:
    """The path ``ros2 run PACKAGE EXECUTABLE`` would run: ``<prefix>/lib/<package>/<exe>``.

    The prefix comes from the ament index (``AMENT_PREFIX_PATH``, set by sourcing
    ``install/setup.sh``, as ``make test`` does).

    Raises
    ------
    InputError
        The package is not in the ament index, or has no such executable.
    """
    try:
        from ament_index_python.packages import (PackageNotFoundError,
                                                 get_package_prefix)
    except ImportError:  # pragma: no cover - ament_index_python is a pinned dependency
        raise InputError('ament_index_python is not installed: run `make setup`') from None
    try:
        prefix = get_package_prefix(package)
    except (PackageNotFoundError, ValueError, KeyError):
        raise InputError(f'{package}: package not found in the ament index '
                         f'(AMENT_PREFIX_PATH): build it (`make build`) and source '
                         f'install/setup.sh') from None
    path = os.path.join(prefix, 'lib', package, executable)
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        directory = os.path.join(prefix, 'lib', package)
        found = sorted(os.listdir(directory)) if os.path.isdir(directory) else []
        raise InputError(f'{package}: no executable "{executable}" in {directory} '
                         f'(has: {", ".join(found) or "nothing"}); is it in setup.py\'s '
                         f'console_scripts and rebuilt with `make build`?')
    return path


def _param_literal(value: Any) -> str:
    """A parameter value as the YAML literal that ``-p name:=value`` expects."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)          # quoted: "1.0" stays a string
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_param_literal(v) for v in value) + ']'
    raise InputError(f'parameter value {value!r}: expected bool, int, float, str or list')


def ros_arguments(*, node_name: str | None = None, namespace: str | None = None,
                  params_file: str | os.PathLike | Iterable[str | os.PathLike] | None = None,
                  parameters: Mapping[str, Any] | None = None,
                  remappings: Mapping[str, str] | None = None,
                  extra: Sequence[str] = ()) -> list[str]:
    """``--ros-args`` for a node: remaps, params files, then ``-p`` overrides (which win).

    Parameters
    ----------
    node_name : str, optional
        Renames the node (``-r __node:=NAME``).
    namespace : str, optional
        Pushes the node and its relative topics into ``namespace`` (``-r __ns:=/ns``).
    params_file : path or list of paths, optional
        ``--params-file`` arguments, applied in order.
    parameters : dict, optional
        ``-p name:=value`` overrides.
    remappings : dict, optional
        Topic remaps ``from:=to``.
    extra : sequence of str
        Further ROS arguments, appended verbatim (e.g. ``--log-level debug``).
    """
    args: list[str] = []
    if node_name:
        args += ['-r', f'__node:={node_name}']
    if namespace:
        ns = namespace if namespace.startswith('/') else '/' + namespace
        args += ['-r', f'__ns:={ns.rstrip("/") or "/"}']
    for source, target in (remappings or {}).items():
        args += ['-r', f'{source}:={target}']
    if params_file is not None:
        files = [params_file] if isinstance(params_file, (str, os.PathLike)) else params_file
        for path in files:
            path = os.fspath(path)
            if not os.path.isfile(path):
                raise InputError(f'{path}: params file not found')
            args += ['--params-file', os.path.abspath(path)]
    for name, value in (parameters or {}).items():
        args += ['-p', f'{name}:={_param_literal(value)}']
    args += list(extra)
    return ['--ros-args', *args] if args else []


def child_environment(base: Mapping[str, str] | None = None, *, domain_id: int | None = None,
                      log_dir: str | os.PathLike | None = None,
                      overrides: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment for a node process: ``base`` (default ``os.environ``) without the
    wheels' bootstrap marker, with ``ROS_DOMAIN_ID``, ``ROS_LOG_DIR``, unbuffered Python
    output and no colour codes in the log files."""
    env = dict(os.environ if base is None else base)
    env.pop(BOOTSTRAP_ENV, None)
    env.setdefault('PYTHONUNBUFFERED', '1')
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(int(domain_id))
    if log_dir is not None:
        env['ROS_LOG_DIR'] = os.fspath(log_dir)
    env.update(overrides or {})
    return env


# --- domain ids --------------------------------------------------------------------

_domain_counter = 0
_domain_counter_lock = threading.Lock()


class DomainLease:
    """A ``ROS_DOMAIN_ID`` held for this process until :meth:`release`.

    The id is unique among all processes on this machine that use this class: each id
    has a lock file (``flock``), which the kernel releases even if the holder is killed.
    Ids in use by participants that do not use this class are skipped when their Fast DDS
    shared-memory port files show them. Domain 0 (everybody's default) is never chosen.
    """

    def __init__(self, candidates: Sequence[int] = VALID_DOMAIN_IDS[1:]):
        global _domain_counter
        with _domain_counter_lock:
            _domain_counter += 1
            offset = (os.getpid() * 7919 + _domain_counter * 13) % len(candidates)
        os.makedirs(_DOMAIN_LOCK_DIR, exist_ok=True)
        order = list(candidates[offset:]) + list(candidates[:offset])
        for check_busy in (True, False):
            for domain_id in order:
                if check_busy and domain_in_use(domain_id):
                    continue
                fd = self._try_lock(domain_id)
                if fd is not None:
                    self.id = domain_id
                    self._fd: int | None = fd
                    return
        raise LaunchError(f'no free ROS_DOMAIN_ID among {len(candidates)} candidates '
                          f'(locks in {_DOMAIN_LOCK_DIR})')

    @staticmethod
    def _try_lock(domain_id: int) -> int | None:
        path = os.path.join(_DOMAIN_LOCK_DIR, f'{domain_id}.lock')
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                return None
            raise
        os.ftruncate(fd, 0)
        os.write(fd, f'{os.getpid()}\n'.encode())
        return fd

    def release(self) -> None:
        """Give the id back (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> 'DomainLease':
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self):
        self.release()

    def __repr__(self) -> str:
        return f'DomainLease(id={self.id}, held={self._fd is not None})'


def allocate_domain_id() -> DomainLease:
    """A :class:`DomainLease` (its ``.id`` is the ``ROS_DOMAIN_ID``); release it when done."""
    return DomainLease()


# --- shared memory -----------------------------------------------------------------

_ERROR_RE = re.compile(r'Error|Exception|error:|\[(ERROR|FATAL)\]|Segmentation fault|Aborted')


def pid_alive(pid: int) -> bool:
    """True if a process with this PID exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii', errors='replace') as stat:
            state = stat.read().rsplit(')', 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in ('Z', 'X')


# --- processes ---------------------------------------------------------------------

@dataclass
class ProcessResult:
    """How one started process ended."""

    name: str
    pid: int
    returncode: int | None
    #: the last signal the launcher had to send (None: it exited by itself)
    stopped_with: str | None
    stderr_tail: list[str] = field(default_factory=list)
    stderr_path: str = ''

    @property
    def ok(self) -> bool:
        """Exited with code 0."""
        return self.returncode == 0

    def describe(self) -> str:
        """One line: name, pid, exit code or signal, and the last stderr line."""
        if self.returncode is None:
            how = 'still running'
        elif self.returncode < 0:
            try:
                how = f'killed by {signal.Signals(-self.returncode).name}'
            except ValueError:
                how = f'killed by signal {-self.returncode}'
        else:
            how = f'exit code {self.returncode}'
        text = f'{self.name} (pid {self.pid}): {how}'
        if self.stopped_with:
            text += f' after {self.stopped_with}'
        if not self.ok and self.stderr_tail:
            text += f'; stderr: {self.error_line()}'
        return text

    def error_line(self) -> str:
        """The last stderr line that looks like an error (else the last line)."""
        for line in reversed(self.stderr_tail):
            if _ERROR_RE.search(line):
                return line.strip()
        return self.stderr_tail[-1].strip() if self.stderr_tail else ''


@dataclass
class LaunchReport:
    """Results of :meth:`Launcher.stop`: one :class:`ProcessResult` per started process."""

    results: list[ProcessResult]
    shm_removed: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every process exited with code 0."""
        return all(result.ok for result in self.results)

    @property
    def returncodes(self) -> dict[str, int | None]:
        return {result.name: result.returncode for result in self.results}

    def failures(self) -> list[ProcessResult]:
        return [result for result in self.results if not result.ok]

    def summary(self) -> str:
        """Several lines: one per process, the failed ones with their last stderr lines."""
        lines = [result.describe() for result in self.results]
        for result in self.failures():
            if result.stderr_tail:
                lines.append(f'--- last stderr lines of {result.name} ({result.stderr_path}):')
                lines.extend('    ' + line.rstrip() for line in result.stderr_tail)
        if self.shm_removed:
            lines.append(f'removed {len(self.shm_removed)} leaked shared-memory files')
        return '\n'.join(lines)


def _tail(path: str, lines: int) -> list[str]:
    try:
        with open(path, 'rb') as stream:
            stream.seek(0, os.SEEK_END)
            size = stream.tell()
            stream.seek(max(0, size - 64 * 1024))
            data = stream.read().decode('utf-8', errors='replace')
    except OSError:
        return []
    return [line for line in data.splitlines() if line.strip()][-lines:]


class ManagedProcess:
    """One process started by a :class:`Launcher` (its own session and process group)."""

    def __init__(self, name: str, argv: list[str], env: Mapping[str, str], log_dir: str,
                 cwd: str | None = None, entry: str | None = None):
        self.name = name
        self.argv = list(argv)
        #: started by forking this process and calling ``entry`` (see :mod:`.forked`)
        self.forked = entry is not None
        self.stdout_path = os.path.join(log_dir, f'{name}.stdout.log')
        self.stderr_path = os.path.join(log_dir, f'{name}.stderr.log')
        self.stop_requested = False
        self.stopped_with: str | None = None
        self._shm_files: set[str] = set()
        with open(self.stdout_path, 'wb') as out, open(self.stderr_path, 'wb') as err:
            try:
                if entry is not None:
                    self.popen = ForkedProcess(entry, self.argv, env, out.fileno(),
                                               err.fileno(), cwd)
                else:
                    self.popen = subprocess.Popen(
                        self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                        env=dict(env), cwd=cwd, start_new_session=True, close_fds=True)
            except OSError as exc:
                raise LaunchError(f'{name}: cannot start {self.argv[0]}: '
                                  f'{exc.strerror}') from None
        self.pid = self.popen.pid
        self.pgid = self.pid             # start_new_session: the child leads its group
        self.started_at = time.monotonic()

    @property
    def returncode(self) -> int | None:
        return self.popen.returncode

    @property
    def shm_files(self) -> set[str]:
        """The Fast DDS shared-memory files it owned (see
        :func:`~piezo_force_control.fastdds.shm_owned_by`): noted by the launcher's
        watcher while it runs, and looked up afresh when read while it runs."""
        if self.popen.poll() is None:
            self.note_shm(shm_owned_by([self.pid])[self.pid])
        return self._shm_files

    def note_shm(self, names: set[str]) -> None:
        self._shm_files |= names

    def poll(self) -> int | None:
        """The exit code, or None while it runs (its SHM files are noted by the
        launcher's watcher, every 0.25 s: a scan here cost bringup's watch loop, which
        polls every 20 ms, 5 % of a core beside the lockstep)."""
        return self.popen.poll()

    def alive(self) -> bool:
        return self.poll() is None

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait up to ``timeout`` s; the exit code, or None if it still runs."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` to the process (not yet reaped, so its PID cannot be reused)."""
        if self.popen.returncode is None:
            try:
                self.popen.send_signal(sig)
            except ProcessLookupError:
                pass

    def signal_group(self, sig: int) -> bool:
        """Send ``sig`` to the process group; False if the group has no member left."""
        try:
            os.killpg(self.pgid, sig)
            return True
        except (ProcessLookupError, PermissionError):
            return False

    def group_alive(self) -> bool:
        return self.signal_group(0)

    def stderr_tail(self, lines: int = 20) -> list[str]:
        """The last non-empty lines of its stderr log."""
        return _tail(self.stderr_path, lines)

    def stdout_tail(self, lines: int = 20) -> list[str]:
        return _tail(self.stdout_path, lines)

    def output(self) -> str:
        """Its stdout and stderr logs so far, concatenated."""
        text = []
        for path in (self.stdout_path, self.stderr_path):
            try:
                with open(path, encoding='utf-8', errors='replace') as stream:
                    text.append(stream.read())
            except OSError:
                pass
        return ''.join(text)

    def wait_for_output(self, pattern: str, timeout: float) -> re.Match | None:
        """Wait (bounded) until ``pattern`` (a regex) appears in its stdout or stderr; the
        match, or None on timeout or when the process exited without printing it."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            match = regex.search(self.output())
            if match:
                return match
            if self.poll() is not None or time.monotonic() >= deadline:
                return regex.search(self.output())
            time.sleep(0.02)

    def result(self, tail_lines: int = 20) -> ProcessResult:
        return ProcessResult(self.name, self.pid, self.popen.returncode, self.stopped_with,
                             self.stderr_tail(tail_lines), self.stderr_path)

    def __repr__(self) -> str:
        return f'ManagedProcess({self.name!r}, pid={self.pid}, returncode={self.returncode})'


_LIVE_LAUNCHERS: 'weakref.WeakSet[Launcher]' = weakref.WeakSet()


@atexit.register
def _stop_all_at_exit() -> None:
    for launcher in list(_LIVE_LAUNCHERS):
        try:
            launcher.stop(timeout=2.0)
        except Exception:  # noqa: BLE001 - best effort at interpreter exit
            pass


class Launcher:
    """Starts node executables as processes in one ROS domain and stops all of them.

    Parameters
    ----------
    domain_id : int, optional
        ``ROS_DOMAIN_ID`` of every child (default: ``env``'s, else the parent's).
    log_dir : path, optional
        stdout/stderr logs (``<name>.stdout.log``, ``<name>.stderr.log``) and the
        children's ``ROS_LOG_DIR``; default: a new temporary directory.
    env : dict, optional
        Base environment of the children (default ``os.environ``); the wheels' bootstrap
        marker is removed from it.
    package : str
        Package whose executables :meth:`start` runs.
    stop_timeout : float
        Seconds :meth:`stop` waits after SIGINT before it sends SIGTERM, and again before
        SIGKILL.

    Starting, it removes the Fast DDS files of its domain that an earlier, killed launch
    left (see :func:`~piezo_force_control.fastdds.clean_shm`: only files no live process
    locks or maps).
    """

    def __init__(self, *, domain_id: int | None = None, log_dir: str | os.PathLike | None = None,
                 env: Mapping[str, str] | None = None, package: str = PACKAGE,
                 stop_timeout: float = 5.0):
        base = dict(os.environ if env is None else env)
        if log_dir is None:
            log_dir = tempfile.mkdtemp(prefix='pfc-launch-')
        self.log_dir = os.path.abspath(os.fspath(log_dir))
        os.makedirs(self.log_dir, exist_ok=True)
        if domain_id is None:
            domain_id = int(base.get('ROS_DOMAIN_ID', os.environ.get('ROS_DOMAIN_ID', '0')))
        self.domain_id = int(domain_id)
        self.env = child_environment(base, domain_id=self.domain_id,
                                     log_dir=base.get('ROS_LOG_DIR', self.log_dir),
                                     overrides={PARENT_PID_ENV: str(os.getpid())})
        self.package = package
        self.stop_timeout = float(stop_timeout)
        self.processes: list[ManagedProcess] = []
        #: leaked shared-memory files removed so far: first what earlier, killed launches
        #: left (a launcher killed with SIGKILL cannot remove its own files, and its nodes
        #: still map them while they exit): every Fast DDS file that no live process locks
        #: or maps and that is older than 1 s, whatever its domain (its owner is dead and
        #: nobody writes to it)
        self.shm_removed: list[str] = clean_shm(self.domain_id, leftover_candidates(),
                                                min_age=1.0)
        self._names: dict[str, int] = {}
        self._forking = False
        self._report: LaunchReport | None = None
        self._lock = threading.RLock()
        self._done = threading.Event()
        self._watcher: threading.Thread | None = None
        _LIVE_LAUNCHERS.add(self)

    def _watch(self) -> None:
        """Note the SHM files each live child maps (a crashed child cannot say later)."""
        while not self._done.wait(0.25):
            self._note_shm(list(self.processes))

    @staticmethod
    def _note_shm(processes: list[ManagedProcess]) -> None:
        """Add the SHM files each live process of ``processes`` owns now to its record."""
        live = [p for p in processes if p.popen.returncode is None]
        owned = shm_owned_by(p.pid for p in live)
        for process in live:
            process.note_shm(owned.get(process.pid, set()))

    # starting ---------------------------------------------------------------------
    def _unique(self, name: str) -> str:
        count = self._names.get(name, 0)
        self._names[name] = count + 1
        return name if count == 0 else f'{name}-{count}'

    def start(self, executable: str, *, name: str | None = None, node_name: str | None = None,
              namespace: str | None = None,
              params_file: str | os.PathLike | Iterable[str | os.PathLike] | None = None,
              parameters: Mapping[str, Any] | None = None,
              remappings: Mapping[str, str] | None = None,
              arguments: Sequence[str] = (), ros_args: Sequence[str] = (),
              env: Mapping[str, str] | None = None) -> ManagedProcess:
        """Start ``executable`` of the package as ``ros2 run`` would, with ROS arguments.

        ``name`` names the log files (default: the executable, made unique). See
        :func:`ros_arguments` for the ROS arguments; ``env`` adds environment variables.
        """
        path = find_executable(executable, self.package)
        argv = [path, *arguments, *ros_arguments(
            node_name=node_name, namespace=namespace, params_file=params_file,
            parameters=parameters, remappings=remappings, extra=ros_args)]
        entry = entry_point(executable, self.package) if self.will_fork else None
        return self.start_command(argv, name=name or executable, env=env, entry=entry)

    def start_command(self, argv: Sequence[str], *, name: str,
                      env: Mapping[str, str] | None = None,
                      cwd: str | None = None, entry: str | None = None) -> ManagedProcess:
        """Start any command (e.g. ``[sys.executable, '-m', ...]``) under this launcher;
        with ``entry`` (``'module:function'``, the command's own entry point) by forking
        this process and calling it (:mod:`.forked`), ``argv`` then only its ``sys.argv``."""
        with self._lock:
            if self._report is not None:
                raise LaunchError('launcher already stopped')
            child_env = dict(self.env)
            child_env.update(env or {})
            child_env.pop(BOOTSTRAP_ENV, None)
            process = ManagedProcess(self._unique(name), list(argv), child_env,
                                     self.log_dir, cwd, entry=entry)
            self.processes.append(process)
            if not self._forking:
                self._start_watcher()
            return process

    @contextlib.contextmanager
    def forking(self):
        """Within this block :meth:`start` forks this process for each package executable
        that has an entry point, while the process has one thread (:mod:`.forked`: the
        child starts with this process's imports, 0.9-1.1 s of CPU less per node), and
        execs it otherwise. The launcher's own watcher thread starts when the block ends
        (a thread would forbid the next fork). ``PIEZO_FORCE_NO_FORK=1`` in the
        environment (:data:`~piezo_force_control.contract.NO_FORK_ENV`) switches it off."""
        with self._lock:
            self._forking = os.environ.get(NO_FORK_ENV, '').strip() not in ('1', 'true')
        try:
            yield self
        finally:
            with self._lock:
                self._forking = False
                if self.processes:
                    self._start_watcher()

    @property
    def will_fork(self) -> bool:
        """:meth:`start` forks the next package executable (in :meth:`forking`, while
        this process has one thread)."""
        return self._forking and can_fork()

    def _start_watcher(self) -> None:
        if self._watcher is None:
            self._watcher = threading.Thread(target=self._watch, daemon=True,
                                             name='launcher-shm-watch')
            self._watcher.start()

    # watching ---------------------------------------------------------------------
    def exited(self) -> list[ProcessResult]:
        """Processes that exited although nobody asked them to stop."""
        return [p.result() for p in self.processes
                if p.poll() is not None and not p.stop_requested]

    def check(self) -> None:
        """Raise :class:`NodeCrashed` if a process exited without being asked to stop
        (with its exit code and last stderr lines)."""
        crashed = self.exited()
        if crashed:
            raise NodeCrashed(crashed)

    def wait_for_exit(self, process: ManagedProcess, timeout: float) -> int | None:
        """Wait (bounded) for ``process`` to exit by itself; its exit code or None."""
        code = process.wait(timeout)
        if code is not None:
            process.stop_requested = True  # an expected exit: not a crash
        return code

    # stopping ---------------------------------------------------------------------
    def stop_process(self, process: ManagedProcess, timeout: float | None = None) -> ProcessResult:
        """Stop one process (SIGINT, wait, SIGTERM, wait, SIGKILL) and its group, and
        remove the shared-memory files it leaked."""
        return self.stop_processes([process], timeout)[0]

    def stop_processes(self, processes: list[ManagedProcess],
                       timeout: float | None = None) -> list[ProcessResult]:
        """:meth:`stop_process` for several at once: each signal goes to all of them
        before any wait (their shut-downs overlap)."""
        with self._lock:
            try:
                self._stop(list(processes), self.stop_timeout if timeout is None else timeout)
            finally:
                for process in processes:
                    self.shm_removed += clean_shm(None, process.shm_files, min_age=0.0)
        return [process.result() for process in processes]

    def _stop(self, processes: list[ManagedProcess], timeout: float) -> None:
        self._note_shm(processes)        # what came since the watcher's last look
        for process in processes:
            process.stop_requested = True
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
                process.stopped_with = 'SIGINT'
        for sig, wait in ((signal.SIGTERM, timeout), (signal.SIGKILL, timeout),
                          (None, timeout)):
            deadline = time.monotonic() + wait
            for process in processes:
                process.wait(max(0.0, deadline - time.monotonic()))
            running = [p for p in processes if p.popen.poll() is None]
            if not running or sig is None:
                break
            for process in running:
                process.signal_group(sig)
                process.stopped_with = sig.name
        for process in processes:
            # Whatever the leader left in its group (grandchildren) goes too.
            if process.group_alive():
                process.signal_group(signal.SIGKILL)
                deadline = time.monotonic() + timeout
                while process.group_alive() and time.monotonic() < deadline:
                    time.sleep(0.01)
            if process.popen.poll() is None:
                raise LaunchError(f'{process.name} (pid {process.pid}) survived SIGKILL')

    def stop(self, timeout: float | None = None) -> LaunchReport:
        """Stop every started process, clean leaked shared memory, report exit codes.

        Idempotent: a second call returns the first report.
        """
        with self._lock:
            if self._report is not None:
                return self._report
            timeout = self.stop_timeout if timeout is None else timeout
            try:
                self._stop(self.processes, timeout)
            finally:
                self._done.set()
                if self._watcher is not None:
                    self._watcher.join(timeout=1.0)
                segments = set().union(*(p.shm_files for p in self.processes))
                self.shm_removed += clean_shm(self.domain_id, segments, min_age=0.0)
                self._report = LaunchReport([p.result() for p in self.processes],
                                            self.shm_removed)
                _LIVE_LAUNCHERS.discard(self)
            return self._report

    @property
    def pids(self) -> list[int]:
        return [process.pid for process in self.processes]

    def __enter__(self) -> 'Launcher':
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()
