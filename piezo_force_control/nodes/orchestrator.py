"""``orchestrator``: an example pick-and-place script that drives the gripper only through
its public interfaces, as a station's planner would.

For each force of ``forces`` (N): set the controller's ``grasp.force_setpoint``
(rcl_interfaces SetParameters), ask for a grasp (``controller/grasp``, std_srvs/Trigger),
wait for its ``reached`` result on ``grasp/result``, hold while a simulated stage moves
the part (``hold_time`` wall s, logged), release (``controller/release``) and wait for
``released``. With ``managed_nodes`` (e.g. ``[cantilever, finger, controller]``) it first
configures and activates them (lifecycle_msgs ChangeState). It ends the process (exit 0)
when the script is done, 1 on a refused request or a result that does not come.
"""
from __future__ import annotations

import json
import threading
import time

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from .. import contract
from ..params import ParamSpec, non_negative, positive
from ._params import declare_params
from ._running import request_shutdown, run_node
from ._wire import PHASE_QOS

__all__ = ['OrchestratorNode', 'ORCHESTRATOR_SPECS', 'main']

ORCHESTRATOR_SPECS = (
    ParamSpec('forces', [4e-3, 6e-3, 8e-3], 'N', 'one grasp at each force', (positive,)),
    ParamSpec('hold_time', 0.3, 's', 'wall time the part is held while the stage moves',
              (non_negative,)),
    ParamSpec('result_timeout', 30.0, 's', 'longest wait for a grasp result (wall)',
              (positive,)),
    ParamSpec('controller', 'controller', '', 'the controller node (relative name)'),
    ParamSpec('managed_nodes', [''], '', 'lifecycle nodes to configure and activate first '
              "(relative names; [''] or empty: none)"),
)


def _service(node_name: str, private: str) -> str:
    """The relative name of ``node_name``'s private service ``~/x``."""
    return f'{node_name}/{private[2:]}'


class OrchestratorNode(Node):
    """The pick-and-place script (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('orchestrator', **kwargs)
        self.p = declare_params(self, list(ORCHESTRATOR_SPECS))
        name = self.p['controller']
        self.grasp_client = self.create_client(Trigger, _service(name, contract.GRASP_SERVICE))
        self.release_client = self.create_client(Trigger,
                                                 _service(name, contract.RELEASE_SERVICE))
        self.param_client = self.create_client(SetParameters, f'{name}/set_parameters')
        self.results: list[dict] = []
        self._lock = threading.Lock()
        self.create_subscription(String, contract.GRASP_RESULT.name, self._on_result,
                                 PHASE_QOS)
        threading.Thread(target=self._script, name='orchestrator-script',
                         daemon=True).start()

    def _on_result(self, msg: String) -> None:
        with self._lock:
            self.results.append(json.loads(msg.data))

    # --- bounded calls (the executor spins in the main thread) ------------------------
    def _call(self, client, request, timeout: float = 10.0):
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError(f'service {client.srv_name} not available')
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise RuntimeError(f'no answer from {client.srv_name}')
            time.sleep(0.005)
        return future.result()

    def _wait_result(self, grasp: int, outcome: str) -> dict:
        deadline = time.monotonic() + self.p['result_timeout']
        while time.monotonic() < deadline:
            with self._lock:
                for result in self.results:
                    if result['grasp'] == grasp and result['outcome'] in (outcome,
                                                                          'aborted'):
                        return result
            time.sleep(0.01)
        raise RuntimeError(f'no {outcome} result of grasp {grasp} within '
                           f'{self.p["result_timeout"]:g} s')

    def _activate(self) -> None:
        for name in [n for n in self.p['managed_nodes'] if n]:
            client = self.create_client(ChangeState, f'{name}/change_state')
            for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                reply = self._call(client, ChangeState.Request(
                    transition=Transition(id=transition)))
                if not reply.success:
                    raise RuntimeError(f'{name}: transition {transition} refused')
            self.get_logger().info(f'{name}: active')

    def _set_force(self, force: float) -> None:
        value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(force))
        reply = self._call(self.param_client, SetParameters.Request(parameters=[
            ParameterMsg(name='grasp.force_setpoint', value=value)]))
        if not reply.results[0].successful:
            raise RuntimeError(f'set-point {force:g} N refused: {reply.results[0].reason}')

    def _trigger(self, client) -> str:
        reply = self._call(client, Trigger.Request())
        if not reply.success:
            raise RuntimeError(f'{client.srv_name} refused: {reply.message}')
        return reply.message

    def _script(self) -> None:
        log = self.get_logger()
        try:
            self._activate()
            for i, force in enumerate(self.p['forces']):
                self._set_force(force)
                log.info(f'pick {i + 1}: {self._trigger(self.grasp_client)}')
                grasp = len({r['grasp'] for r in self.results}) + 1
                reached = self._wait_result(grasp, 'reached')
                if reached['outcome'] != 'reached':
                    raise RuntimeError(f'grasp {grasp} aborted: {reached.get("reason")}')
                log.info(f'pick {i + 1}: holding {force:g} N (response '
                         f'{reached["response_time_s"] * 1e3:.1f} ms); stage moving the part')
                time.sleep(self.p['hold_time'])
                log.info(f'place {i + 1}: {self._trigger(self.release_client)}')
                self._wait_result(grasp, 'released')
            log.info(f'pick-and-place done: {len(self.p["forces"])} parts')
            request_shutdown(self, 0, 'script done')
        except Exception as exc:  # noqa: BLE001 - one line, exit 1
            log.error(f'pick-and-place failed: {exc}')
            request_shutdown(self, 1, str(exc))


def main(args=None) -> int:
    return run_node(OrchestratorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
