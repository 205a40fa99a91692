"""Repair a damaged bag: rebuild each .mcap's index and summary, and metadata.yaml.

A recorder killed by SIGKILL (or a copy cut short) leaves a data section that ends in a
partial record and, in the worst case, no valid footer. :func:`repair_bag` keeps every chunk
that decompresses and passes its CRC, rebuilds missing message indexes, wraps unchunked
messages into chunks, and writes a fresh summary (schemas, channels, chunk indexes,
statistics), footer and ``metadata.yaml``, so that ``ros2 bag info``, ``rosbags``, the
``mcap`` tools and Foxglove read the bag again. Each file is rewritten to a temporary file and
renamed over the original: interrupted, a repair leaves the damaged file as it was.
"""
from __future__ import annotations

import mmap
import os
import zlib
from dataclasses import dataclass, field

import numpy as np
from .. import __version__
from ..errors import InputError
from ..files import check_input
from ..params import parse_yaml
from . import _mcap as M
from . import _scan
from .metadata import TopicEntry, bag_info, dump_yaml, load_metadata, write_metadata
from .writer import DEFAULT_CHUNK_SIZE, _compressor

__all__ = ['FileRepair', 'RepairReport', 'repair_bag', 'reindex']


@dataclass
class FileRepair:
    """What happened to one .mcap file."""

    name: str
    action: str                      # 'intact' or 'repaired'
    chunks_kept: int = 0
    chunks_dropped: int = 0
    bytes_dropped: int = 0
    messages: int = 0
    problems: list[str] = field(default_factory=list)


@dataclass
class RepairReport:
    """Result of :func:`repair_bag`: per file what was kept, and the bag's message count."""

    path: str
    files: list[FileRepair] = field(default_factory=list)

    @property
    def repaired(self) -> bool:
        """True if any file had to be rewritten."""
        return any(f.action == 'repaired' for f in self.files)

    @property
    def messages(self) -> int:
        """Messages in the repaired bag."""
        return sum(f.messages for f in self.files)

    def __str__(self) -> str:
        parts = []
        for f in self.files:
            text = f'{f.name}: {f.action}, {f.messages} msgs in {f.chunks_kept} chunks'
            if f.chunks_dropped or f.bytes_dropped:
                text += f' ({f.chunks_dropped} chunks / {f.bytes_dropped} bytes dropped)'
            parts.append(text)
        return f'{self.path}: ' + '; '.join(parts)


def _verify_chunk(mm, chunk: _scan.ChunkInfo):
    """(raw, {cid: (log_ns, offsets)}, schemas, channels) of a good chunk; ValueError if bad."""
    raw = _scan.decompress(mm, chunk)
    off, cids, schemas, channels, error = _scan.walk_records(raw, 0, len(raw))
    if error:
        raise ValueError(error)
    buf = np.frombuffer(raw, dtype=np.uint8)
    per = {}
    for cid in np.unique(cids):
        sel = off[cids == cid]
        logs = buf[(sel + 15)[:, None] + np.arange(8)].view('<u8').reshape(-1)
        per[int(cid)] = (logs.astype(np.uint64), sel.astype(np.uint64))
    return raw, per, schemas, channels


def _all_chunks_good(mm, scan: _scan.FileScan) -> bool:
    for chunk in scan.chunks:
        try:
            _scan.decompress(mm, chunk)
        except ValueError:
            return False
    return True


