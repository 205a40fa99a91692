"""What every node adapter of the package shares (rclpy is imported here, nowhere in core).

- :func:`declare_params`: declare parameters from :class:`~piezo_force_control.params.ParamSpec`
  lists (type, description with the SI unit), validated at start-up (exit 2 on bad input).
- :func:`add_param_validator`: a runtime parameter change goes through a user function that
  validates and applies the whole batch or raises :class:`~piezo_force_control.errors.InputError`;
  a refusal returns ``SetParametersResult(successful=False, reason=...)`` and the node runs on
  with its old values.
- :func:`run_node` / :func:`run_nodes`: the ``main()`` of a node executable: EventsExecutor
  (SingleThreadedExecutor if unavailable), SIGINT/SIGTERM end it cleanly with exit code 0,
  a node may end itself with :func:`request_shutdown`.
- :class:`AdapterParams`, :func:`check_clock_mode`, :func:`diagnostics_array`,
  :func:`publish_final_diagnostics`, :data:`DATA_QOS`: what the lockstep node adapters
  (cantilever, finger) share: their own and their core object's parameters with
  all-or-nothing runtime changes, the clock mode, the /diagnostics status, the data QoS.
- :class:`CdrTemplate` (``pack``, ``packer``), :func:`float64_from_cdr`,
  :func:`force_from_cdr`, :func:`clock_from_cdr`, :func:`wrench_stamped_from_cdr`: the
  hot path on serialized messages (publish and ``raw=True`` subscriptions).
- :func:`close_executor`: detach, shut down, destroy, in the order that cannot hang.
- :func:`wait_for_matched`, :func:`spin_until`, :func:`spin_rounds`, :class:`RemoteParameters`:
  bounded waits on
  the graph and a parameter-service client, for tests, bringup and benchmarks.
"""
from __future__ import annotations

import os
import select
import signal
import struct
import sys
import threading
import time
import traceback
from typing import Any, Callable, Iterable, Mapping, Sequence

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.task import Future

from ..errors import InputError
from ..params import ParamSpec

__all__ = ['EXECUTOR_ENV', 'PARENT_PID_ENV', 'make_executor', 'descriptor_for',
           'declare_params', 'add_param_validator', 'undeclared_overrides', 'run_node',
           'run_nodes', 'request_shutdown', 'wait_for_matched', 'spin_until', 'spin_rounds',
           'RemoteParameters', 'one_line', 'CdrTemplate', 'float64_from_cdr',
           'wrench_stamped_from_cdr', 'force_from_cdr', 'clock_from_cdr', 'DATA_QOS',
           'CLOCK_MODES', 'AdapterParams', 'check_clock_mode', 'diagnostics_array',
           'publish_final_diagnostics', 'close_executor']

#: ``events`` (default) or ``single``: the executor :func:`run_node` uses.
EXECUTOR_ENV = 'PIEZO_FORCE_EXECUTOR'
#: Set by :class:`piezo_force_control.sim.launch.Launcher`: the node stops when that
#: process is gone, so a killed launcher leaves no orphan.
PARENT_PID_ENV = 'PIEZO_FORCE_PARENT_PID'

_TYPES = {
    bool: Parameter.Type.BOOL,
    int: Parameter.Type.INTEGER,
    float: Parameter.Type.DOUBLE,
    str: Parameter.Type.STRING,
    list: Parameter.Type.DOUBLE_ARRAY,
    tuple: Parameter.Type.DOUBLE_ARRAY,
}


