"""Who may drive the piezo (and the paired finger): the cantilever's filter of the
publishers of ``cantilever/voltage`` (and ``finger/actuation``), and the finger's of
``cantilever/force``.

A second publisher on the voltage topic (a stray ``ros2 topic pub``, a second controller,
a second gripper's controller on the same names) must never drive the piezo. The
cantilever receives each voltage with its publisher's GID
(:class:`~._attributed.AttributedSubscription`); :class:`DriverFilter` resolves GIDs to
node names through the ROS graph (``get_publishers_info_by_topic``) and accepts only the
nodes of ``voltage_drivers`` (each with its loop helper,
:func:`~piezo_force_control.contract.driver_node_names`), and of each driver one instance:
the first GID of a driver that sends is kept while the graph shows it, any other
publisher, also another instance of the same node name, is ignored. With ``['*']`` and
``single`` the first publisher whatever its name is kept (:meth:`DriverFilter.keep`). An
ignored publisher is counted and named once in the log and on /diagnostics (node, GID,
PID); a GID the graph does not show yet is looked up again at most every
``RESOLVE_INTERVAL`` s, its messages ignored meanwhile (a driver is resolved before the
lockstep starts: :meth:`DriverFilter.driver_present`). A publisher first logged
unresolved is logged once more, by name, when the graph resolves it (on a loaded machine
its first message can arrive before its node's name does).
"""
from __future__ import annotations

import time

from .. import contract
from ._attributed import GID_SIZE, gid_pid, gid_text

__all__ = ['DriverFilter', 'RESOLVE_INTERVAL', 'publishers_of']

#: s between two graph look-ups for the same unknown GID
RESOLVE_INTERVAL = 0.05
_UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'


def publishers_of(node, topic: str) -> list[tuple[bytes, str | None]]:
    """``(GID, node fqn)`` of every publisher on ``topic`` the graph shows; the fqn is None
    while the graph has not resolved the endpoint's node yet (``_NODE_NAME_UNKNOWN_``,
    seen right after a publisher appears): judge it at the next look."""
    out = []
    for info in node.get_publishers_info_by_topic(topic):
        fqn = (None if info.node_name == _UNKNOWN_NODE else
               f'{info.node_namespace.rstrip("/")}/{info.node_name}')
        out.append((bytes(info.endpoint_gid)[:GID_SIZE], fqn))
    return out


