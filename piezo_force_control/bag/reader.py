"""Read rosbag2/MCAP recordings into numpy arrays, fast and tolerant of damage.

:func:`read_bag` takes a bag directory (``metadata.yaml`` + one or more ``.mcap``) or a bare
``.mcap`` and returns a :class:`Recording`: per topic the log times, header stamps and values
of the contract's message types (``std_msgs/Float64``, ``geometry_msgs/WrenchStamped``,
``rosgraph_msgs/Clock``; also ``std_msgs/Float32``). Other topics (``/rosout``,
``/diagnostics``, ...) are listed but not decoded.

Speed: chunk records are parsed directly. The message indexes give every message's offset,
so the fields of a whole chunk are gathered with numpy (strided views where records are
back to back); no per-message Python.

Tolerance: bags from ``ros2 bag record`` (wall-clock log times, jitter, lz4/zstd chunks, split
files), from ``rosbags``' writer, from ``mcap``'s writer. A truncated or corrupt file yields
everything that was readable plus ``problems``; ``strict=True`` turns problems into one
:class:`~piezo_force_control.errors.InputError` line saying what was still readable.
"""
from __future__ import annotations

import glob
import mmap
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..files import check_input
from . import _scan
from . import cdr
from .metadata import load_metadata

__all__ = ['TopicData', 'Recording', 'read_bag', 'resolve_topic']


@dataclass
class TopicData:
    """One decoded topic.

    Attributes
    ----------
    name : str
        Full topic name in the bag (e.g. ``/gripper1/cantilever/force``).
    msg_type : str
        ``pkg/msg/Name``.
    log_time_ns : ndarray of int64
        MCAP log time (ns): receive time, or sim time when the recorder ran on sim time.
    stamp_ns : ndarray of int64 or None
        ``header.stamp`` (ns) of stamped types (the sample time), else None.
    values : ndarray of float64
        The contract quantity: ``data`` of Float64/Float32 (V, N or m), ``wrench.force.x``
        of WrenchStamped (N), the clock (s) of Clock. NaN passes through as NaN.
    fields : dict of str to ndarray
        Every decoded field: ``force_x`` ... ``torque_z`` for WrenchStamped, ``clock`` (s)
        for Clock, ``data`` for Float64.
    frame_id : str
        ``header.frame_id`` of the first message (stamped types), else ``''``.
    """

    name: str
    msg_type: str
    log_time_ns: np.ndarray
    values: np.ndarray
    stamp_ns: np.ndarray | None = None
    fields: dict[str, np.ndarray] = field(default_factory=dict)
    frame_id: str = ''

    @property
    def count(self) -> int:
        """Number of messages."""
        return int(self.log_time_ns.size)

    @property
    def log_time(self) -> np.ndarray:
        """Log time (s since the epoch, or sim time)."""
        return self.log_time_ns * 1e-9

    @property
    def stamp(self) -> np.ndarray | None:
        """``header.stamp`` (s) for stamped types, else None."""
        return None if self.stamp_ns is None else self.stamp_ns * 1e-9

    @property
    def time_ns(self) -> np.ndarray:
        """Sample time (ns): the header stamp if the type has one, else the log time."""
        return self.log_time_ns if self.stamp_ns is None else self.stamp_ns

    @property
    def time(self) -> np.ndarray:
        """Sample time (s): the header stamp if the type has one, else the log time."""
        return self.time_ns * 1e-9

    def __len__(self) -> int:
        return self.count


