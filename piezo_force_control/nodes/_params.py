"""Node parameters from :class:`~piezo_force_control.params.ParamSpec` lists.

- :func:`declare_params`: declare parameters (type, description with the SI unit),
  validated at start-up (exit 2 on bad input).
- :func:`add_param_validator`: a runtime change goes through a user function that
  validates and applies the whole batch or raises :class:`~piezo_force_control.errors.InputError`;
  a refusal returns ``SetParametersResult(successful=False, reason=...)`` and the node runs
  on with its old values.
- :class:`AdapterParams`, :func:`check_clock_mode`: what the lockstep node adapters
  (cantilever, finger) share: their own and their core object's parameters with
  all-or-nothing runtime changes, and the clock mode.
- :class:`ParameterServer`: a node's parameter services served from a helper node in a
  thread of their own, a change that needs long work (the controller's re-design) done
  in a worker thread first, so that the other requests are answered meanwhile.
- :class:`RemoteParameters`: get and set another node's parameters through its services
  (the identifier's push to the controller; tests and benchmarks).
"""
from __future__ import annotations

import threading
import traceback
from typing import Any, Callable, Iterable, Mapping, Sequence

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from ..errors import InputError, one_line
from ..params import ParamSpec
from ._running import spin_until

__all__ = ['descriptor_for', 'declare_params', 'add_param_validator', 'undeclared_overrides',
           'coerced_changes', 'CLOCK_MODES', 'check_clock_mode', 'AdapterParams',
           'ParameterServer', 'RemoteParameters']