def one_line(exc: BaseException) -> str:
    """The first line of an exception's message (InputError messages are one line)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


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


# --- parameters --------------------------------------------------------------------

def descriptor_for(spec: ParamSpec) -> ParameterDescriptor:
    """A ParameterDescriptor for ``spec``: its type, and the description with the unit."""
    kind = _TYPES.get(type(spec.default))
    if kind is Parameter.Type.DOUBLE_ARRAY and spec.default and \
            isinstance(spec.default[0], str):
        kind = Parameter.Type.STRING_ARRAY
    if kind is None:
        raise TypeError(f'{spec.name}: unsupported default type {type(spec.default).__name__}')
    unit = f' [{spec.unit}]' if spec.unit else ''
    return ParameterDescriptor(name=spec.name, type=kind.value,
                               description=f'{spec.description}{unit}')


def _as_double(param: Parameter) -> Parameter:
    """An INTEGER (array) value as DOUBLE (array): YAML ``4000`` for a float parameter."""
    if param.type_ == Parameter.Type.INTEGER:
        return Parameter(param.name, Parameter.Type.DOUBLE, float(param.value))
    if param.type_ == Parameter.Type.INTEGER_ARRAY:
        return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY,
                         [float(v) for v in param.value])
    return param


def undeclared_overrides(node: Node, ignore: Iterable[str] = ('use_sim_time',)) -> list[str]:
    """Names given to the node (params file, ``-p``) that it never declared: typos."""
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    ignored = set(ignore)
    return sorted(name for name in overrides
                  if name not in ignored and not node.has_parameter(name))


def declare_params(node: Node, specs: Sequence[ParamSpec], *, where: str | None = None,
                   unknown: str = 'error', ignore_unknown: Iterable[str] = ()) -> dict[str, Any]:
    """Declare ``specs`` on ``node`` and return the checked start-up values.

    Values come from the params file / ``-p`` overrides, else the spec default; an integer
    given for a float parameter is accepted (YAML ``4000``). Each value is coerced and
    checked with :meth:`ParamSpec.coerce`.

    Parameters
    ----------
    where : str, optional
        Prefix of error messages (default: the node name).
    unknown : {'error', 'warn', 'ignore'}
        What to do with overrides that no spec (and not ``use_sim_time`` or
        ``ignore_unknown``) declares: a misspelt name would otherwise be ignored silently.
        Call this once, after declaring the node's other parameters, or pass their
        names in ``ignore_unknown``.

    Raises
    ------
    InputError
        A bad or (``unknown='error'``) unknown value, one line naming the parameter.
    """
    where = where or node.get_name()
    overrides = getattr(node, '_parameter_overrides', None)
    declarations = []
    for spec in specs:
        descriptor = descriptor_for(spec)
        if overrides is not None and spec.name in overrides:
            # Check the given value against the spec first (our one-line message, not
            # rclpy's type exception), then hand rclpy the value in the declared type.
            given = overrides[spec.name].value
            if hasattr(given, 'tolist'):
                given = given.tolist()
            value = spec.coerce(given, where)
            overrides[spec.name] = Parameter(spec.name, Parameter.Type(descriptor.type),
                                             value)
        default = spec.default
        if isinstance(default, bool) or not isinstance(default, (list, tuple)):
            declarations.append((spec.name, default, descriptor))
        elif default:
            declarations.append((spec.name, spec.coerce(list(default), where), descriptor))
        else:   # an empty list has no ROS type of its own: declare the type only
            declarations.append((spec.name, Parameter.Type.DOUBLE_ARRAY,
                                 ParameterDescriptor(description=descriptor.description)))
    try:
        node.declare_parameters('', declarations)
    except Exception as exc:   # rclpy's InvalidParameterTypeException and friends
        raise InputError(f'{where}: {one_line(exc)}') from None
    values = {}
    for spec in specs:
        param = node.get_parameter_or(spec.name, None)
        value = spec.default if param is None or param.type_ == Parameter.Type.NOT_SET \
            else param.value
        if hasattr(value, 'tolist'):        # array.array from rclpy -> list
            value = value.tolist()
        values[spec.name] = list(value) if isinstance(value, tuple) else value
    resolved = {spec.name: spec.coerce(values[spec.name], where) for spec in specs}
    extra = [name for name in undeclared_overrides(node) if name not in set(ignore_unknown)]
    if extra and unknown == 'error':
        raise InputError(f'{where}: {extra[0]}: unknown parameter'
                         + (f' (and {len(extra) - 1} more)' if len(extra) > 1 else ''))
    if extra and unknown == 'warn':
        node.get_logger().warning(f'{where}: ignoring unknown parameters: {", ".join(extra)}')
    return resolved


def add_param_validator(node: Node, specs: Sequence[ParamSpec],
                        apply: Callable[[dict[str, Any]], None], *,
                        where: str | None = None) -> Callable:
    """Route runtime changes of ``specs``' parameters through ``apply``.

    ``apply(changes)`` receives the whole batch of one set-parameters request as
    ``{name: coerced value}`` (only the names in ``specs``) and must either apply all of it
    or raise :class:`InputError` without applying anything. Then the request is refused
    with ``SetParametersResult(successful=False, reason=<the one-line message>)`` and the
    node's parameters keep their old values. A bug in ``apply`` (any other exception) is
    logged with its traceback and refused the same way: the node keeps running.

    Register this after :func:`declare_params` (rclpy calls on-set callbacks on declare).
    Returns the registered callback (for ``node.remove_on_set_parameters_callback``).
    """
    where = where or node.get_name()
    by_name = {spec.name: spec for spec in specs}
    double_names = {spec.name for spec in specs
                    if descriptor_for(spec).type in (Parameter.Type.DOUBLE.value,
                                                     Parameter.Type.DOUBLE_ARRAY.value)}

    def widen_integers(params: list[Parameter]) -> list[Parameter]:
        # ``ros2 param set /n stiffness 4000`` sends an INTEGER for a double parameter.
        return [_as_double(p) if p.name in double_names else p for p in params]

    def on_set(params: list[Parameter]) -> SetParametersResult:
        changes: dict[str, Any] = {}
        try:
            for param in params:
                spec = by_name.get(param.name)
                if spec is None:
                    continue
                if param.type_ == Parameter.Type.NOT_SET:
                    raise InputError(f'{where}: {param.name}: cannot be undeclared')
                value = param.value
                if hasattr(value, 'tolist'):
                    value = value.tolist()
                changes[param.name] = spec.coerce(value, where)
            if changes:
                apply(changes)
        except InputError as exc:
            node.get_logger().warning(f'refused parameter change: {one_line(exc)}')
            return SetParametersResult(successful=False, reason=one_line(exc))
        except Exception as exc:  # noqa: BLE001 - a bug must not take the node down
            node.get_logger().error('parameter change failed:\n' + traceback.format_exc())
            return SetParametersResult(successful=False,
                                       reason=f'{where}: internal error: {one_line(exc)}')
        return SetParametersResult(successful=True)

    node.add_pre_set_parameters_callback(widen_integers)
    node.add_on_set_parameters_callback(on_set)
    return on_set


# --- node adapters: parameters, clock mode, diagnostics ---------------------------

#: QoS of the lockstep data topics (reliable, keep last 100), the same in every node of
#: the graph (cantilever, finger, controller, identifier)
DATA_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)
#: the clock modes of the lockstep nodes (see the cantilever's module docstring)
CLOCK_MODES = ('lockstep', 'wall')


def check_clock_mode(where: str, value: str, running: str | None = None) -> None:
    """``clock_mode`` must be one of :data:`CLOCK_MODES` and, once the node runs in
    ``running``, stay that (a node cannot switch clocks while running)."""
    if value not in CLOCK_MODES:
        raise InputError(f'{where}: clock_mode: must be one of '
                         f'{", ".join(CLOCK_MODES)}, got {value!r}')
    if running is not None and value != running:
        raise InputError(f'{where}: clock_mode: cannot change while running (restart '
                         f'the node), got {value!r}')


class AdapterParams:
    """The parameters of a lockstep node that adapts a core object (the plant, the finger).

    The node's own (``node_specs``, with ``clock_mode``; their values in :attr:`node`)
    and the core object's (``core_specs``; start-up values in :attr:`core`) are declared
    together with :func:`declare_params`, and the node's own checked: ``clock_mode``
    (:func:`check_clock_mode`; fixed as :attr:`mode`), then ``check(values)``, which
    raises :class:`InputError`. :meth:`watch` routes runtime changes through one
    all-or-nothing step: the merged node values checked the same way, then
    ``reconfigure(core changes)`` (either raises: the request is refused, nothing is
    applied), then :attr:`node` is replaced, ``applied(old node values, node changes)``
    runs and the change is logged.
    """

    def __init__(self, node: Node, node_specs: Sequence[ParamSpec],
                 core_specs: Sequence[ParamSpec], check: Callable[[dict], None]):
        self.owner = node
        self.node_specs = list(node_specs)
        self.core_specs = list(core_specs)
        self.specs = self.node_specs + self.core_specs
        values = declare_params(node, self.specs)
        self.node = {s.name: values[s.name] for s in self.node_specs}
        self.core = {s.name: values[s.name] for s in self.core_specs}
        self._node_names = frozenset(self.node)
        self._check = check
        self._hooks: tuple = ()
        check_clock_mode(node.get_name(), self.node['clock_mode'])
        self.mode: str = self.node['clock_mode']
        check(self.node)

    def watch(self, reconfigure: Callable[[dict], None],
              applied: Callable[[dict, dict], None] | None = None) -> None:
        """Validate and apply runtime changes from now on (see the class docstring)."""
        self._hooks = (reconfigure, applied)
        add_param_validator(self.owner, self.specs, self._apply)

    def _apply(self, changes: dict) -> None:
        reconfigure, applied = self._hooks
        node_changes = {k: v for k, v in changes.items() if k in self._node_names}
        core_changes = {k: v for k, v in changes.items() if k not in self._node_names}
        merged = {**self.node, **node_changes}
        check_clock_mode(self.owner.get_name(), merged['clock_mode'], self.mode)
        self._check(merged)
        if core_changes:
            reconfigure(core_changes)
        old, self.node = self.node, merged
        if applied is not None:
            applied(old, node_changes)
        self.owner.get_logger().info('parameters changed: ' + ', '.join(
            f'{k}={v!r}' for k, v in changes.items()))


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


def publish_final_diagnostics(node: Node, timeout: float = 0.5) -> None:
    """``node.publish_diagnostics()`` and wait (bounded) until every reader acknowledged
    it: the last status is delivered before the process exits."""
    from rclpy.duration import Duration
    node.publish_diagnostics()
    node.diagnostics_pub.wait_for_all_acked(timeout=Duration(seconds=timeout))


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
    (or the code it asked for), 2 with a one-line message on stderr when a factory raises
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
        if stopper is not None:
            stopper.uninstall()
        rclpy.try_shutdown()
        if crash:   # last, so that it ends the node's stderr log
            print(crash, file=sys.stderr, end='', flush=True)
    return code


def run_node(node_factory: Callable[[], Node], args: list[str] | None = None, *,
             executor: str | None = None) -> int:
    """``main()`` of a node executable: :func:`run_nodes` with one node."""
    return run_nodes([node_factory], args, executor=executor)


# --- serialized messages (the hot path) ---------------------------------------------

class CdrTemplate:
    """A message serialized once (CDR bytes) whose numeric fields are patched in place.

    ``publisher.publish(template.pack(...))`` sends exactly the bytes that
    ``publish(msg)`` would, at a fraction of the cost (here ~3 µs instead of ~15 µs for
    a Float64, ~6 µs instead of ~27 µs for a WrenchStamped): rclpy's message conversion
    is skipped. The byte offset of each field is found by serializing the message with
    two probe values, so the layout always comes from rclpy itself.

    Parameters
    ----------
    msg : message instance
        The template (strings and constant fields as they should be sent).
    fields : dict
        ``{name: (struct format, setter)}``; format ``'d'`` (float64), ``'i'`` (int32)
        or ``'I'`` (uint32); ``setter(msg, value)`` assigns the field on a message.
    """

    _PROBES = {'d': (1.0000000000000002, -3.0e300), 'i': (0x01020304, 0x7E6D5C4B),
               'I': (0x01020304, 0xFE6D5C4B)}

    def __init__(self, msg, fields: Mapping[str, tuple[str, Callable[[Any, Any], None]]]):
        import copy

        from rclpy.serialization import serialize_message
        self._buf = bytearray(serialize_message(msg))
        little = self._buf[1] == 1          # CDR_LE encapsulation (0x00 0x01)
        self._packers = {}
        for name, (fmt, setter) in fields.items():
            low, high = self._PROBES[fmt]
            probe_a, probe_b = copy.deepcopy(msg), copy.deepcopy(msg)
            setter(probe_a, low)
            setter(probe_b, high)
            a, b = serialize_message(probe_a), serialize_message(probe_b)
            packer = struct.Struct(('<' if little else '>') + fmt)
            want_a, want_b, size = packer.pack(low), packer.pack(high), packer.size
            # (padding bytes of rclpy's serialization are not zeroed: compare values only)
            offsets = [o for o in range(4, len(a) - size + 1)
                       if a[o:o + size] == want_a and b[o:o + size] == want_b]
            if len(a) != len(b) or len(offsets) != 1:
                raise ValueError(f'{type(msg).__name__}.{name}: field not found in CDR')
            offset = offsets[0]
            self._packers[name] = (packer.pack_into, offset)

    def pack(self, **values) -> bytes:
        """The serialized message with ``values`` patched in."""
        buf = self._buf
        for name, value in values.items():
            pack_into, offset = self._packers[name]
            pack_into(buf, offset, value)
        return bytes(buf)

    def packer(self, *names: str) -> Callable[..., bytes]:
        """A function of the values of ``names`` (positional, in that order) returning the
        serialized message: :meth:`pack` without its per-call keyword handling, for the
        lockstep hot path (~0.3 µs instead of ~0.6 µs a message). It patches this
        template's buffer, like :meth:`pack`: one thread per template."""
        buf = self._buf
        fields = [self._packers[name] for name in names]
        if len(fields) == 1:
            ((pack_into, offset),) = fields

            def pack_one(value) -> bytes:
                pack_into(buf, offset, value)
                return bytes(buf)
            return pack_one

        def pack_many(*values) -> bytes:
            for (pack_into, offset), value in zip(fields, values):
                pack_into(buf, offset, value)
            return bytes(buf)
        return pack_many


