"""Who may drive the piezo (and the paired finger): the cantilever's filter of the
publishers of ``cantilever/voltage`` (and ``finger/actuation``).

Issue 11: a second publisher on the voltage topic (a stray ``ros2 topic pub``, a second
controller) must never drive the piezo. The cantilever receives each voltage with its
publisher's GID (:class:`~._attributed.AttributedSubscription`); :class:`DriverFilter`
resolves GIDs to node names through the ROS graph (``get_publishers_info_by_topic``) and
accepts only the nodes of ``voltage_drivers`` (each with its loop helper,
:func:`~piezo_force_control.contract.driver_node_names`). Any other publisher is ignored,
counted and named once in the log and on /diagnostics (node, GID); a GID the graph does not
show yet is looked up again at most every ``RESOLVE_INTERVAL`` s, its voltages ignored
meanwhile (a driver is resolved before the lockstep starts: :meth:`driver_present`). A
publisher first logged unresolved is logged once more, by name, when the graph resolves it
(on a loaded machine its first voltage can arrive before its node's name does).
"""
from __future__ import annotations

import time

from .. import contract
from ._attributed import GID_SIZE, gid_text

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
    """Accept voltages from the driver nodes only (see the module docstring).

    Parameters
    ----------
    node : rclpy.node.Node
        The cantilever (its graph queries, its namespace, its logger).
    drivers : list of str
        Node names, relative to the node's namespace or absolute; ``'*'``: any publisher.
    topic : contract.Topic
        The filtered topic (``cantilever/voltage``; ``finger/actuation``).
    drives, items : str
        For the log: what its messages drive (``the piezo``, ``the finger``) and what
        they are (``voltages``, ``actuations``).
    """

    def __init__(self, node, drivers, topic: contract.Topic = contract.VOLTAGE,
                 drives: str = 'the piezo', items: str = 'voltages'):
        self.node = node
        self.topic = node.resolve_topic_name(topic.name)
        self.drives, self.items = drives, items
        self.names: tuple[str, ...] = ()
        self._allowed: frozenset[str] = frozenset()
        self.any = False
        self._driver_gids: set[bytes] = set()
        self._node_of: dict[bytes, str] = {}        # GID -> node fqn, as the graph says
        self._next_lookup: dict[bytes, float] = {}  # unknown or foreign GID -> monotonic s
        self.foreign: dict[bytes, int] = {}         # ignored GID -> voltages ignored
        self._logged_by_name: set[bytes] = set()     # ignored GIDs the log has named
        self.ignored = 0
        self.set_drivers(drivers)

    def set_drivers(self, drivers) -> None:
        """Change the driver list (a parameter change): GIDs are judged anew."""
        ns = self.node.get_namespace().rstrip('/')
        self.names = tuple(drivers)
        self.any = '*' in self.names
        allowed = set()
        for name in self.names:
            if name == '*':
                continue
            base, _, leaf = (name if name.startswith('/') else f'{ns}/{name}').rpartition('/')
            allowed |= {f'{base}/{n}' for n in contract.driver_node_names(leaf)}
        self._allowed = frozenset(allowed)
        self._driver_gids.clear()
        self._next_lookup.clear()

    def _lookup(self) -> set[bytes]:
        """Resolve the topic's publishers from the graph; returns their GIDs."""
        present = set()
        for gid, fqn in publishers_of(self.node, self.topic):
            present.add(gid)
            if fqn is None:
                continue
            self._node_of[gid] = fqn
            if fqn in self._allowed:
                self._driver_gids.add(gid)
        return present

    def driver_present(self) -> bool:
        """A driver's publisher is in the graph now (the lockstep may start)."""
        present = self._lookup()
        if self.any:
            return bool(present)
        return bool(present & self._driver_gids)

    def accepts(self, gid: bytes) -> bool:
        """Whether the voltage from publisher ``gid`` drives the piezo (counted if not)."""
        if self.any or gid in self._driver_gids:
            return True
        now = time.monotonic()
        if now >= self._next_lookup.get(gid, 0.0):
            self._next_lookup[gid] = now + RESOLVE_INTERVAL
            self._lookup()
            if gid in self._driver_gids:
                return True
        count = self.foreign.get(gid, 0)
        self.foreign[gid] = count + 1
        self.ignored += 1
        resolved = gid in self._node_of
        if (count == 0 or resolved) and gid not in self._logged_by_name:
            if resolved:
                self._logged_by_name.add(gid)
            self.node.get_logger().warning(
                f'{self.topic}: ignoring {self.items} from {self.who(gid)}: only '
                f'{", ".join(self.names)} may drive {self.drives}')
        return False

    def who(self, gid: bytes) -> str:
        """``/ns/node (gid 01.0f…)``, or ``an unresolved publisher (gid …)``."""
        return f'{self._node_of.get(gid, "an unresolved publisher")} (gid {gid_text(gid)})'

    def describe_foreign(self) -> str:
        """The ignored publishers and their counts, one string ('' if none)."""
        return '; '.join(f'{self.who(gid)}: {count}' for gid, count in self.foreign.items())