_TYPES = {
    bool: Parameter.Type.BOOL,
    int: Parameter.Type.INTEGER,
    float: Parameter.Type.DOUBLE,
    str: Parameter.Type.STRING,
    list: Parameter.Type.DOUBLE_ARRAY,
    tuple: Parameter.Type.DOUBLE_ARRAY,
}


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
                        where: str | None = None,
                        refused: Callable[[str], None] | None = None) -> Callable:
    """Route runtime changes of ``specs``' parameters through ``apply``.

    ``apply(changes)`` receives the whole batch of one set-parameters request as
    ``{name: coerced value}`` (only the names in ``specs``) and must either apply all of it
    or raise :class:`InputError` without applying anything. Then the request is refused
    with ``SetParametersResult(successful=False, reason=<the one-line message>)`` and the
    node's parameters keep their old values. A bug in ``apply`` (any other exception) is
    logged with its traceback and refused the same way: the node keeps running.

    A value of the wrong type (a string for a float parameter: ``ros2 param set``, the
    SetParameters services) never reaches ``apply``: rclpy refuses it against the declared
    type (``Wrong parameter type ...``) after the pre-set callbacks and before the on-set
    ones. The pre-set callback registered here sees the request first and, for such a
    change, logs it and calls ``refused(one-line reason)`` (once per request), so that a
    node counts those refusals too.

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

    def wrong_types(params: list[Parameter]) -> list[str]:
        """The changes rclpy will refuse for their type (its own check, replicated)."""
        out = []
        for param in params:
            if param.name not in by_name or param.type_ == Parameter.Type.NOT_SET \
                    or not node.has_parameter(param.name):
                continue
            descriptor = node.describe_parameter(param.name)
            if not descriptor.dynamic_typing and param.type_.value != descriptor.type:
                out.append(f'{where}: {param.name}: wrong type '
                           f'{param.type_.name.lower()}, expected '
                           f'{Parameter.Type(descriptor.type).name.lower()}')
        return out

    def before_set(params: list[Parameter]) -> list[Parameter]:
        params = widen_integers(params)
        wrong = wrong_types(params)
        if wrong:
            reason = wrong[0] + (f' (and {len(wrong) - 1} more)' if len(wrong) > 1 else '')
            node.get_logger().warning(f'refused parameter change: {reason}')
            if refused is not None:
                refused(reason)
        return params

    def on_set(params: list[Parameter]) -> SetParametersResult:
        try:
            changes = coerced_changes(by_name, params, where)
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

    node.add_pre_set_parameters_callback(before_set)
    node.add_on_set_parameters_callback(on_set)
    return on_set


def coerced_changes(by_name: Mapping[str, ParamSpec], params: Iterable[Parameter],
                    where: str) -> dict[str, Any]:
    """``{name: coerced value}`` of the ``params`` that ``by_name`` (specs by name) holds,
    or InputError (one line) for the first bad one (an undeclare among them)."""
    changes: dict[str, Any] = {}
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
    return changes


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


#: ``preparation(parameters) -> work or None``: called (quickly) in the server's thread
#: for each set request; ``work()`` (blocking, e.g. a re-design) then runs in a worker
#: thread before the request is served, or None: served at once
Preparation = Callable[[list[Parameter]], 'Callable[[], None] | None']


class ParameterServer:
    """The six parameter services of ``node`` (as rclpy's own, through
    :class:`rclpy.parameter_service.ParameterService`), served from a helper node
    ``_<name>_params`` in its own thread and SingleThreadedExecutor.

    Create ``node`` with ``start_parameter_services=False``. The set services
    (``set_parameters``, ``set_parameters_atomically``) first ask ``preparation``
    whether the request needs long work; if so, that work runs in a worker thread while
    the server answers the other requests, then the request is served (rclpy's
    callback: ``node.set_parameters_atomically``, which then finds the work done). The
    prepared requests are served one at a time, in the order they came; a request that
    needs no work is served at once, also while another one is prepared.

    Why a helper node: rclpy spins a node in one executor only, and the node's own
    executor may be busy (an EventsExecutor; the fast path on it in some schemes).
    Why SingleThreadedExecutor: its service callbacks may be coroutines (the await on
    the worker thread); the EventsExecutor of rclpy 7.1.6 sends a coroutine back as the
    response (TypeError) and stops spinning.
    """

    def __init__(self, node: Node, preparation: Preparation | None = None):
        from rcl_interfaces.srv import SetParameters, SetParametersAtomically
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter_service import ParameterService
        self.node = node
        self.preparation = preparation
        self.host = Node(f'_{node.get_name()}_params', namespace=node.get_namespace(),
                         context=node.context, start_parameter_services=False,
                         use_global_arguments=False, enable_rosout=False,
                         # nothing but the six services on the graph (discovery)
                         parameter_overrides=[Parameter('start_type_description_service',
                                                        value=False)])
        self._view = _ServiceView(node, self.host)     # ParameterService keeps a weakref
        self._service = ParameterService(self._view)
        wrapped = _wrap_set_services(self.host.services, self._set_each, self._set_atomically,
                                     SetParameters, SetParametersAtomically)
        self._set_request = SetParameters.Request
        self._set_response = SetParameters.Response
        self._original = wrapped
        self._turn: Future | None = None   # the prepared request served last (or being)
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(self.host)
        self._stop = Future()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Serve from now on (a daemon thread)."""
        self._thread = threading.Thread(target=self._spin, name=self.host.get_name(),
                                        daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException
        try:
            while not self._stop.done() and self.node.context.ok():
                self.executor.spin_until_future_complete(self._stop, timeout_sec=1.0)
        except ExternalShutdownException:
            pass

    def stop(self, timeout: float = 5.0) -> None:
        """End the thread (bounded), the executor and the helper node."""
        if not self._stop.done():
            self._stop.set_result(True)
        self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._thread = None
        for step in (lambda: self.executor.remove_node(self.host), self.executor.shutdown,
                     self.host.destroy_node):
            try:
                step()
            except Exception:  # noqa: BLE001 - already closed
                pass

    def _wake(self) -> None:
        try:
            self.executor.wake()
        except Exception:  # noqa: BLE001 - already shut down
            pass

    async def _set_atomically(self, request, response):
        params = [Parameter.from_parameter_msg(p) for p in request.parameters]
        set_atomically = self._original[1]
        return await self._serve(params, lambda: set_atomically(request, response))

    async def _set_each(self, request, response):
        """``set_parameters``: each parameter its own batch, in the order given."""
        set_each = self._original[0]
        for msg in request.parameters:
            single = self._set_request(parameters=[msg])
            part = await self._serve([Parameter.from_parameter_msg(msg)],
                                     lambda: set_each(single, self._set_response()))
            response.results.extend(part.results)
        return response

    async def _serve(self, params: list[Parameter], serve: Callable[[], Any]) -> Any:
        try:
            work = self.preparation(params) if self.preparation is not None else None
        except Exception:  # noqa: BLE001 - then served unprepared: the node's check says
            self.node.get_logger().error('parameter preparation failed:\n'
                                         + traceback.format_exc())
            work = None
        if work is None:
            return serve()
        previous, mine = self._turn, Future()
        self._turn = mine
        try:
            if previous is not None:
                await previous
            done = Future()
            threading.Thread(target=self._work, args=(work, done), daemon=True,
                             name=f'{self.host.get_name()}-work').start()
            await done
            return serve()
        finally:
            mine.set_result(None)
            self._wake()

    def _work(self, work: Callable[[], None], done: Future) -> None:
        try:
            work()
        except Exception:  # noqa: BLE001 - the request is served anyway (and says why)
            self.node.get_logger().error('parameter preparation failed:\n'
                                         + traceback.format_exc())
        finally:
            done.set_result(None)
            self._wake()


class _ServiceView:
    """The node rclpy's ParameterService sees: ``owner``'s name and parameters, its
    services created on ``host``."""

    def __init__(self, owner: Node, host: Node):
        self._owner = owner
        self._host = host

    def get_name(self) -> str:
        return self._owner.get_name()

    def create_service(self, *args, **kwargs):
        # reentrant: a set request awaiting its preparation must not hold up the others
        # (the default group is mutually exclusive until that callback's task ends)
        from rclpy.callback_groups import ReentrantCallbackGroup
        kwargs.setdefault('callback_group', ReentrantCallbackGroup())
        return self._host.create_service(*args, **kwargs)

    def __getattr__(self, name: str):
        return getattr(self._owner, name)


def _wrap_set_services(services, set_each, set_atomically, set_type, atomic_type):
    """Replace the callbacks of the two set services (by type) among ``services`` with
    ``set_each`` and ``set_atomically``; returns rclpy's two (checked against rclpy 7.1.6:
    ``Service.callback`` is the attribute the executors call). Raises RuntimeError if
    either is not there, so that an rclpy that makes them otherwise fails loudly."""
    found = {}
    for service in services:
        for kind, wrapper in ((set_type, set_each), (atomic_type, set_atomically)):
            if service.srv_type is kind and callable(getattr(service, 'callback', None)):
                found[kind] = service.callback
                service.callback = wrapper
    if len(found) != 2:
        raise RuntimeError('ParameterServer: rclpy ParameterService made no set_parameters '
                           f'/ set_parameters_atomically service with a callback (found '
                           f'{sorted(k.__name__ for k in found)})')
    return found[set_type], found[atomic_type]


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
