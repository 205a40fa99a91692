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