_LE_DOUBLE = struct.Struct('<d')
_BE_DOUBLE = struct.Struct('>d')
_LE_STAMP = struct.Struct('<iII')        # header.stamp sec, nanosec, frame_id length
_BE_STAMP = struct.Struct('>iII')
_LE_CLOCK = struct.Struct('<iI')
_BE_CLOCK = struct.Struct('>iI')


def float64_from_cdr(data: bytes) -> float:
    """The value of a serialized std_msgs/Float64 (for ``raw=True`` subscriptions)."""
    return (_LE_DOUBLE if data[1] == 1 else _BE_DOUBLE).unpack_from(data, 4)[0]


def force_from_cdr(data: bytes) -> tuple[int, float]:
    """(``header.stamp`` in ns, ``wrench.force.x``) of a serialized
    geometry_msgs/WrenchStamped: the two values a lockstep node needs of a force sample."""
    if data[1] == 1:
        sec, nanosec, length = _LE_STAMP.unpack_from(data, 4)
        (fx,) = _LE_DOUBLE.unpack_from(data, 4 + ((12 + length + 7) & ~7))
    else:
        sec, nanosec, length = _BE_STAMP.unpack_from(data, 4)
        (fx,) = _BE_DOUBLE.unpack_from(data, 4 + ((12 + length + 7) & ~7))
    return sec * 1_000_000_000 + nanosec, fx