class _FileBuilder:
    """Writes a fresh, indexed MCAP file record by record."""

    def __init__(self, path: str, profile: str, library: str):
        self.stream = open(path, 'wb')
        self.pos = 0
        self.chunk_indexes = bytearray()
        self.chunk_count = 0
        self.counts: dict[int, int] = {}
        self.start_ns = 2**63 - 1
        self.end_ns = 0
        self.meta_index = bytearray()
        self.write(M.MAGIC + M.header(profile or 'ros2', library
                                      or f'piezo_force_control {__version__} (repaired)'))

    def write(self, data: bytes) -> None:
        self.stream.write(data)
        self.pos += len(data)

    def begin(self, schemas: dict, channels: dict) -> None:
        """Schemas and channels up front, so that linear (streaming) readers know them."""
        self.write(b''.join(M.schema(sid, *schemas[sid]) for sid in sorted(schemas)))
        self.write(b''.join(M.channel(cid, *channels[cid]) for cid in sorted(channels)))

    def chunk(self, chunk_record: bytes, start_ns: int, end_ns: int, compression: str,
              compressed_size: int, uncompressed_size: int,
              per_channel: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
        offset = self.pos
        self.write(chunk_record)
        index_offsets = {}
        index_start = self.pos
        for cid in sorted(per_channel):
            logs, offs = per_channel[cid]
            pairs = np.empty((logs.size, 2), dtype='<u8')
            pairs[:, 0] = logs
            pairs[:, 1] = offs
            index_offsets[cid] = self.pos
            self.write(M.message_index(cid, pairs.tobytes()))
            self.counts[cid] = self.counts.get(cid, 0) + int(logs.size)
            if logs.size:
                self.start_ns = min(self.start_ns, int(logs.min()))
                self.end_ns = max(self.end_ns, int(logs.max()))
        self.chunk_indexes += M.chunk_index(start_ns, end_ns, offset, len(chunk_record),
                                            index_offsets, self.pos - index_start,
                                            compression, compressed_size, uncompressed_size)
        self.chunk_count += 1

    def finish(self, schemas: dict, channels: dict, rosbag2_yaml: str | None) -> None:
        if rosbag2_yaml is not None:
            start = self.pos
            rec = M.metadata('rosbag2', {'serialized_metadata': rosbag2_yaml})
            self.write(rec)
            self.meta_index += M.metadata_index(start, len(rec), 'rosbag2')
        self.write(M.data_end(0))
        summary_start = self.pos
        out = bytearray()
        groups = []

        def group(opcode, records):
            if records:
                groups.append((opcode, summary_start + len(out), len(records)))
                out.extend(records)

        group(M.OP_SCHEMA, b''.join(M.schema(sid, *schemas[sid]) for sid in sorted(schemas)))
        group(M.OP_CHANNEL, b''.join(
            M.channel(cid, channels[cid][0], channels[cid][1], channels[cid][2],
                      channels[cid][3]) for cid in sorted(channels)))
        group(M.OP_CHUNK_INDEX, self.chunk_indexes)
        group(M.OP_METADATA_INDEX, self.meta_index)
        total = sum(self.counts.values())
        group(M.OP_STATISTICS, M.statistics(
            total, len(schemas), len(channels), 1 if self.meta_index else 0, self.chunk_count,
            self.start_ns if total else 0, self.end_ns if total else 0,
            {cid: self.counts.get(cid, 0) for cid in channels}))
        offsets_start = summary_start + len(out)
        for opcode, start, length in groups:
            out += M.summary_offset(opcode, start, length)
        footer_head = M.RECORD_PREFIX.pack(M.OP_FOOTER, 20) + M.U64.pack(summary_start) \
            + M.U64.pack(offsets_start)
        crc = zlib.crc32(footer_head, zlib.crc32(bytes(out)))
        self.write(bytes(out) + footer_head + M.U32.pack(crc) + M.MAGIC)
        self.stream.flush()
        os.fsync(self.stream.fileno())
        self.stream.close()


def _repair_file(path: str, shown: str, dry_run: bool) -> tuple[FileRepair, dict]:
    """Repair one file in place; returns the report and per-topic facts for metadata.yaml."""
    check_input(path, 'MCAP file')
    with open(path, 'rb') as stream:
        size = os.fstat(stream.fileno()).st_size
        if size == 0:
            raise InputError(f'{shown}: empty file, nothing to repair')
        mm = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            try:
                fast = _scan.scan(shown, mm)
            except _scan.NotMcap as exc:
                raise InputError(f'{shown}: {exc}') from None
            if fast.from_summary and not fast.problems and _all_chunks_good(mm, fast):
                report = FileRepair(os.path.basename(path), 'intact', len(fast.chunks))
                stats = fast.statistics or {}
                report.messages = int(stats.get('message_count', 0))
                return report, _facts(fast, stats.get('channel_counts', {}),
                                      stats.get('start_ns', 0), stats.get('end_ns', 0))
            scan = _scan.scan(shown, mm, use_summary=False)
            report = FileRepair(os.path.basename(path), 'repaired', problems=list(scan.problems))
            good = []
            for chunk in scan.chunks:
                try:
                    raw, per, schemas, channels = _verify_chunk(mm, chunk)
                except ValueError as exc:
                    report.chunks_dropped += 1
                    report.bytes_dropped += chunk.record_end - chunk.offset
                    report.problems.append(f'chunk at byte {chunk.offset} dropped: {exc}')
                    continue
                for sid, value in schemas.items():
                    scan.schemas.setdefault(sid, value)
                for cid, value in channels.items():
                    scan.channels.setdefault(cid, value)
                good.append((chunk, per))
            report.bytes_dropped += size - scan.data_end
            loose = _loose_chunks(mm, scan)
            report.chunks_kept = len(good) + len(loose)
            if dry_run:
                counts = {}
                for _, per in good:
                    for cid, (logs, _) in per.items():
                        counts[cid] = counts.get(cid, 0) + int(logs.size)
                report.messages = sum(counts.values())
                return report, _facts(scan, counts, 0, 0)
            tmp = f'{path}.repair{os.getpid()}'
            builder = _FileBuilder(tmp, scan.profile, scan.library)
            channels = {cid: ch for cid, ch in scan.channels.items()
                        if ch[0] in scan.schemas or ch[0] == 0}
            try:
                builder.begin(scan.schemas, channels)
                for chunk, per in good:
                    builder.chunk(bytes(mm[chunk.offset:chunk.record_end]), chunk.start_ns,
                                  chunk.end_ns, chunk.compression, chunk.compressed_size,
                                  chunk.uncompressed_size, per)
                for args in loose:
                    builder.chunk(*args)
                facts = _facts(scan, builder.counts, builder.start_ns, builder.end_ns)
                info = bag_info([{'path': os.path.basename(path), 'start_ns': facts['start_ns'],
                                  'end_ns': facts['end_ns'], 'count': facts['count']}],
                                list(facts['topics'].values()), facts['start_ns'],
                                facts['end_ns'])
                builder.finish(scan.schemas, channels, dump_yaml(info))
            except BaseException:
                builder.stream.close()
                os.unlink(tmp)
                raise
            report.messages = sum(builder.counts.values())
        finally:
            mm.close()
    os.replace(tmp, path)
    return report, facts


def _loose_chunks(mm, scan: _scan.FileScan) -> list[tuple]:
    """Unchunked message records wrapped into zstd chunks (builder.chunk arguments)."""
    if not scan.loose_messages:
        return []
    buf = np.frombuffer(mm, dtype=np.uint8)
    compress = _compressor('zstd', None)
    out = []
    pending = bytearray()
    per: dict[int, list] = {}
    bounds = [2**63 - 1, 0]

    def close():
        raw = bytes(pending)
        compressed = compress(raw)
        record = M.chunk(bounds[0], bounds[1], raw, 'zstd', compressed)
        arrays = {cid: (np.asarray(v[0::2], np.uint64), np.asarray(v[1::2], np.uint64))
                  for cid, v in per.items()}
        out.append((record, bounds[0], bounds[1], 'zstd', len(compressed), len(raw), arrays))

    for pos in scan.loose_messages:
        (length,) = M.U64.unpack_from(mm, pos + 1)
        cid = int(buf[pos + 9]) + 256 * int(buf[pos + 10])
        (log,) = M.U64.unpack_from(mm, pos + 15)
        per.setdefault(cid, []).extend((log, len(pending)))
        pending += mm[pos:pos + 9 + length]
        bounds[0] = min(bounds[0], log)
        bounds[1] = max(bounds[1], log)
        if len(pending) >= DEFAULT_CHUNK_SIZE:
            close()
            pending, per, bounds = bytearray(), {}, [2**63 - 1, 0]
    if pending:
        close()
    return out


def _facts(scan: _scan.FileScan, counts: dict, start_ns: int, end_ns: int) -> dict:
    topics = {}
    for cid, (sid, topic, enc, meta) in scan.channels.items():
        msg_type = scan.schemas.get(sid, ('', '', b''))[0]
        qos = []
        text = meta.get('offered_qos_profiles', '')
        if text:
            try:
                loaded = parse_yaml(text, topic)
                qos = loaded if isinstance(loaded, list) else []
            except InputError:
                qos = []
        entry = topics.setdefault(topic, TopicEntry(topic, msg_type, 0, qos,
                                                    meta.get('topic_type_hash', ''), enc))
        entry.count += int(counts.get(cid, 0))
    return {'topics': topics, 'start_ns': start_ns, 'end_ns': end_ns,
            'count': sum(int(counts.get(c, 0)) for c in scan.channels)}


def repair_bag(path, *, dry_run: bool = False) -> RepairReport:
    """Make a damaged bag directory (or bare .mcap) readable by every tool again.

    Keeps every intact chunk, drops what is cut or corrupt, rebuilds indexes, summary and
    (for a directory) ``metadata.yaml`` from what is actually in the files. Intact files
    are left untouched. ``dry_run`` only reports.

    Raises
    ------
    InputError
        Path missing, or a file that is not MCAP at all.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        old = {}
        try:
            old = load_metadata(path)
        except InputError:
            old = {}
        names = [os.path.basename(str(p)) for p in old.get('relative_file_paths') or []]
        names = [n for n in names if os.path.exists(os.path.join(path, n))]
        if not names:
            names = sorted(n for n in os.listdir(path) if n.endswith('.mcap'))
        if not names:
            raise InputError(f'{path}: no .mcap file in the bag directory')
        files = [os.path.join(path, n) for n in names]
    elif os.path.isfile(path):
        old, files = {}, [path]
    else:
        raise InputError(f'{path}: no such bag directory or .mcap file')

    report = RepairReport(path)
    file_facts = []
    for fpath in files:
        rep, facts = _repair_file(fpath, fpath, dry_run)
        report.files.append(rep)
        file_facts.append((os.path.basename(fpath), facts))

    if os.path.isdir(path) and not dry_run and (report.repaired or not old):
        _write_repaired_metadata(path, old, file_facts)
    return report


def _write_repaired_metadata(path: str, old: dict, file_facts) -> None:
    old_topics = {}
    for item in old.get('topics_with_message_count') or []:
        meta = item.get('topic_metadata', {}) if isinstance(item, dict) else {}
        if 'name' in meta:
            old_topics[meta['name']] = meta
    merged: dict[str, TopicEntry] = {}
    files = []
    starts, ends = [], []
    for name, facts in file_facts:
        for topic, entry in facts['topics'].items():
            known = merged.get(topic)
            if known is None:
                previous = old_topics.get(topic, {})
                if not entry.qos and isinstance(previous.get('offered_qos_profiles'), list):
                    entry.qos = previous['offered_qos_profiles']
                if not entry.type_hash:
                    entry.type_hash = str(previous.get('type_description_hash') or '')
                merged[topic] = entry
            else:
                known.count += entry.count
        files.append({'path': name, 'start_ns': facts['start_ns'], 'end_ns': facts['end_ns'],
                      'count': facts['count']})
        if facts['count']:
            starts.append(facts['start_ns'])
            ends.append(facts['end_ns'])
    info = bag_info(files, list(merged.values()), min(starts) if starts else 0,
                    max(ends) if ends else 0,
                    compression_format=str(old.get('compression_format') or ''),
                    compression_mode=str(old.get('compression_mode') or ''),
                    custom_data=old.get('custom_data') or None,
                    ros_distro=str(old.get('ros_distro') or 'jazzy'))
    write_metadata(path, info)


#: alias: rebuilding the index is what ``mcap recover`` / ``ros2 bag reindex`` call it
reindex = repair_bag
