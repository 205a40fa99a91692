"""``identifier``: the identification experiments of Section III run live on the graph (a
thin adapter of :class:`~piezo_force_control.ident.experiments.IdentificationExperiment`
and :func:`~piezo_force_control.ident.identify.identify_recording`).

One run (at start with ``run_on_start``, or on the ``~/run`` service, std_srvs/Trigger):

1. **hand-over**: ``<controller_node>/enable`` (std_srvs/SetBool) is called with False;
   if no controller answers within ``handover_timeout`` and no node of that name is on
   the graph, the run proceeds without one. Then ``cantilever/voltage`` must have no
   publisher but the handed-over controller's (disabled: it publishes nothing); only then
   does this node advertise the topic. Two publishers never drive the piezo: a foreign
   publisher, before or during the run, ends the run with an error.
2. **experiment**, in lockstep with the ``cantilever`` node: every ``cantilever/deflection``
   sample k is answered with exactly one voltage ``u_k`` of the excitation (weight test at
   0 V with the load on ``cantilever/tip_load``, slow sine, step, rest at 0 V), sent like
   the controller sends its answers; voltage, deflection and force (``cantilever/force``,
   its stamps check the uniform grid) are kept in memory. The first sample answered is
   the one the cantilever waits on after the controller fell silent.
3. **estimation** with the ident library (the same code as ``piezo-force identify``), the
   params file ``output`` (``cantilever:`` and ``controller:`` sections) written
   atomically; a parameter the run cannot give is reported with the reason, never made up.
4. **push** (``push_to_controller``): the identified ``model.*`` set on the controller in
   one atomic batch through its parameter services (only when all five are identified);
   the controller re-designs or refuses with a reason.
5. **hand-back**: the sample pending after the last excitation sample is answered with
   0 V after the controller is enabled again, so the controller takes over from 0 V at
   the next sample; this node's voltage publisher is then destroyed.

Figures go to the log and ``/diagnostics`` (``<name>: identification``). With
``exit_when_done`` the node exits: 0 when all five parameters were identified (and, if
asked, pushed and accepted), 1 on a failed run (one ``error:`` line with the reason),
2 on bad parameters. Otherwise it stays idle for the next ``~/run``.

The sine runs at ``experiment.frequency``: the simulated (Bouc-Wen) hysteresis is rate
independent, so a 1-2 Hz sine far below the 732 Hz resonance gives the slopes of the
paper's 0.1 Hz loop up to the creep that a slower sine lets in (here < 1 % on alpha_o).
"""
from __future__ import annotations

import datetime
import math
import os
import threading
import time
import traceback
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from std_msgs.msg import Float64
from std_srvs.srv import SetBool, Trigger

from .. import contract
from ..errors import InputError
from ..ident.experiments import IdentificationExperiment
from ..ident.result import DEFAULT_MAX_RELATIVE_UNCERTAINTY
from ..params import ParamSpec, non_negative, positive
from ._wire import DATA_QOS, CdrTemplate, float64_from_cdr, wrench_stamped_from_cdr
from ._drivers import publishers_of
from ._params import RemoteParameters
from ._running import (close_executor, make_executor, publish_final_diagnostics,
                       request_shutdown, run_node, spin_until)
from ._params import declare_params
from ..errors import one_line

__all__ = ['IdentifierNode', 'NODE_SPECS', 'EXPERIMENT_SPECS', 'RunError', 'main']
#: s, longest wait for the cantilever's force and deflection before the hand-over
INPUT_WAIT = 2.0

#: what the model.* names of the controller are made of
MODEL_NAMES = ('alpha_o', 'alpha_e', 'sp', 'a', 'b')

_DEFAULT = IdentificationExperiment()
_EXPERIMENT_UNITS = {'load': 'N', 'load_on': 's', 'load_hold': 's', 'amplitude': 'V',
                     'frequency': 'Hz', 'periods': '', 'pause': 's', 'step_voltage': 'V',
                     'step_hold': 's', 'rest': 's'}
