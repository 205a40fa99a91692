"""Vectorized CDR for the contract's fixed-layout messages, packed straight into MCAP records.

A ROS 2 message is stored as a 4-byte encapsulation header (``00 01 00 00`` = CDR little
endian) and the fields, each aligned to its size counted from the end of that header. For
``std_msgs/Float64``, ``rosgraph_msgs/Clock`` and ``geometry_msgs/WrenchStamped`` with one
``frame_id`` the layout is fixed, so whole series become one numpy structured array whose
bytes are the MCAP message records themselves (no per-message Python).

Decoding works the other way: given the offsets of message records in a chunk, the fields
are gathered with numpy fancy indexing (strided views where records are contiguous).
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ._mcap import MESSAGE_HEADER_SIZE, OP_MESSAGE

CDR_LE = 0x0100            # bytes 00 01 00 00 read as little-endian u32
_PREFIX = [('op', 'u1'), ('len', '<u8'), ('ch', '<u2'), ('seq', '<u4'), ('log', '<u8'),
           ('pub', '<u8')]

FLOAT64 = 'std_msgs/msg/Float64'
FLOAT32 = 'std_msgs/msg/Float32'
WRENCH_STAMPED = 'geometry_msgs/msg/WrenchStamped'
CLOCK = 'rosgraph_msgs/msg/Clock'
DECODABLE = (FLOAT64, FLOAT32, WRENCH_STAMPED, CLOCK)
WRENCH_FIELDS = ('force_x', 'force_y', 'force_z', 'torque_x', 'torque_y', 'torque_z')


def seconds_to_ns(t_s, name: str = 't_s') -> np.ndarray:
    """Times in s -> int64 ns (rounded); InputError if not finite or negative."""
    t = np.asarray(t_s, dtype=np.float64).ravel()
    if t.size and not np.all(np.isfinite(t)):
        raise InputError(f'{name}: times must be finite')
    if t.size and t.min() < 0:
        raise InputError(f'{name}: times must be >= 0 s (MCAP log time is unsigned), '
                         f'got {t.min():g}')
    return np.rint(t * 1e9).astype(np.int64)


def split_stamp(ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ns -> (sec:int32, nanosec:uint32) as builtin_interfaces/Time (nanosec in [0, 1e9))."""
    sec = np.floor_divide(ns, 1_000_000_000)
    if sec.size and (sec.max() > 2**31 - 1 or sec.min() < -2**31):
        raise InputError('stamp out of the int32 seconds range of builtin_interfaces/Time')
    return sec.astype('<i4'), (ns - sec * 1_000_000_000).astype('<u4')


def _records(dtype: np.dtype, channel_id: int, seq0: int, log_ns: np.ndarray) -> np.ndarray:
    n = log_ns.size
    rec = np.zeros(n, dtype=dtype)
    rec['op'] = OP_MESSAGE
    rec['len'] = dtype.itemsize - 9
    rec['ch'] = channel_id
    rec['seq'] = (seq0 + np.arange(n, dtype=np.int64)) & 0xFFFFFFFF
    rec['log'] = log_ns
    rec['pub'] = log_ns
    rec['enc'] = CDR_LE
    return rec


FLOAT64_DTYPE = np.dtype(_PREFIX + [('enc', '<u4'), ('data', '<f8')])
FLOAT32_DTYPE = np.dtype(_PREFIX + [('enc', '<u4'), ('data', '<f4')])
CLOCK_DTYPE = np.dtype(_PREFIX + [('enc', '<u4'), ('sec', '<i4'), ('nsec', '<u4')])