def clock_from_cdr(data: bytes) -> int:
    """The time (ns) of a serialized rosgraph_msgs/Clock."""
    sec, nanosec = (_LE_CLOCK if data[1] == 1 else _BE_CLOCK).unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def wrench_stamped_from_cdr(data: bytes) -> tuple[int, int, str, tuple[float, ...]]:
    """A serialized geometry_msgs/WrenchStamped as ``(sec, nanosec, frame_id, (fx, fy,
    fz, tx, ty, tz))``, ~10x faster than deserializing the message (``raw=True``)."""
    end = '<' if data[1] == 1 else '>'
    sec, nanosec, length = struct.unpack_from(end + 'iII', data, 4)
    frame_id = data[16:16 + max(0, length - 1)].decode('utf-8')
    offset = 12 + length                      # CDR offsets count from after the header
    offset = (offset + 7) & ~7
    return sec, nanosec, frame_id, struct.unpack_from(end + '6d', data, 4 + offset)


# --- graph waits and parameter clients ---------------------------------------------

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


class RemoteParameters:
    """Get and set another node's parameters through its services, as ``ros2 param`` does.

    Parameters
    ----------
    node : Node
        The local node that owns the service clients.
    executor
        Executor spinning ``node`` (calls here spin it until the answer arrives).
    target : str
        Fully qualified name of the remote node (``/ns/cantilever``).
    """

    def __init__(self, node: Node, executor, target: str, timeout: float = 10.0):
        from rclpy.parameter_client import AsyncParameterClient
        self.node = node
        self.executor = executor
        self.target = target
        self.timeout = timeout
        self.client = AsyncParameterClient(node, target)
        if not self.client.wait_for_services(timeout_sec=timeout):
            raise TimeoutError(f'{target}: parameter services not available after {timeout} s')

    def _wait(self, future: Future, what: str):
        if not spin_until(self.executor, future.done, self.timeout):
            raise TimeoutError(f'{self.target}: {what} got no answer in {self.timeout} s')
        return future.result()

    def get(self, names: Sequence[str]) -> dict[str, Any]:
        """``{name: value}`` (NOT_SET parameters give None)."""
        response = self._wait(self.client.get_parameters(list(names)), 'get_parameters')
        return {name: _python_value(value) for name, value in zip(names, response.values)}

    def describe(self, names: Sequence[str]) -> dict[str, ParameterDescriptor]:
        """``{name: ParameterDescriptor}`` (type, description with unit)."""
        response = self._wait(self.client.describe_parameters(list(names)),
                              'describe_parameters')
        return dict(zip(names, response.descriptors))

    def set(self, values: Mapping[str, Any]) -> list[SetParametersResult]:
        """Set each parameter separately (``ros2 param set``); one result per name."""
        params = [Parameter(name, value=value) for name, value in values.items()]
        return list(self._wait(self.client.set_parameters(params), 'set_parameters').results)

    def set_atomically(self, values: Mapping[str, Any]) -> SetParametersResult:
        """Set all of ``values`` in one batch: all applied or none."""
        params = [Parameter(name, value=value) for name, value in values.items()]
        return self._wait(self.client.set_parameters_atomically(params),
                          'set_parameters_atomically').result


def _python_value(value) -> Any:
    """A ParameterValue message as a Python value (arrays as lists, NOT_SET as None)."""
    from rclpy.parameter import parameter_value_to_python
    out = parameter_value_to_python(value)
    return out.tolist() if hasattr(out, 'tolist') else (list(out) if isinstance(out, tuple)
                                                         else out)