@dataclass
class Recording:
    """What :func:`read_bag` read.

    Attributes
    ----------
    path : str
        The bag directory or file as given.
    files : list of str
        The .mcap files read.
    topics : dict of str to TopicData
        Decoded topics by full name.
    types : dict of str to str
        Every topic in the bag (decoded or not) -> its type.
    counts : dict of str to int
        Every topic -> messages found (readable part).
    skipped : dict of str to str
        Topics present but not decoded (type without decoder, or not requested) -> type.
    problems : list of str
        One line per damage found (truncation, corrupt chunk, missing file, ...).
    namespace : str or None
        The namespace given to :func:`read_bag`; relative names resolve under it.
    """

    path: str
    files: list[str] = field(default_factory=list)
    topics: dict[str, TopicData] = field(default_factory=dict)
    types: dict[str, str] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    namespace: str | None = None

    def resolve(self, topic: str, namespace: str | None = None,
                namespace_label: str = 'namespace') -> str:
        """Full name of ``topic`` (relative names match as suffix, under ``namespace`` or
        the recording's own); InputError if absent or ambiguous."""
        return resolve_topic(topic, list(self.types), self.path,
                             namespace if namespace is not None else self.namespace,
                             self.problems, namespace_label=namespace_label)

    def __getitem__(self, topic: str) -> TopicData:
        name = self.resolve(topic)
        if name not in self.topics:
            raise InputError(f'{self.path}: topic {name} ({self.types[name]}) was not decoded '
                             f'(decodable types: {", ".join(cdr.DECODABLE)})')
        return self.topics[name]

    def __contains__(self, topic: str) -> bool:
        try:
            return self.resolve(topic) in self.topics
        except InputError:
            return False

    def get(self, topic: str, default=None):
        """The topic's data, or ``default`` if absent or ambiguous."""
        try:
            return self[topic]
        except InputError:
            return default

    @property
    def start_ns(self) -> int:
        """Earliest log time of the decoded topics (ns), 0 if none."""
        starts = [int(t.log_time_ns.min()) for t in self.topics.values() if t.count]
        return min(starts) if starts else 0

    @property
    def end_ns(self) -> int:
        """Latest log time of the decoded topics (ns), 0 if none."""
        ends = [int(t.log_time_ns.max()) for t in self.topics.values() if t.count]
        return max(ends) if ends else 0

    def summary(self) -> str:
        """One line: each decoded topic with its count and time span (s from the start),
        then the messages counted (from the message indexes) on the topics not decoded."""
        t0 = self.start_ns
        parts = []
        for name, data in self.topics.items():
            if data.count:
                parts.append(f'{_short(name)} {data.count} msgs, '
                             f't={(data.log_time_ns[0] - t0) * 1e-9:.3g}..'
                             f'{(data.log_time_ns[-1] - t0) * 1e-9:.3g} s')
            else:
                parts.append(f'{_short(name)} 0 msgs')
        for name, count in self.counts.items():
            if name not in self.topics and count:
                parts.append(f'{_short(name)} {count} msgs')
        return '; '.join(parts) if parts else 'nothing'


def _short(name: str) -> str:
    return name[1:] if name.startswith('/') and name.count('/') > 1 else name


#: what a ROS namespace may hold besides its / separators: letters, digits and _
_NAMESPACE_CHARS = frozenset('abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ'
                             '0123456789_/')


def _check_namespace(namespace: str, where: str, label: str) -> None:
    """InputError unless ``namespace`` is a ROS namespace (``/gripper1``, ``robot/arm``)."""
    bad = ''.join(sorted(set(namespace) - _NAMESPACE_CHARS))
    parts = namespace.strip('/').split('/')
    if bad:
        why = f'{bad!r} not allowed'
    elif namespace.strip('/') and not all(parts):
        why = 'an empty part'
    elif any(p[:1].isdigit() for p in parts):
        why = 'a part starts with a digit'
    else:
        return
    raise InputError(f'{where}: {label} {namespace!r} is not a ROS namespace ({why}; '
                     f'letters, digits and _ separated by /, e.g. /gripper1)')


