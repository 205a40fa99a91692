"""rosbag2 ``metadata.yaml`` (version 9, as ROS 2 Jazzy writes it): build, emit, load.

The emitter reproduces yaml-cpp's block style (2-space indent, sequences indented under
their key, ``""`` for empty strings, ``~`` for an empty map), so that the file looks like one
from ``ros2 bag record`` and round-trips through ``ros2 bag info``, ``rosbags`` and PyYAML.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field

from ..errors import InputError
from ..files import atomic_output, check_input
from ..params import parse_yaml

METADATA_VERSION = 9
_PLAIN = re.compile(r'^[A-Za-z_/][A-Za-z0-9_/.\-]*$')
_RESERVED = {'true', 'false', 'yes', 'no', 'on', 'off', 'null', 'y', 'n', '~'}


def _scalar(value) -> str:
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    text = str(value)
    if text and _PLAIN.match(text) and text.lower() not in _RESERVED:
        return text
    return json.dumps(text)


def _emit(node, indent: int, out: list[str]) -> None:
    pad = ' ' * indent
    if isinstance(node, dict):
        for key, value in node.items():
            if isinstance(value, dict) and value:
                out.append(f'{pad}{key}:')
                _emit(value, indent + 2, out)
            elif isinstance(value, list) and value:
                out.append(f'{pad}{key}:')
                _emit(value, indent + 2, out)
            elif isinstance(value, (dict, list)):
                out.append(f'{pad}{key}: {"[]" if isinstance(value, list) else "{}"}')
            else:
                out.append(f'{pad}{key}: {_scalar(value)}')
    elif isinstance(node, list):
        for item in node:
            if isinstance(item, (dict, list)) and item:
                sub: list[str] = []
                _emit(item, indent + 2, sub)
                first = sub[0]
                out.append(f'{pad}- {first[indent + 2:]}')
                out.extend(sub[1:])
            elif isinstance(item, (dict, list)):
                out.append(f'{pad}- {"[]" if isinstance(item, list) else "{}"}')
            else:
                out.append(f'{pad}- {_scalar(item)}')
    else:
        out.append(f'{pad}{_scalar(node)}')


def dump_yaml(node, indent: int = 0) -> str:
    """yaml-cpp style block YAML of dicts/lists/scalars (no trailing newline)."""
    out: list[str] = []
    _emit(node, indent, out)
    return '\n'.join(out)


def qos_string(profiles: list[dict]) -> str:
    """The ``offered_qos_profiles`` channel-metadata string (yaml-cpp ``Dump`` of the list)."""
    return dump_yaml(profiles) if profiles else ''


@dataclass
class TopicEntry:
    """One topic of a bag: name, type, QoS, hash and message count."""

    name: str
    type: str
    count: int = 0
    qos: list[dict] = field(default_factory=list)
    type_hash: str = ''
    serialization_format: str = 'cdr'


def bag_info(files: list[dict], topics: list[TopicEntry], start_ns: int, end_ns: int,
             compression_format: str = '', compression_mode: str = '',
             custom_data: dict[str, str] | None = None, ros_distro: str = 'jazzy') -> dict:
    """The ``rosbag2_bagfile_information`` mapping (version 9).

    ``files``: ``[{'path', 'start_ns', 'end_ns', 'count'}]``; times in ns since the epoch.
    """
    count = sum(t.count for t in topics)
    if count == 0:
        start_ns, end_ns = 0, 0
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': max(0, end_ns - start_ns)},
        'starting_time': {'nanoseconds_since_epoch': start_ns},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {
                'name': t.name, 'type': t.type,
                'serialization_format': t.serialization_format,
                'offered_qos_profiles': t.qos,
                'type_description_hash': t.type_hash},
             'message_count': t.count}
            for t in topics],
        'compression_format': compression_format,
        'compression_mode': compression_mode,
        'relative_file_paths': [f['path'] for f in files],
        'files': [
            {'path': f['path'],
             'starting_time': {'nanoseconds_since_epoch': f['start_ns'] if f['count'] else 0},
             'duration': {'nanoseconds': max(0, f['end_ns'] - f['start_ns']) if f['count']
                          else 0},
             'message_count': f['count']}
            for f in files],
        'custom_data': custom_data or None,
        'ros_distro': ros_distro,
    }


def metadata_text(info: dict) -> str:
    """Full ``metadata.yaml`` text for a ``rosbag2_bagfile_information`` mapping."""
    return dump_yaml({'rosbag2_bagfile_information': info}) + '\n'


def write_metadata(bag_dir: str | os.PathLike, info: dict) -> None:
    """Write ``<bag_dir>/metadata.yaml`` atomically (temp file + rename)."""
    with atomic_output(os.path.join(os.fspath(bag_dir), 'metadata.yaml')) as tmp:
        with open(tmp, 'w', encoding='utf-8') as stream:
            stream.write(metadata_text(info))


def load_metadata(bag_dir: str | os.PathLike) -> dict:
    """The ``rosbag2_bagfile_information`` mapping of ``<bag_dir>/metadata.yaml``.

    Raises
    ------
    InputError
        If the file is missing, not YAML, or not a rosbag2 metadata file.
    """
    path = os.path.join(os.fspath(bag_dir), 'metadata.yaml')
    check_input(path, 'metadata.yaml')
    try:
        with open(path, encoding='utf-8-sig') as stream:      # -sig: a BOM is dropped
            text = stream.read()
    except OSError as exc:
        raise InputError(f'{path}: cannot read ({exc.strerror})') from None
    except UnicodeDecodeError as exc:
        raise InputError(f'{path}: not UTF-8 text (byte {exc.start})') from None
    doc = parse_yaml(text, path)
    info = doc.get('rosbag2_bagfile_information') if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise InputError(f'{path}: no rosbag2_bagfile_information mapping')
    return info