_EXPERIMENT_TEXT = {
    'load': 'tip load of the weight test (at 0 V)', 'load_on': 'weight test: load applied at',
    'load_hold': 'weight test: load held for', 'amplitude': 'slow sine amplitude',
    'frequency': 'slow sine frequency (hysteresis is rate independent: 1-2 Hz gives the '
                 '0.1 Hz slopes up to creep)',
    'periods': 'slow sine periods (>= 2.5: four branches after the run-in quarter)',
    'pause': '0 V between sine and step', 'step_voltage': 'step height (D(s) and creep)',
    'step_hold': 'step held for', 'rest': '0 V at the end'}
EXPERIMENT_SPECS = tuple(
    ParamSpec(f'experiment.{name}', float(getattr(_DEFAULT, name)), _EXPERIMENT_UNITS[name],
              _EXPERIMENT_TEXT[name], (non_negative,) if name in ('load_on', 'pause')
              else (positive,))
    for name in _EXPERIMENT_UNITS)

NODE_SPECS = (
    ParamSpec('controller_node', 'controller', '', f'node that hands {contract.VOLTAGE} '
              'over through its ~/enable service (relative to this namespace)'),
    ParamSpec('cantilever_node', 'cantilever', '', 'simulated cantilever whose sample_rate '
              'parameter gives the sample period when sample_rate is 0'),
    ParamSpec('sample_rate', 0.0, 'Hz', 'sample rate of the cantilever (0: read the '
              'cantilever node\'s sample_rate parameter)', (non_negative,)),
    ParamSpec('output', 'identified.yaml', '', 'params file written (atomically) with the '
              'cantilever: and controller: sections'),
    ParamSpec('json_output', '', '', 'JSON report of the estimates (empty: none)'),
    ParamSpec('push_to_controller', True, '', 'set the identified model.* on the '
              'controller (one atomic batch) before handing the voltage back'),
    ParamSpec('exit_when_done', True, '', 'exit after one run (0 done, 1 failed); false: '
              'stay idle for ~/run'),
    ParamSpec('run_on_start', True, '', 'start a run when the node starts (else on ~/run)'),
    ParamSpec('fit_simulator', True, '', 'also fit the simulator\'s Bouc-Wen and creep '
              'blocks for the cantilever: section (a few s)'),
    ParamSpec('max_relative_uncertainty', DEFAULT_MAX_RELATIVE_UNCERTAINTY, '',
              'a parameter above this relative 1-sigma uncertainty is not identifiable',
              (positive,)),
    ParamSpec('handover_timeout', 10.0, 's', 'wall time to wait for the controller\'s '
              'services (discovery takes 2-3 s) and each answer', (positive,)),
    ParamSpec('quiet_time', 0.2, 's', 'wall time without a new sample after the '
              'hand-over that shows the cantilever waits for an answer (keep the '
              'cantilever\'s lockstep_timeout longer)', (positive,)),
    ParamSpec('sample_timeout', 10.0, 's', 'wall time without a sample during the '
              'experiment that ends the run with an error', (positive,)),
)


class RunError(Exception):
    """A run that cannot go on: one line for the log and /diagnostics."""