def resolve_topic(topic: str, names: list[str], where: str = 'bag',
                  namespace: str | None = None, problems: list[str] | None = None, *,
                  namespace_label: str = 'namespace') -> str:
    """Match ``topic`` against the bag's topic ``names``.

    An absolute name (``/clock``) must match exactly; a relative one (``cantilever/force``)
    matches every name ending in ``/cantilever/force``, so namespaced bags are found. With
    ``namespace`` (``/gripper1``) only ``<namespace>/<topic>`` matches.

    ``namespace_label`` is how the messages name the namespace (a command line passes its
    option, ``--namespace``).

    Raises
    ------
    InputError
        No match (the message lists the topics there are; under a namespace, where the
        topic is instead), several (lists candidates), a namespace that is not one.
    """
    query = topic.strip()
    canon = {('/' + n.lstrip('/')): n for n in names}
    if namespace:
        _check_namespace(namespace, where, namespace_label)
        ns = '/' + namespace.strip('/')
        if query.startswith('/') or ('/' + query).startswith(ns + '/'):
            wanted = '/' + query.lstrip('/')        # absolute, or already under ns
        else:
            wanted = f'{ns}/{query}'
        candidates = [canon[c] for c in canon if c == wanted or c == '/' + wanted.lstrip('/')]
    elif query.startswith('/'):
        candidates = [canon[c] for c in canon if c == query]
    else:
        suffix = '/' + query.strip('/')
        candidates = [canon[c] for c in canon if c == suffix or c.endswith(suffix)]
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        listing = ', '.join(sorted(names)) or 'none'
        damage = f' (file damaged: {problems[0]})' if problems else ''
        if namespace and not query.startswith('/') and ns != '/':
            relative = query.strip('/')
            if relative.startswith(ns.lstrip('/') + '/'):
                relative = relative[len(ns):]
            suffix = '/' + relative
            elsewhere = sorted({c[:-len(suffix)] or '/' for c in canon
                                if c == suffix or c.endswith(suffix)})
            where_else = (f'{relative} is under {", ".join(elsewhere)}' if elsewhere else
                          f'no namespace holds {relative}')
            raise InputError(f'{where}: {namespace_label} {namespace}: no topic {wanted} in '
                             f'the bag ({where_else}; topics in the bag: {listing}){damage}')
        raise InputError(f'{where}: no topic {query!r}; topics in the bag: {listing}{damage}')
    raise InputError(f'{where}: topic {query!r} is ambiguous: {", ".join(sorted(candidates))}'
                     f' (give the namespace or the full name)')


# ---------------------------------------------------------------- files of a bag

def _bag_files(path: str, problems: list[str]) -> tuple[list[str], dict | None]:
    """(.mcap files in order, metadata.yaml mapping or None)."""
    if os.path.isdir(path):
        info = None
        files: list[str] = []
        if os.path.exists(os.path.join(path, 'metadata.yaml')):
            try:
                info = load_metadata(path)
                listed = info.get('relative_file_paths') or [
                    f.get('path') for f in info.get('files') or [] if isinstance(f, dict)]
                for rel in listed or []:
                    candidate = os.path.join(path, os.path.basename(str(rel)))
                    if os.path.exists(candidate):
                        files.append(candidate)
                    elif os.path.exists(candidate + '.zstd'):
                        files.append(candidate + '.zstd')
                    else:
                        problems.append(f'{candidate}: listed in metadata.yaml but missing')
                if info.get('storage_identifier', 'mcap') not in ('mcap', None):
                    raise InputError(f'{path}: storage {info.get("storage_identifier")!r} '
                                     f'is not supported (only mcap)')
            except InputError as exc:
                if 'not supported' in str(exc):
                    raise
                problems.append(str(exc))
                info = None
        if not files:
            files = sorted(glob.glob(os.path.join(path, '*.mcap'))
                           + glob.glob(os.path.join(path, '*.mcap.zstd')))
        if not files:
            raise InputError(f'{path}: no .mcap file in the bag directory')
        return files, info
    if os.path.isfile(path):
        return [path], None
    raise InputError(f'{path}: no such bag directory or .mcap file')


def _expected_counts(info: dict | None, file_name: str, n_files: int) -> dict | None:
    """Messages metadata.yaml says the file holds: per topic (single-file bags) or
    ``{None: total}`` for one file of a split bag; None if unknown."""
    if not info:
        return None
    try:
        if n_files == 1:
            out = {}
            for item in info.get('topics_with_message_count') or []:
                meta = item['topic_metadata']
                out[(meta['name'], str(meta.get('type', '')))] = int(item['message_count'])
            return out or None
        for entry in info.get('files') or []:
            if os.path.basename(str(entry.get('path', ''))) in (
                    file_name, file_name.removesuffix('.zstd')):
                return {None: int(entry.get('message_count'))}
    except (TypeError, ValueError, KeyError, AttributeError):
        return None
    return None


