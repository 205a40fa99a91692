"""``echo``: answers every ``ping`` (std_msgs/Float64) with ``gain · ping`` on ``pong``.

A test and benchmark node for the shared ROS infrastructure: the bare rclpy ping-pong
ceiling (bench/bench_ros.py), the launcher, the parameter-refusal adapter (``gain`` must be
> 0; a refused change keeps the old gain) and crash reporting (``crash_on_nan``).
"""
from __future__ import annotations

import math

from rclpy.node import Node
from std_msgs.msg import Float64

from ..errors import InputError
from ..params import ParamSpec, positive
from ._params import add_param_validator, declare_params
from ._running import run_node

PARAMS = [
    ParamSpec('gain', 1.0, '1', 'factor applied to every echoed value', (positive,)),
    ParamSpec('crash_on_nan', False, '',
              'raise an exception on a NaN ping (to test crash reporting)'),
]


class EchoNode(Node):
    """Subscribes ``ping``, publishes ``pong`` = gain · ping (relative names)."""

    def __init__(self, **kwargs):
        super().__init__('echo', **kwargs)
        self.params = declare_params(self, PARAMS)
        add_param_validator(self, PARAMS, self._apply)
        self.count = 0
        self._out = Float64()
        self.publisher = self.create_publisher(Float64, 'pong', 10)
        self.subscription = self.create_subscription(Float64, 'ping', self._on_ping, 10)
        self.get_logger().info(f'echo ready (gain {self.params["gain"]})')

    def _apply(self, changes: dict) -> None:
        if 'gain' in changes and changes['gain'] > 1e6:
            raise InputError(f'{self.get_name()}: gain: must be <= 1e6, got {changes["gain"]}')
        self.params.update(changes)

    def _on_ping(self, msg: Float64) -> None:
        if self.params['crash_on_nan'] and math.isnan(msg.data):
            raise RuntimeError('echo: NaN ping received with crash_on_nan set')
        self.count += 1
        self._out.data = self.params['gain'] * msg.data
        self.publisher.publish(self._out)

    def on_shutdown(self) -> None:
        self.get_logger().info(f'echo stopping after {self.count} pings')


def main(args=None) -> int:
    return run_node(EchoNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