class DriverFilter:
    """Accept messages from one instance of each driver node only (see the module
    docstring).

    Parameters
    ----------
    node : rclpy.node.Node
        The node that filters (its graph queries, its namespace, its logger).
    drivers : list of str
        Node names, relative to the node's namespace or absolute; ``'*'``: any publisher.
    topic : contract.Topic
        The filtered topic (``cantilever/voltage``; ``finger/actuation``;
        ``cantilever/force``).
    drives, items : str
        For the log: what its messages drive (``the piezo``, ``the finger``) and what
        they are (``voltages``, ``actuations``).
    single : bool
        With ``'*'``: one publisher only, the one :meth:`keep` names (else any).
    """

    def __init__(self, node, drivers, topic: contract.Topic = contract.VOLTAGE,
                 drives: str = 'the piezo', items: str = 'voltages', single: bool = False):
        self.node = node
        self.topic = node.resolve_topic_name(topic.name)
        self.drives, self.items = drives, items
        self.single = bool(single)
        self.names: tuple[str, ...] = ()
        self._group: dict[str, str] = {}           # allowed node fqn -> its driver's name
        self.any = False
        self._kept: dict[str, bytes] = {}          # driver name -> the instance's GID
        self._driver_gids: frozenset[bytes] = frozenset()
        self._node_of: dict[bytes, str] = {}        # GID -> node fqn, as the graph says
        self._next_lookup: dict[bytes, float] = {}  # unknown or foreign GID -> monotonic s
        self.foreign: dict[bytes, int] = {}         # ignored GID -> messages ignored
        self._logged_by_name: set[bytes] = set()     # ignored GIDs the log has named
        self._pids: dict[bytes, int | None] = {}
        self.ignored = 0
        self.set_drivers(drivers)

    def set_drivers(self, drivers) -> None:
        """Change the driver list (a parameter change): GIDs are judged anew."""
        ns = self.node.get_namespace().rstrip('/')
        self.names = tuple(drivers)
        self.any = '*' in self.names
        group = {}
        for name in self.names:
            if name == '*':
                continue
            base, _, leaf = (name if name.startswith('/') else f'{ns}/{name}').rpartition('/')
            for fqn in contract.driver_node_names(leaf):
                group[f'{base}/{fqn}'] = f'{base}/{leaf}'
        self._group = group
        self._kept.clear()
        self._driver_gids = frozenset()
        self._next_lookup.clear()

    @property
    def kept(self) -> dict[str, bytes]:
        """``{driver: GID}`` of the instances kept so far."""
        return dict(self._kept)

    def holds(self, gid: bytes) -> bool:
        """``gid`` is a kept instance (no count, no look-up: the hot path)."""
        return gid in self._driver_gids

    def keep(self, gid: bytes, driver: str = '*') -> None:
        """Take ``gid`` as the one instance of ``driver`` (``'*'``: the one publisher)."""
        self._kept[driver] = bytes(gid)
        self._driver_gids = frozenset(self._kept.values())

    def _lookup(self) -> set[bytes]:
        """Resolve the topic's publishers from the graph; returns their GIDs. A kept
        instance the graph no longer shows is let go (its node ended: the next instance
        that sends is kept)."""
        present = set()
        for gid, fqn in publishers_of(self.node, self.topic):
            present.add(gid)
            if fqn is not None:
                self._node_of[gid] = fqn
        gone = [driver for driver, gid in self._kept.items() if gid not in present]
        if gone:
            for driver in gone:
                del self._kept[driver]
            self._driver_gids = frozenset(self._kept.values())
        return present

    def driver_present(self) -> bool:
        """A driver's publisher is in the graph now (the lockstep may start)."""
        present = self._lookup()
        if self.any:
            return bool(present)
        return any(self._node_of.get(gid) in self._group for gid in present)

    def instances(self) -> dict[str, list[bytes]]:
        """``{driver: [GIDs]}`` of the drivers' publishers the graph shows now: more
        than one GID of one driver are two instances (one of them another gripper's)."""
        out: dict[str, list[bytes]] = {}
        for gid in self._lookup():
            driver = self._group.get(self._node_of.get(gid, ''))
            if driver is not None:
                out.setdefault(driver, []).append(gid)
        return out

    def accepts(self, gid: bytes) -> bool:
        """Whether the message from publisher ``gid`` drives (counted if not)."""
        if gid in self._driver_gids or (self.any and not self.single):
            return True
        if self.any:                       # single: only the kept one (:meth:`keep`)
            return self.ignore(gid)
        now = time.monotonic()
        if now >= self._next_lookup.get(gid, 0.0):
            self._next_lookup[gid] = now + RESOLVE_INTERVAL
            self._lookup()
            driver = self._group.get(self._node_of.get(gid, ''))
            if driver is not None and driver not in self._kept:
                self.keep(gid, driver)
                return True
        return self.ignore(gid)

    def ignore(self, gid: bytes) -> bool:
        """Count a message of ``gid`` as ignored and name its publisher in the log (once,
        and once more when its node resolves); returns False."""
        count = self.foreign.get(gid, 0)
        self.foreign[gid] = count + 1
        self.ignored += 1
        if gid not in self._node_of:          # (its name, for the log)
            now = time.monotonic()
            if now >= self._next_lookup.get(gid, 0.0):
                self._next_lookup[gid] = now + RESOLVE_INTERVAL
                self._lookup()
        resolved = gid in self._node_of
        if (count == 0 or resolved) and gid not in self._logged_by_name:
            if resolved:
                self._logged_by_name.add(gid)
            self.node.get_logger().warning(
                f'{self.topic}: ignoring {self.items} from {self.who(gid)}: '
                f'{self.rule(gid)}')
        return False

    def rule(self, gid: bytes | None = None) -> str:
        """Who may drive, for the log: the names, and the kept instance where ``gid``
        is another instance of the same driver (or, single, any other publisher)."""
        driver = '*' if self.any else self._group.get(self._node_of.get(gid, ''))
        kept = self._kept.get(driver) if driver is not None else None
        if kept is not None and kept != gid:
            name = self._node_of.get(gid)
            same = name is not None and name == self._node_of.get(kept)
            return (f'only one {"publisher" if self.any else "instance"}, {self.who(kept)}, '
                    f'may drive {self.drives}'
                    + (' (another gripper on the same names?)' if same else ''))
        if self.any:
            return f'only one publisher may drive {self.drives}'
        return f'only {", ".join(self.names)} may drive {self.drives}'

    def foreign_rule(self) -> str:
        """:meth:`rule` as the first ignored publisher met it ('' if none was)."""
        first = next(iter(self.foreign), None)
        return self.rule(first) if first is not None else ''

    def pid(self, gid: bytes) -> int | None:
        """The PID of ``gid``'s process (:func:`~._attributed.gid_pid`), looked up once."""
        if gid not in self._pids:
            self._pids[gid] = gid_pid(gid)
        return self._pids[gid]

    def who(self, gid: bytes) -> str:
        """``/ns/node (gid 01.0f…, pid N)``, or ``an unresolved publisher (gid …)``."""
        pid = self.pid(gid)
        return (f'{self._node_of.get(gid, "an unresolved publisher")} (gid {gid_text(gid)}'
                + (f', pid {pid}' if pid is not None else '') + ')')

    def describe_foreign(self) -> str:
        """The ignored publishers and their counts, one string ('' if none); publishers
        still unresolved are looked up now (one message, sent before its node's name
        was known, must be named too)."""
        if any(gid not in self._node_of for gid in self.foreign):
            self._lookup()
        return '; '.join(f'{self.who(gid)}: {count}' for gid, count in self.foreign.items())