def _open_bytes(path: str, stack: list):
    """(mmap of the file, its fd) (``.mcap.zstd``: decompressed to a temporary file first).

    The mmap serves the record headers and indexes; chunk payloads are read with
    ``os.pread`` so that their pages do not stay mapped (resident) while decoding.
    """
    check_input(path, 'MCAP file')
    if path.endswith('.zstd'):
        import zstandard
        tmp = tempfile.TemporaryFile()
        with open(path, 'rb') as src:
            zstandard.ZstdDecompressor().copy_stream(src, tmp)
        tmp.flush()
        stack.append(tmp)
        fileno = tmp.fileno()
    else:
        stream = open(path, 'rb')
        stack.append(stream)
        fileno = stream.fileno()
    if os.fstat(fileno).st_size == 0:
        return b'', fileno
    mm = mmap.mmap(fileno, 0, access=mmap.ACCESS_READ)
    stack.append(mm)
    return mm, fileno


# ---------------------------------------------------------------- decoding

class _Accumulator:
    """Decoded arrays per topic, written into arrays preallocated from the message indexes
    (no concatenation copy), time-sorted at the end if needed."""

    def __init__(self, requested: set[str] | None = None,
                 capacity: dict[str, int] | None = None):
        self.parts: dict[str, list[dict]] = {}
        self.buffers: dict[str, list] = {}        # topic -> [arrays, fill]
        self.types: dict[str, str] = {}
        self.frame_ids: dict[str, str] = {}
        self.requested = requested
        self.capacity = capacity or {}

    def add(self, topic: str, msg_type: str, decoded: dict) -> None:
        self.types[topic] = msg_type
        if 'frame_id' in decoded:
            self.frame_ids.setdefault(topic, decoded['frame_id'])
        arrays = {k: v for k, v in decoded.items() if k != 'frame_id'}
        n = len(arrays['log_ns'])
        buf = self.buffers.get(topic)
        if buf is None and topic not in self.parts and self.capacity.get(topic, 0) >= n > 0:
            buf = self.buffers[topic] = [
                {k: np.empty(self.capacity[topic], v.dtype) for k, v in arrays.items()}, 0]
        if buf is not None:
            store, fill = buf
            if fill + n <= store['log_ns'].size and store.keys() == arrays.keys():
                for k, v in arrays.items():
                    store[k][fill:fill + n] = v
                buf[1] = fill + n
                return
            self.parts[topic] = [{k: a[:fill] for k, a in store.items()}]   # overflow
            del self.buffers[topic]
        self.parts.setdefault(topic, []).append(arrays)

    def _arrays(self, topic: str) -> dict[str, np.ndarray]:
        if topic in self.buffers:
            store, fill = self.buffers.pop(topic)
            return {k: a[:fill] for k, a in store.items()}
        parts = self.parts.pop(topic, [])
        if not parts:
            return {}
        if len(parts) == 1:
            return parts[0]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def build(self, topic: str) -> TopicData:
        msg_type = self.types[topic]
        cat = self._arrays(topic)
        log = np.asarray(cat.pop('log_ns', np.zeros(0, np.int64)), dtype=np.int64)
        if log.size > 1 and np.any(log[1:] < log[:-1]):
            order = np.argsort(log, kind='stable')
            log = log[order]
            cat = {k: v[order] for k, v in cat.items()}
        stamp = cat.pop('stamp_ns', None)
        if msg_type in (cdr.FLOAT64, cdr.FLOAT32):
            values = cat.get('data', np.zeros(0))
            fields = {'data': values}
        elif msg_type == cdr.WRENCH_STAMPED:
            fields = {k: cat.get(k, np.zeros(0)) for k in cdr.WRENCH_FIELDS}
            values = fields['force_x']
            if stamp is None:
                stamp = np.zeros(0, np.int64)
        else:   # Clock
            clock_ns = np.asarray(cat.get('clock_ns', np.zeros(0, np.int64)), dtype=np.int64)
            values = clock_ns * 1e-9
            fields = {'clock': values, 'clock_ns': clock_ns}
        return TopicData(topic, msg_type, log, np.asarray(values, dtype=np.float64),
                         None if stamp is None else np.asarray(stamp, dtype=np.int64), fields,
                         self.frame_ids.get(topic, ''))


