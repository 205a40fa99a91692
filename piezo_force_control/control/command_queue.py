"""Admission of commands to a control loop that applies them at its samples (no rclpy).

A caller (a service or parameter callback of the ``controller`` node) hands a command to
the loop and waits, bounded, for the sample that applies it. :class:`CommandAdmission`
keeps that answerable under load: at most ``limit`` commands wait at a time (one more is
refused at once with "busy: N commands queued"), and once a command found no sample
within its wait, every later one is refused at once until a sample comes (a stalled loop
answers each caller instead of making each wait in turn).
"""
from __future__ import annotations

import threading

__all__ = ['CommandAdmission', 'COMMAND_QUEUE_LIMIT']

#: commands that may wait for the loop at a time
COMMAND_QUEUE_LIMIT = 64


class CommandAdmission:
    """Counts the waiting commands and remembers a stall (thread-safe).

    Parameters
    ----------
    limit : int
        Commands that may wait at a time (:data:`COMMAND_QUEUE_LIMIT`).
    """

    def __init__(self, limit: int = COMMAND_QUEUE_LIMIT):
        if limit < 1:
            raise ValueError(f'limit must be >= 1, got {limit!r}')
        self.limit = int(limit)
        self.queued = 0                  # commands waiting now
        self.refused_busy = 0            # refused for the limit
        self.refused_stalled = 0         # refused while the loop stalled
        self._stall: tuple[int, float] | None = None    # (samples then, wait s)
        self._lock = threading.Lock()

    def enter(self, samples: int) -> str:
        """'' and one more waiting command, or why it is refused now (``samples``: the
        loop's sample count)."""
        with self._lock:
            stall = self._stall
            if stall is not None and stall[0] == samples:
                self.refused_stalled += 1
                return (f'not applied: no force sample since sample {samples} (none within '
                        f'{stall[1]:g} s of an earlier command: is the cantilever running?)')
            self._stall = None
            if self.queued >= self.limit:
                self.refused_busy += 1
                return (f'busy: {self.queued} commands queued (at most {self.limit}); '
                        'try again')
            self.queued += 1
            return ''

    def stalled(self, samples: int, wait_s: float) -> None:
        """A command found no sample within ``wait_s`` s; ``samples`` the count then."""
        with self._lock:
            self._stall = (samples, float(wait_s))

    def leave(self) -> None:
        """A waiting command was applied or dropped."""
        with self._lock:
            self.queued -= 1