def wrench_dtype(frame_id: str) -> np.dtype:
    """Record dtype of a WrenchStamped with this ``frame_id`` (string padded to 8 bytes)."""
    raw = frame_id.encode('utf-8')
    if b'\x00' in raw:
        raise InputError(f'frame_id {frame_id!r}: must not contain NUL')
    strlen = len(raw) + 1                              # CDR strings carry their NUL
    doubles_at = -(-(12 + strlen) // 8) * 8            # align 8 after sec, nanosec, len, chars
    return np.dtype(_PREFIX + [('enc', '<u4'), ('sec', '<i4'), ('nsec', '<u4'),
                               ('slen', '<u4'), ('frame', f'S{doubles_at - 12}'),
                               ('wrench', '<f8', (6,))])


def float64_records(channel_id: int, seq0: int, log_ns: np.ndarray,
                    values: np.ndarray) -> np.ndarray:
    rec = _records(FLOAT64_DTYPE, channel_id, seq0, log_ns)
    rec['data'] = values
    return rec


def clock_records(channel_id: int, seq0: int, log_ns: np.ndarray) -> np.ndarray:
    rec = _records(CLOCK_DTYPE, channel_id, seq0, log_ns)
    rec['sec'], rec['nsec'] = split_stamp(log_ns)
    return rec


def wrench_records(channel_id: int, seq0: int, log_ns: np.ndarray, stamp_ns: np.ndarray,
                   wrench: np.ndarray, frame_id: str) -> np.ndarray:
    """``wrench``: (n, 6) force x, y, z, torque x, y, z (N, N m)."""
    dtype = wrench_dtype(frame_id)
    rec = _records(dtype, channel_id, seq0, log_ns)
    rec['sec'], rec['nsec'] = split_stamp(stamp_ns)
    raw = frame_id.encode('utf-8')
    rec['slen'] = len(raw) + 1
    rec['frame'] = raw
    rec['wrench'] = wrench
    return rec


# ---------------------------------------------------------------- decoding

def _gather(buf: np.ndarray, starts: np.ndarray, width: int) -> np.ndarray:
    """(n, width) uint8 bytes at ``starts``."""
    return buf[starts[:, None] + np.arange(width, dtype=np.int64)]


class _Records:
    """Field access to message records at ``offsets`` in ``buf``: strided views when the
    records are equally spaced (a fixed-size topic written back to back), else gathers."""

    def __init__(self, buf: np.ndarray, offsets: np.ndarray):
        self.buf = buf
        self.offsets = offsets
        n = offsets.size
        self.step = 0
        if n >= 2:
            step = int(offsets[1] - offsets[0])
            if (step > 0 and int(offsets[-1] - offsets[0]) == step * (n - 1)
                    and int(offsets[0]) + step * n <= buf.size
                    and np.all(offsets[1:] - offsets[:-1] == step)):
                self.step = step

    def field(self, at, dtype: str) -> np.ndarray:
        """Values of ``dtype`` at byte ``at`` of each record (``at``: int, or an array of
        per-record offsets)."""
        dt = np.dtype(dtype)
        if self.step and np.isscalar(at):
            view = np.ndarray((self.offsets.size,) + dt.shape, dtype=dt.base,
                              buffer=self.buf.data, offset=int(self.offsets[0]) + int(at),
                              strides=(self.step,) + ((dt.base.itemsize,) if dt.shape else ()))
            return view.copy()
        starts = self.offsets + at
        raw = _gather(self.buf, starts, dt.itemsize)
        return raw.view(dt.base).reshape((self.offsets.size,) + dt.shape)


class DecodeError(ValueError):
    """A message payload too short or malformed for its type."""


def decode(msg_type: str, buf: np.ndarray, offsets: np.ndarray) -> dict[str, np.ndarray]:
    """Fields of the message records starting at ``offsets`` (record opcode byte) in ``buf``.

    Returns a dict with ``log_ns`` (int64) and, per type: ``data`` (Float64/Float32),
    ``stamp_ns`` + the six ``WRENCH_FIELDS`` (WrenchStamped), ``clock_ns`` (Clock).
    Big-endian CDR payloads (encapsulation ``00 00``) are byte-swapped.
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    n = offsets.size
    rec = _Records(buf, offsets)
    body = MESSAGE_HEADER_SIZE + 4                      # CDR alignment origin in a record
    lengths = rec.field(1, '<u8').astype(np.int64) - 22
    big = rec.field(MESSAGE_HEADER_SIZE + 1, 'u1') == 0  # 00 00 = CDR_BE, 00 01 = CDR_LE
    any_big = bool(big.any())

    def swap(values: np.ndarray) -> np.ndarray:
        if any_big:
            values = values.copy()
            values[big] = values[big].byteswap()
        return values

    out: dict[str, np.ndarray] = {'log_ns': rec.field(15, '<u8').astype(np.int64)}
    if msg_type in (FLOAT64, FLOAT32):
        fmt = '<f8' if msg_type == FLOAT64 else '<f4'
        if n and lengths.min() < 4 + np.dtype(fmt).itemsize:
            raise DecodeError(f'{msg_type} payload shorter than '
                              f'{4 + np.dtype(fmt).itemsize} bytes')
        out['data'] = swap(rec.field(body, fmt)).astype(np.float64, copy=False)
        return out
    if msg_type == CLOCK:
        if n and lengths.min() < 12:
            raise DecodeError('rosgraph_msgs/msg/Clock payload shorter than 12 bytes')
        sec = swap(rec.field(body, '<i4')).astype(np.int64)
        nsec = swap(rec.field(body + 4, '<u4')).astype(np.int64)
        out['clock_ns'] = sec * 1_000_000_000 + nsec
        return out
    if msg_type == WRENCH_STAMPED:
        if n and lengths.min() < 4 + 12 + 1 + 48:
            raise DecodeError('geometry_msgs/msg/WrenchStamped payload too short')
        sec = swap(rec.field(body, '<i4')).astype(np.int64)
        nsec = swap(rec.field(body + 4, '<u4')).astype(np.int64)
        out['stamp_ns'] = sec * 1_000_000_000 + nsec
        slen = swap(rec.field(body + 8, '<u4')).astype(np.int64)
        doubles_at = -(-(12 + slen) // 8) * 8
        if n and np.any(doubles_at + 48 > lengths - 4):
            raise DecodeError('geometry_msgs/msg/WrenchStamped frame_id overruns the payload')
        if n and np.all(doubles_at == doubles_at[0]):
            wrench = rec.field(body + int(doubles_at[0]), '(6,)<f8')
        else:
            wrench = rec.field(body + doubles_at, '(6,)<f8')
        wrench = swap(wrench)
        for k, name in enumerate(WRENCH_FIELDS):
            out[name] = np.ascontiguousarray(wrench[:, k], dtype=np.float64)
        if n:
            start = int(offsets[0]) + body + 12
            out['frame_id'] = bytes(buf[start:start + max(0, int(slen[0]) - 1)]).decode(
                'utf-8', errors='replace')
        return out
    raise DecodeError(f'{msg_type}: no decoder')
