"""Write rosbag2 bag directories (metadata.yaml + one .mcap), as ROS 2 Jazzy's rosbag2 does.

Two ways in:

- vectorized series (:meth:`BagWriter.write_float64_series`, ``write_wrench_force_series``,
  ``write_clock_series``): a whole signal packed by numpy into MCAP message records, one
  topic per chunk, for simulators, importers and tests; a topic takes one series (a second
  one, which would interleave with the first, is refused);
- streaming (:meth:`BagWriter.write_raw`): one serialized CDR message at a time, as the
  recorder node receives them from rclpy ``raw=True`` subscriptions.

Two safety modes:

- ``atomic=True`` (default, for the CLI): everything goes to ``<dir>.partial``, renamed to
  ``<dir>`` on a clean close; an exception or a kill leaves no ``<dir>``;
- ``crash_safe=True`` (the recorder, implies ``atomic=False``): the bag is written in place
  and, after every chunk, a complete provisional summary section and footer are written
  behind the last chunk (the next chunk overwrites them) and ``metadata.yaml`` is refreshed.
  A SIGKILL therefore leaves a valid, indexed bag holding every flushed chunk: at most the
  chunk being filled (and at most ``flush_interval_s`` of data) is lost. In the rare case of
  a kill in the middle of that one write, :func:`~piezo_force_control.bag.repair.repair_bag`
  rebuilds the summary from the chunks.

The file layout follows the MCAP ``ros2`` profile: ``ros2msg`` schemas with the full
dependent definitions, ``cdr`` channels carrying ``offered_qos_profiles`` and
``topic_type_hash`` metadata, zstd (or lz4/none) chunks with CRCs and message indexes, a
``rosbag2`` metadata record, and a summary with schemas, channels, chunk indexes, statistics
and summary offsets.
"""
from __future__ import annotations

import os
import shutil
import threading
import time
import zlib
from array import array
from dataclasses import dataclass, field

import numpy as np

from .. import __version__, contract
from ..errors import InputError
from . import _mcap as M
from . import cdr
from .metadata import TopicEntry, bag_info, dump_yaml, qos_string, write_metadata
from .msgdefs import default_qos_profiles, message_definition, normalize_type

DEFAULT_CHUNK_SIZE = 768 * 1024        # bytes of uncompressed records (mcap-cpp's default)
_COMPRESSIONS = ('zstd', 'lz4', '')


@dataclass
class _Channel:
    id: int
    topic: str
    msg_type: str
    schema_id: int
    qos: list[dict]
    type_hash: str
    count: int = 0
    seq: int = 0
    start_ns: int = 2**63 - 1
    end_ns: int = 0


@dataclass
class _OpenChunk:
    data: bytearray = field(default_factory=bytearray)
    start_ns: int = 2**63 - 1
    end_ns: int = 0
    index: dict[int, array] = field(default_factory=dict)   # channel -> [t0, off0, t1, ...]


def _compressor(name: str, level: int | None):
    if name == 'zstd':
        import zstandard
        cctx = zstandard.ZstdCompressor(level=3 if level is None else level)
        return cctx.compress
    if name == 'lz4':
        import lz4.frame
        return lambda data: lz4.frame.compress(
            bytes(data), compression_level=0 if level is None else level)
    return bytes