def _decode_chunk(mm, fd: int, chunk: _scan.ChunkInfo, wanted: dict[int, tuple[str, str]],
                  scan: _scan.FileScan, acc: _Accumulator, counts: dict[int, int]) -> None:
    raw = _scan.decompress(mm, chunk, fd)
    buf = np.frombuffer(raw, dtype=np.uint8)
    per_channel: dict[int, np.ndarray] = {}
    usable = bool(chunk.index)
    if usable:
        for cid, (poff, nbytes) in chunk.index.items():
            pairs = np.frombuffer(os.pread(fd, nbytes, poff), dtype='<u8')
            offs = pairs[1::2].astype(np.int64)
            if offs.size > 1 and np.any(offs[1:] < offs[:-1]):
                offs.sort()
            if offs.size and (offs[0] < 0 or offs[-1] + 31 > buf.size
                              or np.any(buf[offs] != 5)
                              or np.any(buf[offs + 9] + 256 * buf[offs + 10].astype(np.int64)
                                        != cid)):
                usable = False
                break
            per_channel[cid] = offs
    unknown = [cid for cid in per_channel if cid not in scan.channels]
    if not usable or unknown:
        off, cids, schemas, channels, error = _scan.walk_records(raw, 0, len(raw))
        for sid, value in schemas.items():
            scan.schemas.setdefault(sid, value)
        for cid, value in channels.items():
            scan.channels.setdefault(cid, value)
        if error:
            raise ValueError(f'records: {error}')
        if not usable:
            per_channel = {int(c): off[cids == c] for c in np.unique(cids)}
        wanted.update(_wanted_channels(scan, acc.requested))
    for cid, offs in per_channel.items():
        counts[cid] = counts.get(cid, 0) + int(offs.size)
        if cid in wanted and offs.size:
            topic, msg_type = wanted[cid]
            acc.add(topic, msg_type, cdr.decode(msg_type, buf, offs))


def _wanted_channels(scan: _scan.FileScan, requested: set[str] | None) -> dict[int, tuple]:
    out = {}
    for cid, (sid, topic, enc, _) in scan.channels.items():
        msg_type = scan.schemas.get(sid, ('', '', b''))[0]
        if enc != 'cdr' or msg_type not in cdr.DECODABLE:
            continue
        if requested is None or topic in requested:
            out[cid] = (topic, msg_type)
    return out


def _discover_channels(mm, fd: int, scan: _scan.FileScan) -> None:
    """Schemas/channels written inside chunks (rosbags' writer does that) when the file
    has no usable summary: walk the chunks whose messages use channels not yet known."""
    for chunk in scan.chunks:
        present = _chunk_channels(chunk)
        if present is not None and all(c in scan.channels for c in present):
            continue
        try:
            raw = _scan.decompress(mm, chunk, fd)
        except ValueError:
            continue
        _, _, schemas, channels, _ = _scan.walk_records(raw, 0, len(raw))
        for sid, value in schemas.items():
            scan.schemas.setdefault(sid, value)
        for cid, value in channels.items():
            scan.channels.setdefault(cid, value)


def _capacity(scans) -> dict[str, int]:
    """Messages per topic according to the message indexes (for preallocation)."""
    out: dict[str, int] = {}
    for _, _, mm, scan in scans:
        for chunk in scan.chunks:
            for cid, (_, nbytes) in chunk.index.items():
                if cid in scan.channels:
                    topic = scan.channels[cid][1]
                    out[topic] = out.get(topic, 0) + nbytes // 16
    return out


def _chunk_channels(chunk: _scan.ChunkInfo) -> set[int] | None:
    return set(chunk.index) if chunk.index else None


