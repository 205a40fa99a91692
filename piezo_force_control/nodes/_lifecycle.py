"""Managed (lifecycle) nodes: the cantilever, the finger and the controller as ROS 2
lifecycle nodes on request (``managed:=true``), unmanaged and active from the start
otherwise (as before: no lifecycle services, nothing to drive).

A node's entities (publishers, subscriptions, the plant or the design) are made when
the process starts, so a bad params file still ends it at once (exit 2, one line); what
the lifecycle governs is whether the node *acts*:

``unconfigured`` → configure → ``inactive`` → activate → ``active``
    ``active``: the cantilever steps its plant, the finger steps and answers, the
    controller regulates and accepts grasp commands.
``active`` → deactivate → ``inactive``
    the cantilever and the finger stop stepping (the lockstep pauses where it is); the
    controller aborts a grasp under way and answers every sample with its safe voltage
    and the finger held where it is, so the force cannot rise while it is inactive
    (opening the finger at the safe voltage makes the tips bounce on the object).
``inactive`` → cleanup → ``unconfigured``; any primary state → shutdown → ``finalized``
    (the process ends, cleanly).

Transitions are the standard ``lifecycle_msgs`` services (``~/change_state``,
``~/get_state``, ...) and ``~/transition_event``. An invalid one (activate before
configure) is refused: ``success`` false, the reason (the state, the transitions it
allows) logged as a warning and kept in :attr:`ManagedNode.last_refusal`; the node keeps
running (rclpy's own service would raise out of the executor and end the process).
"""
from __future__ import annotations

from lifecycle_msgs.msg import State, Transition
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.lifecycle import LifecycleNodeMixin, TransitionCallbackReturn
from rclpy.node import Node

from ._running import request_shutdown

__all__ = ['ManagedNode', 'MANAGED_PARAM']

#: the parameter that makes a node managed (read once, at start)
MANAGED_PARAM = 'managed'
#: lifecycle_msgs Transition ids by their label, for the refusal messages
_TRANSITION_LABELS = {Transition.TRANSITION_CONFIGURE: 'configure',
                      Transition.TRANSITION_CLEANUP: 'cleanup',
                      Transition.TRANSITION_ACTIVATE: 'activate',
                      Transition.TRANSITION_DEACTIVATE: 'deactivate',
                      Transition.TRANSITION_UNCONFIGURED_SHUTDOWN: 'shutdown',
                      Transition.TRANSITION_INACTIVE_SHUTDOWN: 'shutdown',
                      Transition.TRANSITION_ACTIVE_SHUTDOWN: 'shutdown'}


class ManagedNode(LifecycleNodeMixin, Node):
    """A package node that can be a lifecycle node (see the module docstring).

    The node class calls :meth:`init_lifecycle` once its entities exist and reads
    :attr:`lifecycle_active` where it would act; it may define the hooks
    ``_lifecycle_configure``, ``_lifecycle_activate``, ``_lifecycle_deactivate`` and
    ``_lifecycle_cleanup`` (each returns '' or why the transition fails).
    """

    lifecycle_active = True      #: the node acts (unmanaged: always)
    managed = False
    #: why the last ``change_state`` request was refused ('' none)
    last_refusal = ''

    def __init__(self, node_name: str, **kwargs):
        Node.__init__(self, node_name, **kwargs)   # the mixin's part: init_lifecycle
        # declared first: the node's own parameter check then knows it
        self.managed = bool(self.declare_parameter(
            MANAGED_PARAM, False, ParameterDescriptor(
                description='lifecycle node: act only once configured and activated',
                read_only=True)).value)

    def init_lifecycle(self) -> bool:
        """Read ``managed``; managed: the lifecycle interface, inactive until activated.
        Unmanaged: configured and active at once, no lifecycle interface. Returns
        ``managed``."""
        self.lifecycle_active = not self.managed
        LifecycleNodeMixin.__init__(self, enable_communication_interface=self.managed)
        # the package's nodes have a no-argument on_shutdown() (run_nodes' final hook)
        self._callbacks[State.TRANSITION_STATE_SHUTTINGDOWN] = self._on_lifecycle_shutdown
        if self.managed:
            service = self._service_change_state
            service.callback = self._checked_change_state(service.callback)
        else:
            self.trigger_configure()
            self.trigger_activate()
        return self.managed

    def transition_refusal(self, transition_id: int, label: str = '') -> str:
        """Why the transition ``transition_id`` (or ``label``) is not possible from the
        current state, '' if it is."""
        allowed = {tid: tlabel for tid, tlabel, *_ in self._state_machine.available_transitions}
        if (label in allowed.values()) if label else (transition_id in allowed):
            return ''
        state = self._state_machine.current_state[1]
        asked = label or _TRANSITION_LABELS.get(transition_id, f'transition {transition_id}')
        return (f'{asked} refused in state {state!r}: allowed '
                f'{", ".join(sorted(set(allowed.values()))) or "none"}')

    def _checked_change_state(self, change_state):
        """``~/change_state`` that refuses an invalid transition with the reason."""
        def checked(request, response):
            why = self.transition_refusal(request.transition.id, request.transition.label)
            if why:
                self.last_refusal = why
                self.get_logger().warning(f'change_state: {why}')
                response.success = False
                return response
            return change_state(request, response)
        return checked

    def _hook(self, name: str) -> TransitionCallbackReturn:
        hook = getattr(self, name, None)
        reason = hook() if callable(hook) else ''
        if reason:
            self.get_logger().error(f'{name[len("_lifecycle_"):]} failed: {reason}')
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state) -> TransitionCallbackReturn:
        return self._hook('_lifecycle_configure')

    def on_activate(self, state) -> TransitionCallbackReturn:
        result = self._hook('_lifecycle_activate')
        if result == TransitionCallbackReturn.SUCCESS:
            self.lifecycle_active = True
            if self.managed:
                self.get_logger().info('active')
        return result

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.lifecycle_active = False
        self._hook('_lifecycle_deactivate')
        self.get_logger().info('inactive')
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        return self._hook('_lifecycle_cleanup')

    def on_error(self, state) -> TransitionCallbackReturn:
        self.lifecycle_active = False
        self._hook('_lifecycle_deactivate')
        return TransitionCallbackReturn.SUCCESS

    def _on_lifecycle_shutdown(self, state) -> TransitionCallbackReturn:
        """``shutdown``: stop acting, then end the process cleanly (exit code 0)."""
        if self.lifecycle_active:
            self.lifecycle_active = False
            self._hook('_lifecycle_deactivate')
        # after the transition (its event is published first): the next spin ends the node
        timer = []

        def end() -> None:
            timer[0].cancel()
            request_shutdown(self, 0, 'lifecycle shutdown')
        timer.append(self.create_timer(0.01, end))
        return TransitionCallbackReturn.SUCCESS
