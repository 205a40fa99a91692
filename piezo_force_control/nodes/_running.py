"""Running a node: the executor, the ``main()`` of a node executable, its stop, its
/diagnostics status, and bounded waits on the graph.

- :func:`run_node` / :func:`run_nodes`: EventsExecutor (SingleThreadedExecutor if
  unavailable); SIGINT/SIGTERM end it cleanly with exit code 0; a node may end itself with
  :func:`request_shutdown`; a node started by the launcher stops when the launcher is gone
  (:data:`~piezo_force_control.contract.PARENT_PID_ENV`), and then removes the Fast DDS
  shared-memory files the dead launcher can no longer remove (its own participant's, which
  the nodes map as readers, and the domain's port files), once nobody alive maps them.
- :func:`diagnostics_array`, :func:`publish_final_diagnostics`: the nodes' status.
- :func:`close_executor`: detach, shut down, destroy, in the order that cannot hang.
- :func:`wait_for_matched`, :func:`spin_until`, :func:`spin_rounds`: bounded waits, for
  nodes, bringup, tests and benchmarks.
"""
from __future__ import annotations

import os
import select
import signal
import sys
import threading
import time
import traceback
from typing import Any, Callable, Iterable, Mapping, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.task import Future

from ..contract import EXECUTOR_ENV, PARENT_PID_ENV
from ..errors import InputError, one_line
from ..fastdds import clean_shm, domain_shm_ports, shm_files_of
from ..params import check_ros_params_files

__all__ = ['EXECUTOR_ENV', 'make_executor', 'run_node', 'run_nodes',
           'request_shutdown', 'diagnostics_array', 'publish_final_diagnostics',
           'close_executor', 'wait_for_matched', 'spin_until', 'spin_rounds']


# --- executors ---------------------------------------------------------------------

def make_executor(kind: str | None = None, context: rclpy.Context | None = None):
    """``rclpy.experimental.EventsExecutor`` (``kind='events'``, ~6 µs per callback here)
    or ``SingleThreadedExecutor`` (``'single'``, ~80 µs); default from
    ``$PIEZO_FORCE_EXECUTOR``, else events, falling back to single if unavailable."""
    kind = (kind or os.environ.get(EXECUTOR_ENV) or 'events').strip().lower()
    if kind == 'events':
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            kind = 'single'
        else:
            return EventsExecutor(context=context)
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    raise InputError(f'{EXECUTOR_ENV}: must be one of events, single, got {kind!r}')


# --- diagnostics -------------------------------------------------------------------