def read_bag(path, topics=None, *, strict: bool = False,
             namespace: str | None = None) -> Recording:
    """Read a bag directory or a bare ``.mcap`` into numpy arrays.

    Parameters
    ----------
    path : str or PathLike
        Bag directory (``metadata.yaml`` lists the files; without it every ``*.mcap``) or
        one ``.mcap`` (also ``.mcap.zstd``).
    topics : iterable of str, optional
        Topics to decode (relative names match namespaced topics by suffix; absolute names
        exactly). Default: every topic of a decodable type.
    strict : bool
        Raise :class:`InputError` (one line: the file, the damage and what was still
        readable) instead of returning a partial recording with ``problems``.
    namespace : str, optional
        Resolve relative ``topics`` only under this namespace (e.g. ``/gripper1``).

    Raises
    ------
    InputError
        Path missing, not MCAP, a requested topic absent (lists the topics there are) or
        ambiguous, or (``strict``) any damage.
    """
    path = os.fspath(path)
    display = path.rstrip(os.sep) or path
    problems: list[str] = []
    files, info = _bag_files(path, problems)
    rec = Recording(display, files=[os.path.join(display, os.path.basename(f))
                                    if os.path.isdir(path) else display for f in files],
                    namespace=namespace)
    stack: list = []
    try:
        scans = []
        for fpath, shown in zip(files, rec.files):
            try:
                mm, fd = _open_bytes(fpath, stack)
                scan = _scan.scan(shown, mm, fd=fd)
            except _scan.NotMcap as exc:
                raise InputError(f'{shown}: {exc}') from None
            except OSError as exc:
                raise InputError(f'{shown}: cannot read ({exc.strerror or exc})') from None
            if scan.profile and scan.profile != 'ros2':
                problems.append(f'{shown}: MCAP profile {scan.profile!r}, expected ros2')
            _discover_channels(mm, fd, scan)
            scan.fd = fd
            scans.append((fpath, shown, mm, scan))
            for cid, (sid, topic, enc, _) in scan.channels.items():
                rec.types.setdefault(topic, scan.schemas.get(sid, ('?',))[0])

        # Resolve requested names against the channels the files declare.
        requested: set[str] | None = None
        if topics is not None:
            if isinstance(topics, str):
                topics = [topics]
            requested = set()
            for query in topics:
                requested.add(resolve_topic(query, list(rec.types), display, namespace,
                                            [p for s in scans for p in s[3].problems]))

        acc = _Accumulator(requested, _capacity(scans))
        for fpath, shown, mm, scan in scans:
            _read_file(mm, scan, acc, rec, requested)
            problems.extend(f'{shown}: {p}' for p in scan.problems)
            scan.expected = _expected_counts(info, os.path.basename(fpath), len(files))
        for topic in acc.types:
            rec.topics[topic] = acc.build(topic)
        for topic, msg_type in rec.types.items():     # declared, but nothing readable
            if (topic not in rec.topics and msg_type in cdr.DECODABLE
                    and (requested is None or topic in requested)):
                acc.types[topic] = msg_type
                rec.topics[topic] = acc.build(topic)
        for topic, msg_type in rec.types.items():
            if topic not in rec.topics:
                rec.skipped[topic] = msg_type
        rec.problems = problems
        if strict and problems:
            raise InputError(_strict_message(rec, scans))
        return rec
    finally:
        for obj in reversed(stack):
            try:
                obj.close()
            except (BufferError, OSError):
                pass