class IdentifierNode(Node):
    """The live identifier (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('identifier', **kwargs)
        self.specs = list(NODE_SPECS) + list(EXPERIMENT_SPECS)
        self.params = declare_params(self, self.specs)
        self.experiment = IdentificationExperiment(**{
            s.name.split('.', 1)[1]: self.params[s.name] for s in EXPERIMENT_SPECS})
        if self.experiment.periods < 2.5:
            raise InputError(f'{self.get_name()}: experiment.periods: must be >= 2.5 (two '
                             f'complete branches after the run-in), got '
                             f'{self.experiment.periods}')
        out_dir = os.path.dirname(os.path.abspath(self.params['output']))
        if not os.path.isdir(out_dir):
            raise InputError(f'{self.get_name()}: output: the directory {out_dir} does not '
                             f'exist')
        ns = self.get_namespace().rstrip('/')
        ctrl = self.params['controller_node']
        self.controller_fqn = ctrl if ctrl.startswith('/') else f'{ns}/{ctrl}'
        cant = self.params['cantilever_node']
        self.cantilever_fqn = cant if cant.startswith('/') else f'{ns}/{cant}'
        self.voltage_topic = self.resolve_topic_name(contract.VOLTAGE.name)

        self._lock = threading.Lock()
        # idle | handover | running | estimating | done | failed
        self.state = 'idle'
        self.message = 'waiting for ~/run'
        self.figures: dict[str, Any] = {}
        self.runs = 0
        self._worker: threading.Thread | None = None
        # latest sample seen (kept across runs): the one the cantilever may wait on
        self._pending: float | None = None
        self._last_rx: float | None = None           # monotonic s of its arrival
        self._last_force_ns: int | None = None       # stamp of the latest force sample
        self._reset_recording(np.zeros(0), np.zeros(0))

        self._cdr = CdrTemplate(Float64(), {'data': ('d', _set_data)})
        self.voltage_pub = None
        self.tip_load_pub = self.create_publisher(Float64, contract.TIP_LOAD.name, DATA_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray,
                                                     contract.DIAGNOSTICS.name, 10)
        self.deflection_sub = self.create_subscription(
            Float64, contract.DEFLECTION.name, self._on_deflection, DATA_QOS, raw=True)
        self.force_sub = self.create_subscription(
            WrenchStamped, contract.FORCE.name, self._on_force, DATA_QOS, raw=True)
        self.run_srv = self.create_service(Trigger, '~/run', self._on_run)
        # service and parameter clients live on a private node spun by the worker thread
        self._client_node = rclpy.create_node(f'_{self.get_name()}_client',
                                              namespace=self.get_namespace(),
                                              context=self.context)
        self._client_exec = make_executor('single', context=self.context)
        self._client_exec.add_node(self._client_node)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(
            f'identifier ready: experiment {self.experiment.duration:g} s (sine '
            f'{self.experiment.frequency:g} Hz x {self.experiment.periods:g}, step '
            f'{self.experiment.step_voltage:g} V, load {self.experiment.load:g} N), '
            f'controller {self.controller_fqn}, output {self.params["output"]}')
        if self.params['run_on_start']:
            self.start_run()

    # --- run control ------------------------------------------------------------------
    def _on_run(self, request, response):
        response.success, response.message = self.start_run()
        return response

    def start_run(self) -> tuple[bool, str]:
        """Start a run in the worker thread; (started, message)."""
        with self._lock:
            if self._worker is not None and self._worker.is_alive():
                return False, f'a run is already going on ({self.state})'
            self.runs += 1
            self._set_state('handover', f'handing {contract.VOLTAGE} over')
            self._worker = threading.Thread(target=self._run_guarded, name='identifier-run',
                                            daemon=True)
            self._worker.start()
        return True, 'identification run started'

    def _set_state(self, state: str, message: str) -> None:
        self.state, self.message = state, message
        try:
            self.publish_diagnostics()
        except Exception:  # noqa: BLE001 - context going down
            pass

    def _run_guarded(self) -> None:
        code = 0
        try:
            code = self._run()
        except RunError as exc:
            self.get_logger().error(f'error: {exc}')
            self._set_state('failed', str(exc))
            code = 1
        except Exception as exc:  # noqa: BLE001 - report, hand back, never hang
            self.get_logger().error('identification failed:\n' + traceback.format_exc())
            self._set_state('failed', f'internal error: {one_line(exc)}')
            code = 1
        if self.params['exit_when_done'] and self.context.ok():
            request_shutdown(self, code, self.message)

    # --- the run ----------------------------------------------------------------------
    def _run(self) -> int:
        disabled = False
        self.figures = {}
        try:
            period = self._sample_period()
            _, u, load = self.experiment.signals(1.0 / period)
            self._reset_recording(u, load)
            self._await_inputs()
            disabled = self._hand_over()
            self._check_publishers(disabled)
            self.voltage_pub = self.create_publisher(Float64, contract.VOLTAGE.name,
                                                     DATA_QOS)
            self._arm()
            self._wait_experiment(disabled)
            self._estimate(period)
        finally:
            self._hand_back(disabled)
        figures = ', '.join(f'{n} {self.figures[n]:.6g} +- '
                            f'{self.figures[n + "_uncertainty"]:.2g}' for n in MODEL_NAMES)
        self._set_state('done', f'identified: {figures}'
                        + ('; pushed to the controller' if self.figures.get('pushed') else ''))
        self.get_logger().info(f'done: {self._answers} voltages sent; {self.message}')
        return 0

    def _sample_period(self) -> float:
        rate = self.params['sample_rate']
        if rate <= 0:
            try:
                remote = RemoteParameters(self._client_node, self._client_exec,
                                          self.cantilever_fqn,
                                          timeout=self.params['handover_timeout'])
                rate = remote.get(['sample_rate'])['sample_rate']
            except TimeoutError as exc:
                raise RunError(f'{self.cantilever_fqn}: no sample_rate parameter to read '
                               f'({exc}); set sample_rate') from None
            if not isinstance(rate, (int, float)) or not rate > 0:
                raise RunError(f'{self.cantilever_fqn}: sample_rate: not a rate: {rate!r}; '
                               f'set sample_rate')
        return 1.0 / float(rate)

    def _await_inputs(self) -> None:
        """Before the hand-over: the force and deflection publishers matched, and, when
        the cantilever is stepping, one deflection sample heard, so that the sample the
        cantilever waits on once the controller falls silent reaches this node (a
        subscription matched late missed it: the plant then stepped on after its
        lockstep time-out, answered late)."""
        # bounded and never an error here: without a cantilever the hand-over and _arm
        # say what is missing
        wait = min(self.params['handover_timeout'], INPUT_WAIT)
        deadline = time.monotonic() + wait
        while min(self.force_sub.get_publisher_count(),
                  self.deflection_sub.get_publisher_count()) < 1:
            if time.monotonic() > deadline:
                return
            time.sleep(0.01)
        # a stepping cantilever publishes within a few lockstep periods; one that has not
        # started yet publishes its first sample only once it is driven (see _arm)
        heard = time.monotonic() + wait
        while self._last_rx is None and time.monotonic() < heard:
            time.sleep(0.005)

    def _hand_over(self) -> bool:
        """Disable the controller; True if there is one (and it accepted)."""
        timeout = self.params['handover_timeout']
        client = self._client_node.create_client(SetBool, f'{self.controller_fqn}/enable')
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                name = self.controller_fqn.rsplit('/', 1)
                ns = name[0] or '/'
                if (name[1], ns) in self.get_node_names_and_namespaces():
                    raise RunError(f'{self.controller_fqn}: on the graph but its ~/enable '
                                   f'service does not answer: no hand-over')
                self.get_logger().info(f'no controller {self.controller_fqn} after '
                                       f'{timeout:g} s: proceeding without a hand-over')
                return False
            future = client.call_async(SetBool.Request(data=False))
            if not spin_until(self._client_exec, future.done, timeout):
                raise RunError(f'{self.controller_fqn}/enable: no answer in {timeout:g} s: '
                               f'no hand-over')
            response = future.result()
            if not response.success:
                raise RunError(f'{self.controller_fqn} refused the hand-over: '
                               f'{response.message}')
            self.get_logger().info(f'{self.controller_fqn}: {response.message}')
            return True
        finally:
            self._client_node.destroy_client(client)

    def _foreign_publishers(self, controller_disabled: bool) -> list[str]:
        """Publishers of cantilever/voltage other than this node and, once it has handed
        the topic over, the controller (its disabled loop keeps a silent publisher)."""
        own = {self.get_fully_qualified_name()}
        if controller_disabled:
            ns, name = self.controller_fqn.rsplit('/', 1)
            own |= {f'{ns}/{n}' for n in contract.driver_node_names(name)}
        # an endpoint whose node is not resolved yet (seen for the controller's own
        # publisher right after a hand-over) is judged at the next check
        return sorted(fqn for _, fqn in publishers_of(self, self.voltage_topic)
                      if fqn is not None and fqn not in own)

    def _check_publishers(self, controller_disabled: bool) -> None:
        others = self._foreign_publishers(controller_disabled)
        if others:
            raise RunError(f'{self.voltage_topic}: another publisher ({", ".join(others)}): '
                           f'two publishers must never drive the piezo; stop it or hand it '
                           f'over')

    def _arm(self) -> None:
        """Answer the sample the cantilever waits on (after the controller fell silent),
        or, before the cantilever started, the first one it publishes."""
        quiet = self.params['quiet_time']
        deadline = time.monotonic() + self.params['handover_timeout']
        while self.voltage_pub.get_subscription_count() < 1:
            if time.monotonic() > deadline:
                raise RunError(f'{self.voltage_topic}: no subscriber (no cantilever) after '
                               f'{self.params["handover_timeout"]:g} s')
            time.sleep(0.01)
        while True:           # no new sample for quiet_time: the cantilever waits for us
            last = self._last_rx
            if last is None or time.monotonic() - last >= quiet:
                break
            time.sleep(quiet / 4)
        with self._lock:
            self.state, self.message = 'running', 'experiment running'
            pending = self._pending
            self._pending = None
            if pending is not None:
                self._t0_ns = self._last_force_ns
                self._answer(pending)
        self.get_logger().info(
            f'hand-over done: driving {self.voltage_topic} for {self._u.size} samples ('
            + ('answering the waiting sample' if pending is not None
               else 'waiting for the first sample') + ')')
        self.publish_diagnostics()

    def _wait_experiment(self, controller_disabled: bool) -> None:
        timeout = self.params['sample_timeout']
        next_check = time.monotonic() + 0.5
        while not self._done.wait(0.05):
            if not self.context.ok():
                raise RunError('shut down during the experiment')
            last = self._last_rx if self._last_rx is not None else self._armed_at
            if time.monotonic() - last > timeout:
                raise RunError(f'{contract.DEFLECTION}: no sample for {timeout:g} s after '
                               f'{len(self._y)} of {self._u.size}: is the cantilever in '
                               f'lockstep and running?')
            if time.monotonic() >= next_check:
                next_check += 0.5
                others = self._foreign_publishers(controller_disabled)
                if others:
                    with self._lock:
                        self.state = 'failed'       # stop answering at once
                    raise RunError(f'{self.voltage_topic}: another publisher appeared '
                                   f'during the experiment ({", ".join(others)}): stopped')

    # --- hot path (main executor) -----------------------------------------------------
    def _reset_recording(self, u: np.ndarray, load: np.ndarray) -> None:
        self._u = np.asarray(u, dtype=float)
        self._load = np.asarray(load, dtype=float)
        self._u_list = self._u.tolist()
        self._load_list = self._load.tolist()
        self._y: list[float] = []
        self._forces: list[tuple[int, float]] = []
        self._t0_ns: int | None = None
        self._load_sent = 0.0
        self._answers = 0
        self._armed_at = time.monotonic()
        self._done = threading.Event()

    def _answer(self, deflection: float) -> None:
        """Record sample k and answer it with u_k (the tip load first when it changes)."""
        k = len(self._y)
        self._y.append(deflection)
        if k >= self._u.size:            # the sample after the last one: hand-back answers
            self._pending = deflection
            self._y.pop()
            self.state = 'estimating'
            self._done.set()
            return
        load = self._load_list[k]
        if load != self._load_sent:
            self.tip_load_pub.publish(self._cdr.pack(data=load))
            # acknowledged before the voltage goes out: the cantilever holds the load
            # when it steps with u_k
            self.tip_load_pub.wait_for_all_acked(timeout=_duration(1.0))
            self._load_sent = load
        self.voltage_pub.publish(self._cdr.pack(data=self._u_list[k]))
        self._answers += 1

    def _on_deflection(self, data: bytes) -> None:
        value = float64_from_cdr(data)
        with self._lock:
            self._last_rx = time.monotonic()
            if self.state == 'running':
                if self._t0_ns is None:
                    self._t0_ns = -1            # the first force sample after this one
                self._answer(value)
            elif self.state in ('handover', 'estimating'):
                self._pending = value

    def _on_force(self, data: bytes) -> None:
        sec, nanosec, _frame, wrench = wrench_stamped_from_cdr(data)
        stamp = sec * 1_000_000_000 + nanosec
        with self._lock:
            self._last_force_ns = stamp
            if self.state in ('running', 'estimating'):
                if self._t0_ns == -1:
                    self._t0_ns = stamp
                self._forces.append((stamp, wrench[0]))

    # --- estimation, file, push -------------------------------------------------------
    def _recording(self, period: float):
        from ..recording import Recording
        n = self._u.size
        y = np.asarray(self._y[:n], dtype=float)
        if y.size != n:
            raise RunError(f'recorded {y.size} of {n} samples')
        force = np.full(n, np.nan)
        t0 = self._t0_ns
        off_grid = 0
        if t0 is not None and t0 >= 0:
            for stamp, fx in self._forces:
                k = (stamp - t0) / (period * 1e9)
                kk = int(round(k))
                if abs(k - kk) > 1e-3:
                    off_grid += 1
                elif 0 <= kk < n:
                    force[kk] = fx
        if off_grid:
            raise RunError(f'{contract.FORCE}: {off_grid} samples off the {1 / period:g} Hz '
                           f'grid: the cantilever is not in lockstep at that rate')
        seen = int(np.count_nonzero(np.isfinite(force)))
        notes = [f'live run of the identifier node, {n} samples at {1 / period:g} Hz, '
                 f'{seen} force samples on the grid']
        return Recording(t=period * np.arange(n), voltage=self._u.copy(), deflection=y,
                         force=force, others={'tip_load': self._load.copy()},
                         source='identifier (live)', notes=notes)

    def _estimate(self, period: float) -> None:
        from ..ident.identify import identify_recording
        from ..params import dump_params_file
        self._set_state('estimating', f'estimating from {self._u.size} samples')
        rec = self._recording(period)
        start = time.perf_counter()
        result = identify_recording(
            rec, None, fit_simulator_blocks=self.params['fit_simulator'],
            max_relative_uncertainty=self.params['max_relative_uncertainty'])
        seconds = time.perf_counter() - start
        est = result.estimates
        missing = [f'{n} ({est[n].reason})' for n in MODEL_NAMES if not est[n].ok]
        header = [f'identified live by the identifier node ({self.get_fully_qualified_name()})',
                  f'on {datetime.datetime.now().isoformat(timespec="seconds")}',
                  f'experiment: {self.experiment.as_dict()}']
        header += [f'not identified, controller default kept: {m}' for m in missing]
        dump_params_file(self.params['output'], result.params_sections(),
                         header='\n'.join(header))
        payload = result.as_json()
        payload['params_file'] = self.params['output']
        payload['experiment'] = self.experiment.as_dict()
        if self.params['json_output']:
            from ..files import write_json
            write_json(self.params['json_output'], payload)
        self.figures = {}
        for name in MODEL_NAMES:
            e = est[name]
            self.figures[name] = e.value if e.ok else None
            self.figures[f'{name}_uncertainty'] = e.uncertainty if e.ok else None
            if not e.ok:
                self.figures[f'{name}_reason'] = e.reason
        self.figures['estimation_s'] = seconds
        self.figures['samples'] = int(self._u.size)
        self.figures['output'] = self.params['output']
        for line in result.summary_lines():
            self.get_logger().info(line)
        self.get_logger().info(f'params file written: {self.params["output"]} (estimated '
                               f'in {seconds:.2f} s)')
        if missing:
            raise RunError(f'not identifiable: {"; ".join(missing)}'
                           + ('; nothing pushed to the controller'
                              if self.params['push_to_controller'] else ''))
        if self.params['push_to_controller']:
            self._push(result.controller_params())
        self.figures['pushed'] = bool(self.params['push_to_controller'])

    def _push(self, values: dict[str, float]) -> None:
        timeout = self.params['handover_timeout']
        try:
            remote = RemoteParameters(self._client_node, self._client_exec,
                                      self.controller_fqn, timeout=timeout)
            remote.timeout = max(timeout, 60.0)      # a re-design takes seconds
            result = remote.set_atomically(values)
        except TimeoutError as exc:
            raise RunError(f'{self.controller_fqn}: push failed: {exc}') from None
        if not result.successful:
            raise RunError(f'{self.controller_fqn} refused the identified model: '
                           f'{result.reason}')
        self.get_logger().info(f'{self.controller_fqn} accepted ' + ', '.join(
            f'{k}={v:.6g}' for k, v in values.items()))

    # --- hand-back --------------------------------------------------------------------
    def _hand_back(self, controller_disabled: bool) -> None:
        """Enable the controller, then answer the sample pending since the last
        excitation sample with 0 V: the controller answers the next one."""
        with self._lock:
            if self.state == 'running':
                self.state = 'failed'            # stop answering
        if controller_disabled:
            timeout = self.params['handover_timeout']
            client = self._client_node.create_client(SetBool,
                                                     f'{self.controller_fqn}/enable')
            try:
                if not client.wait_for_service(timeout_sec=timeout):
                    self.get_logger().error(f'error: {self.controller_fqn}/enable gone: '
                                            f'the controller stays disabled')
                else:
                    future = client.call_async(SetBool.Request(data=True))
                    if not spin_until(self._client_exec, future.done, timeout):
                        self.get_logger().error(f'error: {self.controller_fqn}/enable: no '
                                                f'answer: the controller may stay disabled')
                    elif not future.result().success:
                        self.get_logger().error(f'error: {self.controller_fqn} refused to '
                                                f'take the voltage back: '
                                                f'{future.result().message}')
                    else:
                        self.get_logger().info(f'{self.controller_fqn}: '
                                               f'{future.result().message}')
            finally:
                self._client_node.destroy_client(client)
        if self.voltage_pub is not None:
            with self._lock:
                pending = self._pending
                self._pending = None
            if pending is not None and self.state != 'failed':
                self.voltage_pub.publish(self._cdr.pack(data=0.0))
                self._answers += 1
            if self._load_sent != 0.0:
                self.tip_load_pub.publish(self._cdr.pack(data=0.0))
                self._load_sent = 0.0
            self.voltage_pub.wait_for_all_acked(timeout=_duration(1.0))
            self.destroy_publisher(self.voltage_pub)
            self.voltage_pub = None

    # --- diagnostics ------------------------------------------------------------------
    def publish_diagnostics(self) -> None:
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: identification'
        status.hardware_id = self.get_fully_qualified_name()
        status.level = {'failed': DiagnosticStatus.ERROR}.get(self.state, DiagnosticStatus.OK)
        status.message = f'{self.state}: {self.message}'
        values = {'state': self.state, 'runs': self.runs, 'samples_recorded': len(self._y),
                  'samples_planned': int(self._u.size), 'voltages_sent': self._answers,
                  'controller': self.controller_fqn, **self.figures}
        status.values = [KeyValue(key=k, value=_text(v)) for k, v in values.items()]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self.diagnostics_pub.publish(array)

    def on_shutdown(self) -> None:
        """Final diagnostics, delivered before exit."""
        publish_final_diagnostics(self)

    def destroy_node(self):
        close_executor(self._client_exec, [self._client_node])
        return super().destroy_node()


def _set_data(msg, value) -> None:
    msg.data = value


def _duration(seconds: float):
    from rclpy.duration import Duration
    return Duration(seconds=seconds)


def _text(value: Any) -> str:
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return str(value)


def main(args=None) -> int:
    return run_node(IdentifierNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
