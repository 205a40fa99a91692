"""MCAP record layout (https://mcap.dev/spec): opcodes and packers shared by writer and reader.

Every record is ``opcode:u8 length:u64 content``; integers little-endian, strings and byte
arrays ``u32 length`` + bytes, maps ``u32 byte-length`` + entries.
"""
from __future__ import annotations

import struct
import zlib

MAGIC = b'\x89MCAP0\r\n'

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

OP_NAMES = {
    OP_HEADER: 'header', OP_FOOTER: 'footer', OP_SCHEMA: 'schema', OP_CHANNEL: 'channel',
    OP_MESSAGE: 'message', OP_CHUNK: 'chunk', OP_MESSAGE_INDEX: 'message index',
    OP_CHUNK_INDEX: 'chunk index', OP_ATTACHMENT: 'attachment',
    OP_ATTACHMENT_INDEX: 'attachment index', OP_STATISTICS: 'statistics',
    OP_METADATA: 'metadata', OP_METADATA_INDEX: 'metadata index',
    OP_SUMMARY_OFFSET: 'summary offset', OP_DATA_END: 'data end'}

#: message record: opcode, length, channel_id, sequence, log_time, publish_time (then data)
MESSAGE_PREFIX = struct.Struct('<BQHIQQ')
MESSAGE_HEADER_SIZE = MESSAGE_PREFIX.size          # 31 bytes before the CDR payload
RECORD_PREFIX = struct.Struct('<BQ')
U16 = struct.Struct('<H')
U32 = struct.Struct('<I')
U64 = struct.Struct('<Q')
CHUNK_HEAD = struct.Struct('<QQQI')               # start, end, uncompressed size, crc
FOOTER = struct.Struct('<BQQQI')                  # opcode, length=20, summary start, offsets, crc
FOOTER_SIZE = FOOTER.size                         # 29


def record(opcode: int, payload: bytes | bytearray) -> bytes:
    """One record: opcode, u64 length, payload."""
    return RECORD_PREFIX.pack(opcode, len(payload)) + bytes(payload)


def string(text: str) -> bytes:
    data = text.encode('utf-8')
    return U32.pack(len(data)) + data


def bytes_field(data: bytes) -> bytes:
    return U32.pack(len(data)) + data


def string_map(mapping: dict[str, str]) -> bytes:
    body = b''.join(string(k) + string(v) for k, v in mapping.items())
    return U32.pack(len(body)) + body


def header(profile: str, library: str) -> bytes:
    return record(OP_HEADER, string(profile) + string(library))


def schema(schema_id: int, name: str, encoding: str, data: bytes) -> bytes:
    return record(OP_SCHEMA, U16.pack(schema_id) + string(name) + string(encoding)
                  + bytes_field(data))


def channel(channel_id: int, schema_id: int, topic: str, encoding: str,
            metadata: dict[str, str]) -> bytes:
    return record(OP_CHANNEL, U16.pack(channel_id) + U16.pack(schema_id) + string(topic)
                  + string(encoding) + string_map(metadata))


def chunk(start_ns: int, end_ns: int, raw: bytes, compression: str, compressed: bytes,
          crc: int | None = None) -> bytes:
    if crc is None:
        crc = zlib.crc32(raw)
    payload = (CHUNK_HEAD.pack(start_ns, end_ns, len(raw), crc) + string(compression)
               + U64.pack(len(compressed)))
    return RECORD_PREFIX.pack(OP_CHUNK, len(payload) + len(compressed)) + payload + compressed


def message_index(channel_id: int, pairs: bytes) -> bytes:
    """``pairs``: packed ``(log_time:u64, offset:u64)`` entries."""
    return record(OP_MESSAGE_INDEX, U16.pack(channel_id) + U32.pack(len(pairs)) + pairs)


def chunk_index(start_ns: int, end_ns: int, chunk_offset: int, chunk_length: int,
                index_offsets: dict[int, int], index_length: int, compression: str,
                compressed_size: int, uncompressed_size: int) -> bytes:
    offsets = b''.join(U16.pack(cid) + U64.pack(off) for cid, off in index_offsets.items())
    return record(OP_CHUNK_INDEX, struct.pack('<QQQQ', start_ns, end_ns, chunk_offset,
                                              chunk_length)
                  + U32.pack(len(offsets)) + offsets + U64.pack(index_length)
                  + string(compression) + U64.pack(compressed_size)
                  + U64.pack(uncompressed_size))


def statistics(message_count: int, schema_count: int, channel_count: int,
               metadata_count: int, chunk_count: int, start_ns: int, end_ns: int,
               channel_counts: dict[int, int]) -> bytes:
    counts = b''.join(U16.pack(cid) + U64.pack(n) for cid, n in sorted(channel_counts.items()))
    return record(OP_STATISTICS, struct.pack('<QHIIIIQQ', message_count, schema_count,
                                             channel_count, 0, metadata_count, chunk_count,
                                             start_ns, end_ns)
                  + U32.pack(len(counts)) + counts)


def metadata(name: str, mapping: dict[str, str]) -> bytes:
    return record(OP_METADATA, string(name) + string_map(mapping))


def metadata_index(offset: int, length: int, name: str) -> bytes:
    return record(OP_METADATA_INDEX, U64.pack(offset) + U64.pack(length) + string(name))


def summary_offset(group_opcode: int, start: int, length: int) -> bytes:
    return record(OP_SUMMARY_OFFSET, bytes([group_opcode]) + U64.pack(start) + U64.pack(length))


def data_end(crc: int = 0) -> bytes:
    return record(OP_DATA_END, U32.pack(crc))


# ---------------------------------------------------------------- parsing helpers

def read_string(buf, pos: int) -> tuple[str, int]:
    (n,) = U32.unpack_from(buf, pos)
    pos += 4
    return bytes(buf[pos:pos + n]).decode('utf-8', errors='replace'), pos + n


def read_bytes(buf, pos: int) -> tuple[bytes, int]:
    (n,) = U32.unpack_from(buf, pos)
    pos += 4
    return bytes(buf[pos:pos + n]), pos + n


def read_string_map(buf, pos: int) -> tuple[dict[str, str], int]:
    (n,) = U32.unpack_from(buf, pos)
    pos += 4
    end = pos + n
    out = {}
    while pos < end:
        key, pos = read_string(buf, pos)
        value, pos = read_string(buf, pos)
        out[key] = value
    return out, end


def parse_schema(buf, pos: int) -> tuple[int, str, str, bytes]:
    """(id, name, encoding, data) of the schema record content at ``pos``."""
    (schema_id,) = U16.unpack_from(buf, pos)
    name, pos = read_string(buf, pos + 2)
    encoding, pos = read_string(buf, pos)
    data, pos = read_bytes(buf, pos)
    return schema_id, name, encoding, data


def parse_channel(buf, pos: int) -> tuple[int, int, str, str, dict[str, str]]:
    """(id, schema_id, topic, message_encoding, metadata) of a channel record content."""
    channel_id, schema_id = struct.unpack_from('<HH', buf, pos)
    topic, pos = read_string(buf, pos + 4)
    encoding, pos = read_string(buf, pos)
    meta, pos = read_string_map(buf, pos)
    return channel_id, schema_id, topic, encoding, meta