def _read_file(mm, scan: _scan.FileScan, acc: _Accumulator, rec: Recording,
               requested: set[str] | None) -> None:
    wanted = _wanted_channels(scan, requested)
    counts: dict[int, int] = {}
    share: dict[int, float] = {}         # chunk-equivalents per channel (for estimates)
    scan.good_chunks = 0
    for chunk in scan.chunks:
        present = _chunk_channels(chunk)
        known = present is not None and all(c in scan.channels for c in present)
        before = dict(counts)
        try:
            if known and not (present & set(wanted)):
                for cid in present:
                    counts[cid] = counts.get(cid, 0) + chunk.index[cid][1] // 16
            else:
                _decode_chunk(mm, scan.fd, chunk, wanted, scan, acc, counts)
            scan.good_chunks += 1
        except (ValueError, cdr.DecodeError) as exc:
            scan.problems.append(f'chunk at byte {chunk.offset} unreadable: {exc}')
        added = {cid: n - before.get(cid, 0) for cid, n in counts.items()
                 if n - before.get(cid, 0)}
        total = sum(added.values())
        for cid, n in added.items():
            share[cid] = share.get(cid, 0.0) + chunk.uncompressed_size * n / total
    # uncompressed bytes each topic took in the readable chunks (for estimates)
    scan.byte_share = {scan.channels[c][1]: v for c, v in share.items() if c in scan.channels}
    sizes = [c.uncompressed_size for c in scan.chunks]
    scan.mean_chunk_bytes = float(np.mean(sizes)) if sizes else 0.0
    if scan.loose_messages:
        buf = np.frombuffer(mm, dtype=np.uint8)
        offs = np.asarray(scan.loose_messages, dtype=np.int64)
        cids = buf[offs + 9].astype(np.int64) + 256 * buf[offs + 10].astype(np.int64)
        wanted = _wanted_channels(scan, requested)
        for cid in np.unique(cids):
            sel = offs[cids == cid]
            counts[int(cid)] = counts.get(int(cid), 0) + int(sel.size)
            if int(cid) in wanted:
                topic, msg_type = wanted[int(cid)]
                try:
                    acc.add(topic, msg_type, cdr.decode(msg_type, buf, sel))
                except cdr.DecodeError as exc:
                    scan.problems.append(f'{topic}: {exc}')
    scan.read_count = sum(counts.values())
    scan.read_by_topic = {}
    for cid, n in counts.items():
        if cid in scan.channels:
            topic = scan.channels[cid][1]
            scan.read_by_topic[topic] = scan.read_by_topic.get(topic, 0) + n
    for cid, (sid, topic, enc, _) in scan.channels.items():
        rec.types.setdefault(topic, scan.schemas.get(sid, ('?',))[0])
        rec.counts[topic] = rec.counts.get(topic, 0) + counts.get(cid, 0)


#: approximate record bytes of one message, for topics none of which survived
_TYPICAL_RECORD_BYTES = {cdr.FLOAT64: 43, cdr.FLOAT32: 39, cdr.CLOCK: 43,
                         cdr.WRENCH_STAMPED: 112}


def _estimated_chunks(scan) -> int | None:
    """Chunks the file should have held, from metadata.yaml's counts; None if unknown."""
    expected = getattr(scan, 'expected', None)
    good = getattr(scan, 'good_chunks', 0)
    read = getattr(scan, 'read_by_topic', {})
    byte_share = getattr(scan, 'byte_share', {})
    chunk_bytes = getattr(scan, 'mean_chunk_bytes', 0.0)
    if not expected or not good or not chunk_bytes:
        return None
    if None in expected:                    # one file of a split bag: totals only
        total_read = sum(read.values())
        if not total_read:
            return None
        missing = max(0, expected[None] - total_read) * good / total_read
    else:
        per_msg = {t: byte_share[t] / read[t] for t in read if read[t] and t in byte_share}
        fallback = float(np.mean(list(per_msg.values()))) if per_msg else 43.0
        missing_bytes = 0.0
        for (topic, msg_type), n_expected in expected.items():
            size = per_msg.get(topic) or _TYPICAL_RECORD_BYTES.get(msg_type, fallback)
            missing_bytes += max(0, n_expected - read.get(topic, 0)) * size
        missing = missing_bytes / chunk_bytes
    estimate = good + int(round(missing))
    return estimate if estimate > good else None


def _read_share(scan, good: int) -> str:
    """`` (N msgs in K chunks, of the L metadata.yaml lists)`` (or ``: all L ...``): what
    of the file was read."""
    read = getattr(scan, 'read_count', 0)
    expected = getattr(scan, 'expected', None)
    out = f' ({read} msgs in {good} chunk{"s" if good != 1 else ""}'
    if expected:
        listed = sum(expected.values())
        out += (f': all {listed} metadata.yaml lists' if read >= listed else
                f', of the {listed} metadata.yaml lists')
    return out + ')'


def _strict_message(rec: Recording, scans) -> str:
    """One line: the first damaged file, the damage, and what is still readable."""
    for fpath, shown, mm, scan in scans:
        if not scan.problems:
            continue
        good = getattr(scan, 'good_chunks', len(scan.chunks))
        damage = scan.problems[0]
        if scan.truncated:
            estimate = _estimated_chunks(scan)
            total = f' of ~{estimate}' if estimate else ''
            damage = f'truncated after {good}{total} chunks ({scan.problems[0]})'
        return f'{shown}: {damage}; readable: {rec.summary()}{_read_share(scan, good)}'
    return f'{rec.problems[0]}; readable: {rec.summary()}'      # names its file already
