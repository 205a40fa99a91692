"""The controller's hot path in-process: ``ControlLoop``'s force callback (parse, step,
bookkeeping, publish) per sample, without the transport (the publishers are replaced by
no-ops after the first sample), lockstep and grasp.

``python bench/bench_control_loop.py [rounds] [samples]``: the median and the spread of
``rounds`` (default 5) rounds of ``samples`` (default 20000) calls, µs per sample. The
node's own figures on /diagnostics (bench_controller_node.py) include the publish call
(30-60 µs, Fast DDS to another process), which hides a change of a microsecond.
"""
from __future__ import annotations

import statistics
import sys
import time


class _NoPublish:
    """A publisher that sends nothing (the transport is not what is measured)."""

    def publish(self, data) -> None:
        pass

    def get_subscription_count(self) -> int:
        return 0


def _force_bytes(k: int, period_ns: int, force: float) -> bytes:
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import serialize_message
    msg = WrenchStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * period_ns, 1_000_000_000)
    msg.wrench.force.x = force
    return serialize_message(msg)


def measure(grasp: bool, rounds: int, samples: int) -> list[float]:
    """µs per force callback, one figure per round."""
    import rclpy

    from piezo_force_control.bringup.setup import GripperSetup
    from piezo_force_control.control.designer import design_in_process
    from piezo_force_control.control.grasp import GraspSequencer
    from piezo_force_control.nodes.controller_loop import ControlLoop
    setup = GripperSetup.default()
    ctrl = design_in_process(setup.controller_design_params()).controller()
    period_ns = int(round(setup.sample_period() * 1e9))
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        sequencer = (GraspSequencer(setup.grasp_params(), setup.sample_period())
                     if grasp else None)
        topics = {'force': 'cantilever/force', 'reference': 'force/reference',
                  'voltage': 'cantilever/voltage', 'clock': '/clock',
                  'finger_reference': 'finger/position_reference', 'phase': 'grasp/phase'}
        loop = ControlLoop(name='_bench_loop', namespace='/bench', topics=topics,
                           controller=ctrl, mode='lockstep', sensor_timeout=0.1,
                           reference=5e-3, enabled=True, start_subscribers=0,
                           notify=lambda: None, context=context, sequencer=sequencer)
        callback = loop._on_force_grasp if grasp else loop._on_force_lockstep
        total = rounds * samples + 1
        data = [_force_bytes(k, period_ns, 1e-3 * (k % 7) / 7) for k in range(total)]
        callback(data[0])                # the start wait, with the real publishers
        loop.voltage_pub = _NoPublish()
        if grasp:
            loop.grasp.reference_pub = loop.grasp.finger_pub = _NoPublish()
            loop.grasp.phase_pub = _NoPublish()
        out = []
        for r in range(rounds):
            chunk = data[1 + r * samples:1 + (r + 1) * samples]
            t0 = time.perf_counter_ns()
            for d in chunk:
                callback(d)
            out.append((time.perf_counter_ns() - t0) / samples / 1e3)
        loop.destroy_node()
        return out
    finally:
        context.try_shutdown()


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    rounds = int(argv[0]) if argv else 5
    samples = int(argv[1]) if len(argv) > 1 else 20000
    for grasp in (False, True):
        figures = measure(grasp, rounds, samples)
        print(f'{"grasp" if grasp else "lockstep"}: median {statistics.median(figures):.3f} '
              f'us per sample (rounds {", ".join(f"{f:.3f}" for f in figures)})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
