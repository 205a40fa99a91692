"""Listeners the ROS tests share: bounded spinning and a /diagnostics log."""
from __future__ import annotations

from typing import Callable


def spin_rounds(node, until: Callable[[], bool], timeout: float) -> bool:
    """Spin ``node``'s executor in 50 ms rounds until ``until()`` or ``timeout`` s
    (:func:`piezo_force_control.nodes._running.spin_rounds`)."""
    from piezo_force_control.nodes._running import spin_rounds as spin_executor
    return spin_executor(node.executor, until, timeout)


class DiagnosticsLog:
    """Every /diagnostics status heard on ``node``, in order: its key/values plus
    ``_name``, ``_level`` (int) and ``_message``."""

    def __init__(self, node, spin: Callable | None = None):
        from diagnostic_msgs.msg import DiagnosticArray
        self.node = node
        self.items: list[dict] = []
        self._spin = spin or (lambda until, timeout: spin_rounds(node, until, timeout))
        self.sub = node.create_subscription(DiagnosticArray, '/diagnostics', self._on, 50)

    def _on(self, msg) -> None:
        for status in msg.status:
            level = status.level                       # a byte
            level = level[0] if isinstance(level, bytes) else int(level)
            self.items.append({kv.key: kv.value for kv in status.values}
                              | {'_name': status.name, '_level': level,
                                 '_message': status.message})

    def find(self, name: str | Callable[[str], bool],
             where: Callable[[dict], bool] = lambda d: True) -> dict | None:
        """The latest status of ``name`` (or of a name it accepts) satisfying ``where``."""
        named = name if callable(name) else (lambda n: n == name)
        found = [d for d in self.items if named(d['_name']) and where(d)]
        return found[-1] if found else None

    def wait(self, name, where: Callable[[dict], bool] = lambda d: True,
             timeout: float = 20.0) -> dict:
        """Spin until :meth:`find` has one (asserted, bounded); returns it."""
        ok = self._spin(lambda: self.find(name, where) is not None, timeout)
        assert ok, f'{name}: no /diagnostics status satisfied the wait: {self.items[-2:]}'
        return self.find(name, where)


#: ``python -c INTRUDER <node> <topic> <float64|nan-force> <subscribers> <every_s> <count>``:
#: a foreign publisher on a gripper topic that a test can wait for. It advertises
#: ``topic``, waits until ``subscribers`` readers are matched (the gripper's own, so that
#: what it sends is delivered), then subscribes to ``cantilever/force`` (a bringup whose
#: cantilever awaits one force listener more starts only now: the intruder is matched
#: before the first sample), prints ``matched``, waits for force sample 10 (1 ms) and
#: sends ``count`` messages (0: until killed) every ``every_s`` s: Float64 50.0, or a NaN
#: force stamped 0 (a foreign stamp), printing ``sent N`` after each of the first 3.
INTRUDER = r'''
import sys, time, rclpy
from geometry_msgs.msg import WrenchStamped
from std_msgs.msg import Float64
name, topic, kind = sys.argv[1:4]
wanted, every, count = int(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
rclpy.init()
node = rclpy.create_node(name)
if kind == 'float64':
    pub, msg = node.create_publisher(Float64, topic, 100), Float64(data=50.0)
else:
    pub, msg = node.create_publisher(WrenchStamped, topic, 100), WrenchStamped()
    msg.wrench.force.x = float('nan')
end = time.monotonic() + 120
while pub.get_subscription_count() < wanted and time.monotonic() < end:
    time.sleep(0.01)
heard = []
sub = node.create_subscription(WrenchStamped, 'cantilever/force',
                               lambda m: heard.append(m), 100)
sys.stdout.write(f'matched {pub.get_subscription_count()}\n'); sys.stdout.flush()
def running():           # sample 10 or later heard: the run is going
    return any(m.header.stamp.sec or m.header.stamp.nanosec >= 1_000_000 for m in heard)
while not running() and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
sent = 0
while count == 0 or sent < count:
    pub.publish(msg)
    sent += 1
    if sent <= 3:
        sys.stdout.write(f'sent {sent}\n'); sys.stdout.flush()
    time.sleep(every)
while True:
    time.sleep(1.0)
'''


def start_intruder(env, name: str, topic: str, kind: str, subscribers: int,
                   every: float = 0.002, count: int = 0):
    """:data:`INTRUDER` as a process in ``env``'s domain (kill it when done); returns the
    Popen (stdout piped)."""
    import subprocess
    import sys
    return subprocess.Popen([sys.executable, '-c', INTRUDER, name, topic, kind,
                             str(subscribers), str(every), str(count)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def read_until(stream, text: str, timeout: float) -> str:
    """What ``stream`` (a pipe) gave until ``text`` appeared or ``timeout`` s passed."""
    import os
    import select
    import time
    seen, deadline = '', time.monotonic() + timeout
    while text not in seen and time.monotonic() < deadline:
        ready, _, _ = select.select([stream], [], [], 0.5)
        if ready:
            chunk = os.read(stream.fileno(), 65536).decode(errors='replace')
            if not chunk:
                break
            seen += chunk
    return seen