class BagWriter:
    """A rosbag2 bag directory being written (context manager).

    Parameters
    ----------
    path_dir : str or PathLike
        The bag directory to create (like ``ros2 bag record -o``). Must not exist unless
        ``overwrite``.
    compression : {'zstd', 'lz4', ''}
        MCAP chunk compression.
    chunk_size : int
        Uncompressed bytes per chunk (what a SIGKILL can lose at most in ``crash_safe``).
    atomic : bool
        Write into ``<path_dir>.partial`` and rename on a clean close.
    crash_safe : bool
        Keep the bag readable at all times (provisional summary + metadata.yaml after every
        chunk); for recorders. Implies ``atomic=False``.
    flush_interval_s : float or None
        In ``crash_safe`` mode, also close the open chunk once it is this old (wall clock, s),
        so a slow topic does not sit unflushed.
    compression_level : int, optional
        zstd level (default 3) or lz4 level.
    overwrite : bool
        Replace an existing ``path_dir``.
    custom_data : dict, optional
        ``custom_data`` of metadata.yaml (str -> str).
    file_name : str, optional
        Name of the .mcap inside the directory (default ``<dirname>_0.mcap``, as rosbag2).
    """

    def __init__(self, path_dir, compression: str = 'zstd',
                 chunk_size: int = DEFAULT_CHUNK_SIZE, *, atomic: bool = True,
                 crash_safe: bool = False, flush_interval_s: float | None = 1.0,
                 compression_level: int | None = None, overwrite: bool = False,
                 custom_data: dict[str, str] | None = None, ros_distro: str = 'jazzy',
                 file_name: str | None = None):
        if compression not in _COMPRESSIONS:
            raise InputError(f'compression: must be one of zstd, lz4 or "", got {compression!r}')
        if int(chunk_size) < 1024:
            raise InputError(f'chunk_size: must be >= 1024 bytes, got {chunk_size}')
        self.path = os.path.abspath(os.fspath(path_dir)).rstrip(os.sep)
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.crash_safe = bool(crash_safe)
        self.atomic = bool(atomic) and not self.crash_safe
        self.flush_interval_s = flush_interval_s if self.crash_safe else None
        self.custom_data = dict(custom_data or {})
        self.ros_distro = ros_distro
        self._overwrite = overwrite
        self._compress = _compressor(compression, compression_level)
        self._lock = threading.RLock()
        self._closed = False
        self._work_dir = self.path + '.partial' if self.atomic else self.path
        name = file_name or os.path.basename(self.path) + '_0.mcap'
        if not name.endswith('.mcap') or os.sep in name:
            raise InputError(f'file_name: must be a plain name ending in .mcap, got {name!r}')
        self.file_name = name

        if os.path.exists(self.path) and not overwrite:
            raise InputError(f'{self.path}: already exists (pass overwrite=True to replace it)')
        if os.path.exists(self._work_dir):
            shutil.rmtree(self._work_dir)
        os.makedirs(self._work_dir)
        self.mcap_path = os.path.join(self._work_dir, self.file_name)
        self._fd = os.open(self.mcap_path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)

        self._schemas: dict[str, int] = {}
        self._schema_records = bytearray()
        self._channels: dict[str, _Channel] = {}
        self._channel_records = bytearray()
        self._chunk_indexes = bytearray()
        self._metadata_indexes = bytearray()
        self._metadata_count = 0
        self._chunk_count = 0
        self._chunk = _OpenChunk()
        self._chunk_opened = time.monotonic()
        self._start_ns = 2**63 - 1
        self._end_ns = 0
        self._count = 0

        head = M.MAGIC + M.header('ros2', f'piezo_force_control {__version__} (rosbag2 mcap)')
        os.pwrite(self._fd, head, 0)
        self._data_end = len(head)
        if self.crash_safe:
            # rosbag2 reads a bare .mcap's version from this record; without it, it would
            # parse the channels' QoS strings as version 8 (integers) and fail.
            self._append_rosbag2_record()
            self._refresh_metadata()

    # ------------------------------------------------------------ context manager
    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and self.atomic:
            self.abort()
        else:
            self.close()

    # ------------------------------------------------------------ topics
    def add_topic(self, topic: str, msg_type: str, *, qos_profiles: list[dict] | None = None,
                  definition: str | None = None, type_hash: str | None = None) -> int:
        """Register ``topic`` (idempotent) and return its channel id.

        ``definition`` (full ros2msg text) and ``type_hash`` override the lookup of the
        ``.msg`` files; ``qos_profiles`` is the list of offered QoS dicts rosbag2 stores
        (default: one reliable/volatile profile, as recorded from a default publisher).

        Raises
        ------
        InputError
            Empty topic name, a type registered differently before, or a type whose
            definition cannot be found.
        """
        with self._lock:
            self._check_open()
            if not topic or not isinstance(topic, str):
                raise InputError(f'topic: must be a non-empty name, got {topic!r}')
            full_type = normalize_type(msg_type)
            existing = self._channels.get(topic)
            if existing is not None:
                if existing.msg_type != full_type:
                    raise InputError(f'{topic}: already recorded as {existing.msg_type}, '
                                     f'not {full_type}')
                return existing.id
            if definition is None:
                msgdef = message_definition(full_type)
                definition, found_hash = msgdef.text, msgdef.type_hash
            else:
                found_hash = ''
            type_hash = found_hash if type_hash is None else type_hash
            schema_id = self._schemas.get(full_type)
            new_records = b''
            if schema_id is None:
                schema_id = len(self._schemas) + 1
                self._schemas[full_type] = schema_id
                rec = M.schema(schema_id, full_type, 'ros2msg', definition.encode('utf-8'))
                self._schema_records += rec
                new_records += rec
            qos = default_qos_profiles() if qos_profiles is None else list(qos_profiles)
            ch = _Channel(len(self._channels) + 1, topic, full_type, schema_id, qos, type_hash)
            rec = M.channel(ch.id, schema_id, topic, 'cdr',
                            {'offered_qos_profiles': qos_string(qos),
                             'topic_type_hash': type_hash})
            self._channels[topic] = ch
            self._channel_records += rec
            new_records += rec
            # Schema and channel go to the data section before the chunk that uses them.
            self._append(new_records)
            if self.crash_safe:
                self._refresh_metadata()
            return ch.id

    # ------------------------------------------------------------ streaming
    def write_raw(self, topic: str, msg_type: str, cdr_bytes, log_time_ns: int,
                  publish_time_ns: int | None = None) -> None:
        """Append one serialized message (CDR with its 4-byte encapsulation header).

        ``log_time_ns``: receive time (sim time when simulating), ns >= 0.
        """
        with self._lock:
            ch = self._channels.get(topic)
            if ch is None or ch.msg_type != msg_type:
                if ch is None or normalize_type(msg_type) != ch.msg_type:
                    self.add_topic(topic, msg_type)
                ch = self._channels[topic]
            if self._closed:
                self._check_open()
            log_time_ns = int(log_time_ns)
            if log_time_ns < 0:
                raise InputError(f'{topic}: log time must be >= 0 ns, got {log_time_ns}')
            pub = log_time_ns if publish_time_ns is None else int(publish_time_ns)
            chunk = self._chunk
            data = chunk.data
            offset = len(data)
            data += M.MESSAGE_PREFIX.pack(M.OP_MESSAGE, 22 + len(cdr_bytes), ch.id,
                                          ch.seq & 0xFFFFFFFF, log_time_ns, pub)
            data += cdr_bytes
            ch.seq += 1
            ch.count += 1
            if log_time_ns < ch.start_ns:
                ch.start_ns = log_time_ns
            if log_time_ns > ch.end_ns:
                ch.end_ns = log_time_ns
            if log_time_ns < chunk.start_ns:
                chunk.start_ns = log_time_ns
            if log_time_ns > chunk.end_ns:
                chunk.end_ns = log_time_ns
            idx = chunk.index.get(ch.id)
            if idx is None:
                idx = chunk.index[ch.id] = array('Q')
            idx.append(log_time_ns)
            idx.append(offset)
            if len(data) >= self.chunk_size:
                self._flush_open_chunk()
            elif (self.flush_interval_s is not None
                  and time.monotonic() - self._chunk_opened >= self.flush_interval_s):
                self._flush_open_chunk()

    def flush(self) -> None:
        """Close the open chunk now (in ``crash_safe`` mode it is then safe on disk)."""
        with self._lock:
            self._check_open()
            self._flush_open_chunk()

    # ------------------------------------------------------------ vectorized series
    def write_float64_series(self, topic: str, t_s, values) -> None:
        """A whole ``std_msgs/msg/Float64`` signal: ``values[k]`` logged at ``t_s[k]`` (s).

        NaN values are stored as NaN.
        """
        t_ns = cdr.seconds_to_ns(t_s, f'{topic}: t_s')
        values = np.asarray(values, dtype=np.float64).ravel()
        if values.size != t_ns.size:
            raise InputError(f'{topic}: {values.size} values for {t_ns.size} times')
        self._write_series(topic, cdr.FLOAT64, t_ns,
                           lambda cid, seq, sl: cdr.float64_records(cid, seq, t_ns[sl],
                                                                    values[sl]),
                           cdr.FLOAT64_DTYPE.itemsize)

    def write_wrench_force_series(self, topic: str, t_s, fx, frame_id: str = '', *,
                                  fy=None, fz=None, torque=None) -> None:
        """A ``geometry_msgs/msg/WrenchStamped`` signal: force ``fx`` (N) on ``wrench.force.x``,
        ``header.stamp`` = log time = ``t_s`` (s). ``fy``, ``fz`` (N) and ``torque`` ((n, 3),
        N m) default to 0.
        """
        t_ns = cdr.seconds_to_ns(t_s, f'{topic}: t_s')
        n = t_ns.size
        wrench = np.zeros((n, 6))
        for col, arr in ((0, fx), (1, fy), (2, fz)):
            if arr is not None:
                arr = np.asarray(arr, dtype=np.float64).ravel()
                if arr.size != n:
                    raise InputError(f'{topic}: {arr.size} force samples for {n} times')
                wrench[:, col] = arr
        if torque is not None:
            torque = np.asarray(torque, dtype=np.float64).reshape(-1, 3)
            if torque.shape[0] != n:
                raise InputError(f'{topic}: {torque.shape[0]} torque samples for {n} times')
            wrench[:, 3:] = torque
        itemsize = cdr.wrench_dtype(frame_id).itemsize
        self._write_series(topic, cdr.WRENCH_STAMPED, t_ns,
                           lambda cid, seq, sl: cdr.wrench_records(cid, seq, t_ns[sl], t_ns[sl],
                                                                   wrench[sl], frame_id),
                           itemsize)

    def write_clock_series(self, t_s, topic: str = contract.CLOCK.name) -> None:
        """``rosgraph_msgs/msg/Clock`` messages with clock = log time = ``t_s`` (s)."""
        t_ns = cdr.seconds_to_ns(t_s, f'{topic}: t_s')
        self._write_series(topic, cdr.CLOCK, t_ns,
                           lambda cid, seq, sl: cdr.clock_records(cid, seq, t_ns[sl]),
                           cdr.CLOCK_DTYPE.itemsize)

    def _write_series(self, topic, msg_type, t_ns, make, itemsize) -> None:
        with self._lock:
            self._check_open()
            cid = self.add_topic(topic, msg_type)
            ch = self._channels[topic]
            if ch.count:
                raise InputError(f'{topic}: already holds {ch.count} messages (one series '
                                 f'per topic: two would interleave)')
            self._flush_open_chunk()
            n = t_ns.size
            if n == 0:
                return
            per_chunk = max(1, self.chunk_size // itemsize)
            for start in range(0, n, per_chunk):
                sl = slice(start, min(n, start + per_chunk))
                rec = make(cid, ch.seq, sl)
                raw = rec.tobytes()
                logs = t_ns[sl]
                pairs = np.empty((logs.size, 2), dtype='<u8')
                pairs[:, 0] = logs
                pairs[:, 1] = np.arange(logs.size, dtype=np.uint64) * itemsize
                lo, hi = int(logs.min()), int(logs.max())
                ch.seq += logs.size
                ch.count += logs.size
                ch.start_ns = min(ch.start_ns, lo)
                ch.end_ns = max(ch.end_ns, hi)
                self._emit_chunk(raw, lo, hi, {cid: pairs.tobytes()})

    # ------------------------------------------------------------ chunks and file
    def _check_open(self) -> None:
        if self._closed:
            raise InputError(f'{self.path}: bag writer is already closed')

    def _flush_open_chunk(self) -> None:
        chunk = self._chunk
        self._chunk = _OpenChunk()
        self._chunk_opened = time.monotonic()
        if not chunk.data:
            return
        self._emit_chunk(bytes(chunk.data), chunk.start_ns, chunk.end_ns,
                         {cid: idx.tobytes() for cid, idx in chunk.index.items()})

    def _emit_chunk(self, raw: bytes, start_ns: int, end_ns: int,
                    index: dict[int, bytes]) -> None:
        compressed = self._compress(raw)
        chunk_rec = M.chunk(start_ns, end_ns, raw, self.compression, compressed,
                            zlib.crc32(raw))
        chunk_offset = self._data_end
        out = bytearray(chunk_rec)
        index_offsets = {}
        for cid in sorted(index):
            index_offsets[cid] = chunk_offset + len(out)
            out += M.message_index(cid, index[cid])
        self._chunk_indexes += M.chunk_index(
            start_ns, end_ns, chunk_offset, len(chunk_rec), index_offsets,
            len(out) - len(chunk_rec), self.compression, len(compressed), len(raw))
        self._chunk_count += 1
        n = sum(len(p) // 16 for p in index.values())
        self._count += n
        self._start_ns = min(self._start_ns, start_ns)
        self._end_ns = max(self._end_ns, end_ns)
        self._append(out)
        if self.crash_safe:
            self._refresh_metadata()

    def _append(self, data: bytes) -> None:
        """Write data-section records at the end of the data (plus the provisional tail)."""
        if not data:
            return
        if self.crash_safe:
            tail = self._summary_tail(self._data_end + len(data))
            os.pwrite(self._fd, bytes(data) + tail, self._data_end)
        else:
            os.pwrite(self._fd, bytes(data), self._data_end)
        self._data_end += len(data)

    def _append_rosbag2_record(self) -> None:
        """A ``rosbag2`` metadata record (serialized bag metadata), as rosbag2 writes."""
        record = M.metadata('rosbag2', {'serialized_metadata':
                                        dump_yaml(self._info(flushed_only=False))})
        offset = self._data_end
        self._metadata_indexes += M.metadata_index(offset, len(record), 'rosbag2')
        self._metadata_count += 1
        self._append(record)

    def _summary_tail(self, data_end: int) -> bytes:
        """DataEnd + summary section + summary offsets + footer + magic for ``data_end``."""
        out = bytearray(M.data_end(0))
        summary_start = data_end + len(out)
        groups = []

        def group(opcode, records):
            if records:
                groups.append((opcode, data_end + len(out), len(records)))
                out.extend(records)

        group(M.OP_SCHEMA, self._schema_records)
        group(M.OP_CHANNEL, self._channel_records)
        group(M.OP_CHUNK_INDEX, self._chunk_indexes)
        group(M.OP_METADATA_INDEX, self._metadata_indexes)
        counts = {ch.id: ch.count - self._open_count(ch.id) for ch in self._channels.values()}
        stats = M.statistics(sum(counts.values()), len(self._schemas), len(self._channels),
                             self._metadata_count, self._chunk_count,
                             self._start_ns if self._count else 0,
                             self._end_ns if self._count else 0, counts)
        group(M.OP_STATISTICS, stats)
        summary_offset_start = data_end + len(out)
        for opcode, start, length in groups:
            out += M.summary_offset(opcode, start, length)
        footer_head = M.RECORD_PREFIX.pack(M.OP_FOOTER, 20) + M.U64.pack(summary_start) \
            + M.U64.pack(summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(bytes(out[summary_start - data_end:])))
        out += footer_head + M.U32.pack(crc) + M.MAGIC
        return bytes(out)

    def _open_count(self, cid: int) -> int:
        idx = self._chunk.index.get(cid)
        return len(idx) // 2 if idx is not None else 0

    def _info(self, flushed_only: bool) -> dict:
        topics = []
        for ch in self._channels.values():
            count = ch.count - (self._open_count(ch.id) if flushed_only else 0)
            topics.append(TopicEntry(ch.topic, ch.msg_type, count, ch.qos, ch.type_hash))
        count = sum(t.count for t in topics)
        files = [{'path': self.file_name, 'start_ns': self._start_ns, 'end_ns': self._end_ns,
                  'count': count}]
        return bag_info(files, topics, self._start_ns, self._end_ns,
                        custom_data=self.custom_data, ros_distro=self.ros_distro)

    def _refresh_metadata(self) -> None:
        write_metadata(self._work_dir, self._info(flushed_only=True))

    # ------------------------------------------------------------ close / abort
    @property
    def message_count(self) -> int:
        """Messages written so far (including the open chunk)."""
        return sum(ch.count for ch in self._channels.values())

    @property
    def flushed_count(self) -> int:
        """Messages in closed chunks (in ``crash_safe`` mode: safe on disk)."""
        return self._count

    @property
    def chunk_count(self) -> int:
        """Chunks written so far."""
        return self._chunk_count

    def close(self) -> str:
        """Flush, write the summary, metadata.yaml and (atomic mode) rename; returns the path."""
        with self._lock:
            if self._closed:
                return self.path
            self._flush_open_chunk()
            info = self._info(flushed_only=False)
            self._append_rosbag2_record()
            tail = self._summary_tail(self._data_end)
            os.pwrite(self._fd, tail, self._data_end)
            os.ftruncate(self._fd, self._data_end + len(tail))
            os.fsync(self._fd)
            os.close(self._fd)
            write_metadata(self._work_dir, info)
            self._closed = True
            if self.atomic:
                if os.path.exists(self.path):
                    old = f'{self.path}.old{os.getpid()}'
                    os.rename(self.path, old)
                    os.rename(self._work_dir, self.path)
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    os.rename(self._work_dir, self.path)
            return self.path

    def abort(self) -> None:
        """Stop without finalizing; in atomic mode remove the partial directory."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                os.close(self._fd)
            except OSError:
                pass
            if self.atomic:
                shutil.rmtree(self._work_dir, ignore_errors=True)
