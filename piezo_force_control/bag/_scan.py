"""Tolerant MCAP scanning: the records of a file, from its summary or by a linear walk.

The reader and :mod:`~piezo_force_control.bag.repair` share this. A valid summary (footer,
chunk indexes) is used when present and consistent with the file; otherwise the data section
is walked record by record, stopping at the first truncated or implausible record, so that a
file cut anywhere (a killed recorder, a partial copy) still yields every complete chunk.
"""
from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

from . import _mcap as M


@dataclass
class ChunkInfo:
    """Where one chunk record is and what its header says."""

    offset: int                      # file offset of the chunk record's opcode
    record_end: int                  # offset just past the chunk record
    start_ns: int
    end_ns: int
    uncompressed_size: int
    crc: int
    compression: str
    data_start: int                  # offset of the compressed records
    compressed_size: int
    #: channel id -> (file offset of the (log_time, offset) pairs, byte count)
    index: dict[int, tuple[int, int]] = field(default_factory=dict)
    index_end: int = 0               # offset just past its message index records


@dataclass
class FileScan:
    """What :func:`scan` found in one .mcap file."""

    path: str
    size: int
    profile: str = ''
    library: str = ''
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, tuple[int, str, str, dict]] = field(default_factory=dict)
    chunks: list[ChunkInfo] = field(default_factory=list)
    loose_messages: list[int] = field(default_factory=list)   # unchunked message offsets
    metadata: dict[str, dict] = field(default_factory=dict)
    statistics: dict | None = None
    from_summary: bool = False
    data_end: int = 0                # end of the last good data-section record
    truncated: bool = False          # the data section ends in a cut or corrupt record
    problems: list[str] = field(default_factory=list)


class NotMcap(ValueError):
    """The file does not start with the MCAP magic."""


def _chunk_from_record(mm, pos: int, length: int, base: int = 0) -> ChunkInfo | None:
    """Parse a chunk record header at ``pos`` of ``mm`` (file offset ``base + pos``);
    None if implausible."""
    content = pos + 9
    if length < 8 + 8 + 8 + 4 + 4 + 8 or len(mm) < content + 32:
        return None
    start_ns, end_ns, usize, crc = M.CHUNK_HEAD.unpack_from(mm, content)
    (clen,) = M.U32.unpack_from(mm, content + 28)
    if clen > 16 or len(mm) < content + 32 + clen + 8:
        return None
    compression = bytes(mm[content + 32:content + 32 + clen]).decode('ascii', errors='replace')
    if compression not in ('', 'zstd', 'lz4'):
        return None
    (csize,) = M.U64.unpack_from(mm, content + 32 + clen)
    data_start = content + 32 + clen + 8
    if data_start + csize != content + length or usize > 2**34:
        return None
    if start_ns > end_ns and not _empty_chunk_times(start_ns, end_ns):
        return None
    end = base + content + length
    return ChunkInfo(base + pos, end, start_ns, end_ns, usize, crc, compression,
                     base + data_start, csize, index_end=end)


def _empty_chunk_times(start_ns: int, end_ns: int) -> bool:
    """The message time range a writer gives a chunk without messages: its "none seen
    yet" values (rosbags' writer: start 2^63-1, end 0; a chunk that holds only the
    schemas and channels of a bag recorded with no message)."""
    return end_ns == 0 or start_ns >= 2**63 - 1


def _reader(mm, fd: int | None):
    """``read(offset, n) -> bytes``: ``os.pread`` on ``fd`` if given (touches no mapped
    pages), else a slice of ``mm``."""
    if fd is not None:
        return lambda offset, n: os.pread(fd, n, offset)
    return lambda offset, n: bytes(mm[offset:offset + n])


