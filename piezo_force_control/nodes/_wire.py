"""What goes over the wire: the data QoS of the contract and the hot path on serialized
messages (publish and ``raw=True`` subscriptions).

:class:`CdrTemplate` (``pack``, ``packer``) serializes a message once and patches its
numeric fields in place; :func:`float64_from_cdr`, :func:`force_from_cdr`,
:func:`clock_from_cdr`, :func:`wrench_stamped_from_cdr` parse without rclpy's message
conversion (5-10x cheaper, measured in bench/bench_ros.py).
"""
from __future__ import annotations

import struct
from typing import Any, Callable, Mapping

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..contract import DATA_QOS_DEPTH, OUTPUT_QOS_DEPTH, PHASE_QOS_DEPTH

__all__ = ['DATA_QOS', 'OUTPUT_QOS', 'PHASE_QOS', 'CdrTemplate', 'float64_from_cdr',
           'force_from_cdr', 'clock_from_cdr', 'wrench_stamped_from_cdr']

#: QoS of the lockstep data topics (reliable, keep last 100), the same in every node
DATA_QOS = QoSProfile(depth=DATA_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)
#: the writers of the lockstep outputs: the same, with a deep history (a recorder lagging
#: by up to 1 s of samples loses none; lags of 10-100 samples lost /clock samples at a
#: graph's start, measured, when its writer kept 10; of 0.3 s with 1000)
OUTPUT_QOS = QoSProfile(depth=OUTPUT_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                        history=HistoryPolicy.KEEP_LAST)
#: ``grasp/phase``: reliable, transient local (a late subscriber gets the current phase)
PHASE_QOS = QoSProfile(depth=PHASE_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                       history=HistoryPolicy.KEEP_LAST,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)


class CdrTemplate:
    """A message serialized once (CDR bytes) whose numeric fields are patched in place.

    ``publisher.publish(template.pack(...))`` sends exactly the bytes that
    ``publish(msg)`` would, at a fraction of the cost (here ~3 µs instead of ~15 µs for
    a Float64, ~6 µs instead of ~27 µs for a WrenchStamped): rclpy's message conversion
    is skipped. The byte offset of each field is found by serializing the message with
    two probe values, so the layout always comes from rclpy itself.

    Parameters
    ----------
    msg : message instance
        The template (strings and constant fields as they should be sent).
    fields : dict
        ``{name: (struct format, setter)}``; format ``'d'`` (float64), ``'i'`` (int32)
        or ``'I'`` (uint32); ``setter(msg, value)`` assigns the field on a message.
    """

    _PROBES = {'d': (1.0000000000000002, -3.0e300), 'i': (0x01020304, 0x7E6D5C4B),
               'I': (0x01020304, 0xFE6D5C4B)}

    def __init__(self, msg, fields: Mapping[str, tuple[str, Callable[[Any, Any], None]]]):
        import copy

        from rclpy.serialization import serialize_message
        self._buf = bytearray(serialize_message(msg))
        little = self._buf[1] == 1          # CDR_LE encapsulation (0x00 0x01)
        self._packers = {}
        for name, (fmt, setter) in fields.items():
            low, high = self._PROBES[fmt]
            probe_a, probe_b = copy.deepcopy(msg), copy.deepcopy(msg)
            setter(probe_a, low)
            setter(probe_b, high)
            a, b = serialize_message(probe_a), serialize_message(probe_b)
            packer = struct.Struct(('<' if little else '>') + fmt)
            want_a, want_b, size = packer.pack(low), packer.pack(high), packer.size
            # (padding bytes of rclpy's serialization are not zeroed: compare values only)
            offsets = [o for o in range(4, len(a) - size + 1)
                       if a[o:o + size] == want_a and b[o:o + size] == want_b]
            if len(a) != len(b) or len(offsets) != 1:
                raise ValueError(f'{type(msg).__name__}.{name}: field not found in CDR')
            offset = offsets[0]
            self._packers[name] = (packer.pack_into, offset)

    def pack(self, **values) -> bytes:
        """The serialized message with ``values`` patched in."""
        buf = self._buf
        for name, value in values.items():
            pack_into, offset = self._packers[name]
            pack_into(buf, offset, value)
        return bytes(buf)

    def packer(self, *names: str) -> Callable[..., bytes]:
        """A function of the values of ``names`` (positional, in that order) returning the
        serialized message: :meth:`pack` without its per-call keyword handling, for the
        lockstep hot path (~0.3 µs instead of ~0.6 µs a message). It patches this
        template's buffer, like :meth:`pack`: one thread per template."""
        buf = self._buf
        fields = [self._packers[name] for name in names]
        if len(fields) == 1:
            ((pack_into, offset),) = fields

            def pack_one(value) -> bytes:
                pack_into(buf, offset, value)
                return bytes(buf)
            return pack_one

        def pack_many(*values) -> bytes:
            for (pack_into, offset), value in zip(fields, values):
                pack_into(buf, offset, value)
            return bytes(buf)
        return pack_many


_LE_DOUBLE = struct.Struct('<d')


_BE_DOUBLE = struct.Struct('>d')


_LE_STAMP = struct.Struct('<iII')        # header.stamp sec, nanosec, frame_id length


_BE_STAMP = struct.Struct('>iII')


_LE_CLOCK = struct.Struct('<iI')


_BE_CLOCK = struct.Struct('>iI')


def float64_from_cdr(data: bytes) -> float:
    """The value of a serialized std_msgs/Float64 (for ``raw=True`` subscriptions)."""
    return (_LE_DOUBLE if data[1] == 1 else _BE_DOUBLE).unpack_from(data, 4)[0]


def force_from_cdr(data: bytes) -> tuple[int, float]:
    """(``header.stamp`` in ns, ``wrench.force.x``) of a serialized
    geometry_msgs/WrenchStamped: the two values a lockstep node needs of a force sample."""
    if data[1] == 1:
        sec, nanosec, length = _LE_STAMP.unpack_from(data, 4)
        (fx,) = _LE_DOUBLE.unpack_from(data, 4 + ((12 + length + 7) & ~7))
    else:
        sec, nanosec, length = _BE_STAMP.unpack_from(data, 4)
        (fx,) = _BE_DOUBLE.unpack_from(data, 4 + ((12 + length + 7) & ~7))
    return sec * 1_000_000_000 + nanosec, fx


def clock_from_cdr(data: bytes) -> int:
    """The time (ns) of a serialized rosgraph_msgs/Clock."""
    sec, nanosec = (_LE_CLOCK if data[1] == 1 else _BE_CLOCK).unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def wrench_stamped_from_cdr(data: bytes) -> tuple[int, int, str, tuple[float, ...]]:
    """A serialized geometry_msgs/WrenchStamped as ``(sec, nanosec, frame_id, (fx, fy,
    fz, tx, ty, tz))``, ~10x faster than deserializing the message (``raw=True``)."""
    end = '<' if data[1] == 1 else '>'
    sec, nanosec, length = struct.unpack_from(end + 'iII', data, 4)
    frame_id = data[16:16 + max(0, length - 1)].decode('utf-8')
    offset = 12 + length                      # CDR offsets count from after the header
    offset = (offset + 7) & ~7
    return sec, nanosec, frame_id, struct.unpack_from(end + '6d', data, 4 + offset)