def diagnostics_array(name: str, hardware_id: str, counters: Mapping[str, Any],
                      trouble: Iterable[str], ok_message: str, stamp_ns: int):
    """A diagnostic_msgs/DiagnosticArray of one status: WARN naming the non-zero
    ``trouble`` counters, else OK with ``ok_message``; every counter as a key/value;
    stamped ``stamp_ns`` (sim time in lockstep)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    status = DiagnosticStatus()
    status.name = name
    status.hardware_id = hardware_id
    trouble = [k for k in trouble if counters[k]]
    if trouble:
        status.level = DiagnosticStatus.WARN
        status.message = ', '.join(f'{k} {counters[k]}' for k in trouble)
    else:
        status.level = DiagnosticStatus.OK
        status.message = ok_message
    status.values = [KeyValue(key=k, value=str(v)) for k, v in counters.items()]
    array = DiagnosticArray()
    array.header.stamp.sec, array.header.stamp.nanosec = divmod(int(stamp_ns),
                                                                 1_000_000_000)
    array.status = [status]
    return array


def publish_final_diagnostics(node: Node, timeout: float = 2.0) -> None:
    """``node.publish_diagnostics()`` and wait (bounded) until every reader acknowledged
    it: the last status is delivered before the process exits.

    "All acknowledged" holds at once for a reader not matched yet: launched by bringup
    (``PARENT_PID_ENV`` set), first wait (within the same bound) until a reader is matched
    at all (a 0.3 s run ended before this node's writer had matched anyone). That the
    reader is bringup's probe (a run once ended with the recorder matched and the probe
    not) is the lockstep's start condition: bringup gives the cantilever and the finger
    ``start_diagnostics_subscribers`` (the probe, a recorder)."""
    from rclpy.duration import Duration
    deadline = time.monotonic() + timeout
    if os.environ.get(PARENT_PID_ENV):
        while node.diagnostics_pub.get_subscription_count() < 1 and \
                time.monotonic() < deadline:
            time.sleep(0.01)
    node.publish_diagnostics()
    node.diagnostics_pub.wait_for_all_acked(
        timeout=Duration(seconds=max(0.1, deadline - time.monotonic())))


def close_executor(executor, nodes: Iterable[Node] = ()) -> None:
    """Detach ``nodes`` from ``executor``, shut it down, then destroy the nodes.

    The order matters: destroying a node still added to a shut-down EventsExecutor can
    spin forever in ``destroy_when_not_in_use`` (rclpy 7.1.6: a benchmark burned a core
    for 10 min in it). Errors of an already closed executor or node are ignored.
    """
    nodes = list(nodes)
    for node in nodes:
        try:
            executor.remove_node(node)
        except Exception:  # noqa: BLE001 - not added, or the executor is gone
            pass
    try:
        executor.shutdown()
    except Exception:  # noqa: BLE001
        pass
    for node in nodes:
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001
            pass


# --- running nodes -----------------------------------------------------------------

class _Stopper:
    """Ends the spin of :func:`run_nodes`: on SIGINT/SIGTERM, on request, or when the
    launcher that started us is gone. Signals are read from a wakeup pipe by a thread,
    because the EventsExecutor spins in C++ and never lets a Python signal handler run."""

    def __init__(self, executor, parent_pid: int | None):
        self.executor = executor
        self.future = Future()
        self.exit_code = 0
        self.reason = ''
        self._lock = threading.RLock()
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)
        self._previous = {}
        self._parent_pid = parent_pid
        self._closed = False
        self.parent_gone = False
        self.current = Future()
        self.round = 5.0                # s, longest spin before the loop looks again

    def install(self) -> None:
        self._previous_wakeup = signal.set_wakeup_fd(self._write_fd, warn_on_full_buffer=False)
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._on_signal_in_python)
        threading.Thread(target=self._watch, name='node-stopper', daemon=True).start()

    @staticmethod
    def _on_signal_in_python(signum, frame) -> None:
        """Nothing to do: Python's C handler has already written ``signum`` to the
        wakeup pipe, which :meth:`_watch` reads (a Python handler must be set for that)."""

    def _watch(self) -> None:
        while not self._closed:
            try:
                ready, _, _ = select.select([self._read_fd], [], [], 0.5)
            except (OSError, ValueError):
                return
            if ready:
                try:
                    data = os.read(self._read_fd, 64)
                except OSError:
                    return
                for signum in data:
                    if signum in (signal.SIGINT, signal.SIGTERM):
                        self.request(0, f'received {signal.Signals(signum).name}')
            elif self._parent_pid is not None and os.getppid() != self._parent_pid:
                self.parent_gone = True
                self.request(0, f'launcher (pid {self._parent_pid}) is gone')

    def spin(self, context) -> None:
        """Spin until a stop is requested or the context is shut down.

        Every spin has a finite timeout: in the rclpy 7.1.6 wheels ``EventsExecutor.spin()``
        and ``spin_once()`` without a timeout process no callbacks and burn a core. Each
        round spins on a fresh future (one done-callback each), which :meth:`request`
        completes to end the round at once.
        """
        while not self.future.done() and (context is None or context.ok()):
            self.current = Future()
            if self.future.done():      # a request that came before ``current`` was set
                break
            self.executor.spin_until_future_complete(self.current, timeout_sec=self.round)

    def _wake(self) -> None:
        try:
            self.executor.wake()
        except Exception:  # noqa: BLE001 - executor already shut down
            pass

    def request(self, exit_code: int = 0, reason: str = '') -> None:
        with self._lock:
            if self.future.done():
                return
            self.exit_code = int(exit_code)
            self.reason = reason
            self.future.set_result(exit_code)
        current = self.current
        if not current.done():
            current.set_result(exit_code)   # ends the running spin round now
        self._wake()

    def uninstall(self) -> None:
        self._closed = True
        for sig, handler in self._previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        try:
            signal.set_wakeup_fd(self._previous_wakeup)
        except (ValueError, AttributeError):
            pass
        for fd in (self._read_fd, self._write_fd):
            try:
                os.close(fd)
            except OSError:
                pass


_STOPPERS: dict[int, _Stopper] = {}


def request_shutdown(node: Node, exit_code: int = 0, reason: str = '') -> None:
    """Let a node end its :func:`run_node` loop (e.g. its ``duration`` has elapsed).

    The node's ``on_shutdown()`` still runs, with the context alive. Outside
    :func:`run_node` (a node created by a test) this shuts the node's context down.
    """
    stopper = _STOPPERS.get(id(node))
    if stopper is not None:
        stopper.request(exit_code, reason)
    else:
        node.context.try_shutdown()


def run_nodes(node_factories: Sequence[Callable[[], Node]], args: list[str] | None = None, *,
              executor: str | None = None) -> int:
    """Create nodes, spin them in one executor until a signal or a request, clean up.

    Returns the process exit code: 0 after SIGINT/SIGTERM or :func:`request_shutdown`
    (or the code it asked for), 2 with a one-line message on stderr when a params file
    of the command line is not one the package reads (a key given twice, see
    :func:`~piezo_force_control.params.check_ros_params_files`) or a factory raises
    :class:`InputError` (bad parameters), 1 with a traceback on any other exception.
    Each node may define ``on_shutdown()``, called after spinning with the context still
    valid (for a final diagnostics message or summary log).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[Node] = []
    exec_ = None
    stopper = None
    code = 0
    crash = ''
    try:
        # rcl takes a key given twice silently (the last wins): read the files as the
        # package does first, so that such a file is refused, naming file and line
        check_ros_params_files(sys.argv if args is None else args)
        exec_ = make_executor(executor)
        parent = os.environ.get(PARENT_PID_ENV)
        stopper = _Stopper(exec_, int(parent) if parent and parent.isdigit() else None)
        stopper.install()
        for factory in node_factories:
            node = factory()
            nodes.append(node)
            _STOPPERS[id(node)] = stopper
            exec_.add_node(node)
        stopper.spin(nodes[0].context if nodes else None)
        code = stopper.exit_code
    except InputError as exc:
        name = os.path.basename(sys.argv[0] or '') or 'node'
        message = one_line(exc)
        if message.startswith(f'{name}: '):
            message = message[len(name) + 2:]
        print(f'{name}: error: {message}', file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except Exception:  # noqa: BLE001 - report the crash, still clean up
        crash = traceback.format_exc()
        code = 1
    finally:
        for node in nodes:
            hook = getattr(node, 'on_shutdown', None)
            if callable(hook) and node.context.ok():
                try:
                    hook()
                except Exception:  # noqa: BLE001
                    traceback.print_exc()
                    code = code or 1
        for node in nodes:
            _STOPPERS.pop(id(node), None)
        if exec_ is not None:
            close_executor(exec_, nodes)
        else:
            for node in nodes:
                try:
                    node.destroy_node()
                except Exception:  # noqa: BLE001
                    pass
        orphan_files = set()
        if stopper is not None and stopper.parent_gone:
            orphan_files = shm_files_of(os.getpid())     # the launcher's, among ours
        if stopper is not None:
            stopper.uninstall()
        rclpy.try_shutdown()
        if orphan_files:
            _sweep_after_launcher(orphan_files)
        if crash:   # last, so that it ends the node's stderr log
            print(crash, file=sys.stderr, end='', flush=True)
    return code


#: s a node orphaned by its launcher waits for its peers to unmap the files it sweeps
SWEEP_S = 3.0


def _sweep_after_launcher(names: set[str]) -> None:
    """After our own shutdown: remove the shm files of ``names`` and the domain's port
    files that no live process locks or maps (a SIGKILLed launcher left them; the last
    node to exit finds them unmapped)."""
    domain = os.environ.get('ROS_DOMAIN_ID', '0') or '0'
    domain_id = int(domain) if domain.isdigit() else None
    ports = {f'fastrtps_port{p}' for p in domain_shm_ports(domain_id)} if domain_id is not None \
        else set()
    deadline = time.monotonic() + SWEEP_S      # the other nodes unmap as they exit
    while True:
        try:
            clean_shm(domain_id, names, min_age=0.0)
            left = (ports | names) & set(os.listdir('/dev/shm'))
        except Exception:  # noqa: BLE001 - best effort, the node is exiting
            return
        if not left or time.monotonic() >= deadline:
            return
        time.sleep(0.1)


def run_node(node_factory: Callable[[], Node], args: list[str] | None = None, *,
             executor: str | None = None) -> int:
    """``main()`` of a node executable: :func:`run_nodes` with one node."""
    return run_nodes([node_factory], args, executor=executor)


# --- graph waits -------------------------------------------------------------------

def wait_for_matched(node: Node, entity: Publisher | Subscription, count: int = 1,
                     timeout: float = 10.0) -> bool:
    """Wait (bounded) until ``entity`` is matched with at least ``count`` peers.

    A publisher counts its subscriptions, a subscription its publishers. The graph is
    updated by the middleware's own threads, so this needs no spinning. Returns whether
    the count was reached within ``timeout`` seconds (discovery takes 2-3 s here).
    """
    if isinstance(entity, Publisher):
        current = entity.get_subscription_count
    elif isinstance(entity, Subscription):
        current = entity.get_publisher_count
    else:
        raise TypeError(f'expected a Publisher or Subscription, got {type(entity).__name__}')
    deadline = time.monotonic() + timeout
    while current() < count:
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def spin_rounds(executor, predicate: Callable[[], bool], timeout: float) -> bool:
    """Spin ``executor`` in 50 ms rounds until ``predicate()`` or ``timeout`` s passed.

    A round spins inside the executor (not one event per Python call, as
    :func:`spin_until`), so a listener keeps up with a 4-10 kHz loop on a loaded machine.
    """
    never = Future()
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() >= deadline:
            return bool(predicate())
        executor.spin_until_future_complete(never, timeout_sec=0.05)
    return True


def spin_until(executor, predicate: Callable[[], bool], timeout: float,
               step: float = 0.05) -> bool:
    """Spin ``executor`` until ``predicate()`` is true or ``timeout`` s passed."""
    deadline = time.monotonic() + timeout
    while not predicate():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return bool(predicate())
        executor.spin_once(timeout_sec=min(step, remaining))
    return True