def _read_summary(read, size: int, scan: FileScan) -> bool:
    """Fill ``scan`` from the summary section; False if absent or inconsistent."""
    if size < 8 + M.FOOTER_SIZE + 8:
        return False
    footer_at = size - 8 - M.FOOTER_SIZE
    tail = read(footer_at, M.FOOTER_SIZE + 8)
    if tail[-8:] != M.MAGIC:
        return False
    op, length, summary_start, _, _ = M.FOOTER.unpack_from(tail, 0)
    if op != M.OP_FOOTER or length != 20 or summary_start == 0:
        return False
    if not 8 <= summary_start <= footer_at:
        return False
    summary = read(summary_start, footer_at - summary_start)
    schemas, channels, chunk_indexes = {}, {}, []
    statistics = None
    pos = 0
    try:
        while pos < len(summary):
            op, length = M.RECORD_PREFIX.unpack_from(summary, pos)
            content, end = pos + 9, pos + 9 + length
            if end > len(summary):
                return False
            if op == M.OP_SCHEMA:
                sid, name, enc, data = M.parse_schema(summary, content)
                schemas[sid] = (name, enc, data)
            elif op == M.OP_CHANNEL:
                cid, sid, topic, enc, meta = M.parse_channel(summary, content)
                channels[cid] = (sid, topic, enc, meta)
            elif op == M.OP_CHUNK_INDEX:
                start_ns, end_ns, coff, clen = struct.unpack_from('<QQQQ', summary, content)
                (mlen,) = M.U32.unpack_from(summary, content + 32)
                offsets = {}
                for k in range(mlen // 10):
                    cid, moff = struct.unpack_from('<HQ', summary, content + 36 + 10 * k)
                    offsets[cid] = moff
                chunk_indexes.append((coff, clen, offsets))
            elif op == M.OP_STATISTICS:
                vals = struct.unpack_from('<QHIIIIQQ', summary, content)
                (clen,) = M.U32.unpack_from(summary, content + 42)
                counts = dict(struct.unpack_from('<HQ', summary, content + 46 + 10 * k)
                              for k in range(clen // 10))
                statistics = {'message_count': vals[0], 'chunk_count': vals[5],
                              'start_ns': vals[6], 'end_ns': vals[7], 'channel_counts': counts}
            elif op == 0 or (M.OP_DATA_END < op < 0x80):
                return False
            pos = end
    except (struct.error, UnicodeDecodeError, IndexError):
        return False
    if not chunk_indexes:
        return False
    chunks = []
    for coff, clen, offsets in sorted(chunk_indexes):
        if coff + clen > summary_start or coff < 8:
            return False
        head = read(coff, 9 + 8 * 3 + 4 + 4 + 16 + 8)
        op, length = M.RECORD_PREFIX.unpack_from(head, 0)
        if op != M.OP_CHUNK or 9 + length != clen:
            return False
        info = _chunk_from_record(head, 0, length, base=coff)
        if info is None:
            return False
        for cid, moff in offsets.items():
            if moff + 15 > summary_start:
                return False
            mop, mlength, mcid, nbytes = struct.unpack('<BQHI', read(moff, 15))
            if mop != M.OP_MESSAGE_INDEX or mcid != cid or nbytes + 6 != mlength:
                return False
            info.index[cid] = (moff + 15, nbytes)
            info.index_end = max(info.index_end, moff + 9 + mlength)
        chunks.append(info)
    scan.schemas.update(schemas)
    scan.channels.update(channels)
    scan.chunks = chunks
    scan.statistics = statistics
    scan.from_summary = True
    before = read(summary_start - 13, 1) if summary_start >= 13 else b''
    scan.data_end = summary_start - 13 if before == bytes([M.OP_DATA_END]) else summary_start
    return True


def _quick_walk(read, pos: int, end: int, result: FileScan) -> None:
    """Hop over the data-section records (known-good file) picking up the schemas, channels
    and metadata records outside chunks; reads only record headers."""
    while pos + 9 <= end:
        op, length = M.RECORD_PREFIX.unpack_from(read(pos, 9), 0)
        if op in (M.OP_DATA_END, M.OP_FOOTER) or op == 0 or pos + 9 + length > end:
            break
        if op in (M.OP_SCHEMA, M.OP_CHANNEL, M.OP_METADATA):
            content = read(pos + 9, length)
            try:
                if op == M.OP_SCHEMA:
                    sid, name, enc, data = M.parse_schema(content, 0)
                    result.schemas.setdefault(sid, (name, enc, data))
                elif op == M.OP_CHANNEL:
                    cid, sid, topic, enc, meta = M.parse_channel(content, 0)
                    result.channels.setdefault(cid, (sid, topic, enc, meta))
                else:
                    name, p = M.read_string(content, 0)
                    result.metadata[name], _ = M.read_string_map(content, p)
            except (struct.error, UnicodeDecodeError):
                break
        pos += 9 + length


def scan(path: str, mm, *, use_summary: bool = True, fd: int | None = None) -> FileScan:
    """Scan the MCAP bytes ``mm`` (an mmap or bytes) of the file ``path``.

    With ``fd`` (the file's descriptor), an intact file is scanned by ``os.pread`` of its
    summary and record headers, so that no page of the mapping becomes resident.

    Raises
    ------
    NotMcap
        If the file does not start with the MCAP magic (or is empty).
    """
    size = len(mm)
    read = _reader(mm, fd)
    result = FileScan(path, size)
    head = read(0, min(size, 4096))
    if size < 8 or head[:8] != M.MAGIC:
        raise NotMcap('not an MCAP file (bad magic)' if size else 'empty file')
    pos = 8
    if size >= 17:
        op, length = M.RECORD_PREFIX.unpack_from(head, 8)
        if op == M.OP_HEADER and 17 + length <= size:
            try:
                record = read(17, length)
                result.profile, p = M.read_string(record, 0)
                result.library, _ = M.read_string(record, p)
            except (struct.error, UnicodeDecodeError):
                pass
            pos = 17 + length
    result.data_end = pos
    if use_summary and _read_summary(read, size, result):
        _quick_walk(read, pos, result.data_end, result)
        return result
    result.schemas.clear()
    result.channels.clear()
    result.chunks = []
    _scan_data_records(mm, pos, result)
    if not result.truncated and not _has_footer(mm, size):
        result.truncated = True
        result.problems.append(f'no MCAP footer: file cut at byte {size} after the data '
                               f'section (all chunks complete)')
    return result


def _has_footer(mm, size: int) -> bool:
    """True if the file ends in a well-formed footer record and the magic."""
    if size < 8 + M.FOOTER_SIZE + 8 or bytes(mm[size - 8:size]) != M.MAGIC:
        return False
    op, length, _, _, _ = M.FOOTER.unpack_from(mm, size - 8 - M.FOOTER_SIZE)
    return op == M.OP_FOOTER and length == 20


def _scan_data_records(mm, pos: int, result: FileScan) -> None:
    """Walk the data section record by record, stopping at the first cut or corrupt one."""
    size = result.size
    chunks = result.chunks
    last_chunk: ChunkInfo | None = None
    while pos < size:
        if pos + 9 > size:
            result.truncated = True
            result.problems.append(f'truncated at byte {pos}: {size - pos} bytes of a record '
                                   f'header')
            break
        op, length = M.RECORD_PREFIX.unpack_from(mm, pos)
        end = pos + 9 + length
        if op == 0 or (M.OP_DATA_END < op < 0x80):
            result.truncated = True
            result.problems.append(f'corrupt data at byte {pos} (opcode 0x{op:02x})')
            break
        if end > size:
            result.truncated = True
            if op in M.OP_NAMES and length <= 2**32:
                result.problems.append(f'truncated at byte {pos}: {M.OP_NAMES[op]} record of '
                                       f'{length} bytes, {size - pos - 9} left')
            else:
                result.problems.append(f'corrupt data at byte {pos} (opcode 0x{op:02x}, '
                                       f'length {length})')
            break
        content = pos + 9
        try:
            if op in (M.OP_DATA_END, M.OP_FOOTER):
                break
            if op == M.OP_CHUNK:
                info = _chunk_from_record(mm, pos, length)
                if info is None:
                    result.truncated = True
                    result.problems.append(f'corrupt chunk record at byte {pos}')
                    break
                chunks.append(info)
                last_chunk = info
            elif op == M.OP_MESSAGE_INDEX:
                cid, nbytes = struct.unpack_from('<HI', mm, content)
                if nbytes + 6 != length:
                    result.truncated = True
                    result.problems.append(f'corrupt message index at byte {pos}')
                    break
                if last_chunk is not None and last_chunk.index_end == pos:
                    last_chunk.index[cid] = (content + 6, nbytes)
                    last_chunk.index_end = end
            elif op == M.OP_SCHEMA:
                sid, name, enc, data = M.parse_schema(mm, content)
                result.schemas.setdefault(sid, (name, enc, data))
            elif op == M.OP_CHANNEL:
                cid, sid, topic, enc, meta = M.parse_channel(mm, content)
                result.channels.setdefault(cid, (sid, topic, enc, meta))
            elif op == M.OP_MESSAGE:
                result.loose_messages.append(pos)
            elif op == M.OP_METADATA:
                name, p = M.read_string(mm, content)
                meta, _ = M.read_string_map(mm, p)
                result.metadata[name] = meta
        except (struct.error, UnicodeDecodeError):
            result.truncated = True
            result.problems.append(f'corrupt {M.OP_NAMES.get(op, "record")} at byte {pos}')
            break
        pos = end
        result.data_end = pos
    if result.truncated and last_chunk is not None and last_chunk.index_end == pos:
        # the cut fell in this chunk's message indexes: some channels may be missing
        # from them, so its records are walked instead
        last_chunk.index = {}


def decompress(mm, chunk: ChunkInfo, fd: int | None = None) -> bytes:
    """The uncompressed records of ``chunk``; ValueError if corrupt (size or CRC).

    With ``fd`` the compressed bytes are read with ``os.pread`` instead of from ``mm``.
    """
    if fd is not None:
        data = os.pread(fd, chunk.compressed_size, chunk.data_start)
        if len(data) != chunk.compressed_size:
            raise ValueError('chunk cut short')
    else:
        data = memoryview(mm)[chunk.data_start:chunk.data_start + chunk.compressed_size]
    try:
        if chunk.compression == 'zstd':
            import zstandard
            raw = zstandard.ZstdDecompressor().decompress(
                data, max_output_size=max(1, chunk.uncompressed_size))
        elif chunk.compression == 'lz4':
            import lz4.frame
            raw = lz4.frame.decompress(bytes(data))
        else:
            raw = bytes(data)
    except Exception as exc:  # zstd/lz4 raise their own error types
        raise ValueError(f'{chunk.compression} decompression failed ({exc})') from None
    if len(raw) != chunk.uncompressed_size:
        raise ValueError(f'uncompressed size {len(raw)} != {chunk.uncompressed_size}')
    if chunk.crc and zlib.crc32(raw) != chunk.crc:
        raise ValueError('CRC mismatch')
    return raw


def walk_records(buf, start: int, end: int):
    """Records in ``buf[start:end]``: message offsets and channel ids, schemas, channels.

    Runs of equally sized message records are verified in bulk with numpy, so a chunk of
    fixed-size messages costs a few Python steps. Returns ``(offsets, channel_ids, schemas,
    channels, error)`` with ``error`` None or a description of where the walk stopped.
    """
    arr = np.frombuffer(buf, dtype=np.uint8)
    offsets: list[np.ndarray] = []
    cids: list[np.ndarray] = []
    single_off: list[int] = []
    single_cid: list[int] = []
    schemas: dict[int, tuple[str, str, bytes]] = {}
    channels: dict[int, tuple[int, str, str, dict]] = {}
    error = None
    pos = start
    while pos < end:
        if pos + 9 > end:
            error = f'record header cut at {pos}'
            break
        op, length = M.RECORD_PREFIX.unpack_from(buf, pos)
        rec_end = pos + 9 + length
        if rec_end > end or op == 0:
            error = f'record cut or corrupt at {pos}'
            break
        if op == M.OP_MESSAGE:
            if length < 22:
                error = f'message record too short at {pos}'
                break
            stride = 9 + length
            # how many records of this same size follow back to back?
            k = 1
            probe = 64
            while True:
                last = pos + stride * (k + probe)
                if last > end:
                    probe = (end - pos) // stride - k
                    if probe <= 0:
                        break
                starts = pos + stride * np.arange(k, k + probe, dtype=np.int64)
                ok = arr[starts] == M.OP_MESSAGE
                lens = arr[starts[:, None] + np.arange(1, 9)].view('<u8').reshape(-1)
                ok &= lens == length
                bad = np.flatnonzero(~ok)
                if bad.size:
                    k += int(bad[0])
                    break
                k += probe
                probe *= 2
            if k == 1:
                single_off.append(pos)
                single_cid.append(M.U16.unpack_from(buf, pos + 9)[0])
            else:
                run = pos + stride * np.arange(k, dtype=np.int64)
                offsets.append(run)
                cids.append(arr[run[:, None] + np.arange(9, 11)].view('<u2').reshape(-1))
            pos += stride * k
            continue
        try:
            if op == M.OP_SCHEMA:
                sid, name, enc, data = M.parse_schema(buf, pos + 9)
                schemas[sid] = (name, enc, data)
            elif op == M.OP_CHANNEL:
                cid, sid, topic, enc, meta = M.parse_channel(buf, pos + 9)
                channels[cid] = (sid, topic, enc, meta)
        except (struct.error, UnicodeDecodeError):
            error = f'corrupt {M.OP_NAMES.get(op, "record")} at {pos}'
            break
        pos = rec_end
    if single_off:
        offsets.append(np.asarray(single_off, dtype=np.int64))
        cids.append(np.asarray(single_cid, dtype=np.uint16))
    if offsets:
        off = np.concatenate(offsets)
        cid = np.concatenate(cids).astype(np.int64)
        order = np.argsort(off, kind='stable')
        off, cid = off[order], cid[order]
    else:
        off = np.zeros(0, np.int64)
        cid = np.zeros(0, np.int64)
    return off, cid, schemas, channels, error
