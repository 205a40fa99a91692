"""ROS 2 message definitions for MCAP schemas, as rosbag2 writes them.

rosbag2 (Jazzy) stores each topic's type as a ``ros2msg`` schema: the type's own ``.msg``
text followed by every type it depends on, each after a line of 80 ``=`` and a
``MSG: pkg/Name`` line, depth first, dependencies in sorted order, each type once. Foxglove,
``mcap_ros2`` and ``rosbags`` all decode from that text, so it has to be complete.

The ``.msg`` files are looked up where ament puts them (``<prefix>/share/<pkg>/msg/``, for
every prefix on ``AMENT_PREFIX_PATH`` and ``sys.prefix``), with embedded copies of the
package's contract types as a fallback. Type hashes (``RIHS01_...``, REP 2011) come from the
``.json`` file beside each ``.msg``.
"""
from __future__ import annotations

import functools
import json
import os
import re
import sys
from dataclasses import dataclass

from ..errors import InputError
from ._embedded_msgs import EMBEDDED

SEPARATOR = '=' * 80 + '\n'

# rosbag2_cpp's LocalMessageDefinitionSource regex: the type of each field line.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
_IDENT = r'[A-Za-z][A-Za-z0-9_]*'
_NAME = re.compile(rf'^({_IDENT})/(?:({_IDENT})/)?({_IDENT})$')


@dataclass(frozen=True)
class MessageDefinition:
    """A full ros2msg schema: ``name`` (``pkg/msg/Name``), ``text`` and RIHS01 ``type_hash``."""

    name: str
    text: str
    type_hash: str
    encoding: str = 'ros2msg'


def normalize_type(msg_type: str) -> str:
    """``pkg/Name`` or ``pkg/msg/Name`` -> ``pkg/msg/Name``; InputError on anything else."""
    match = _NAME.match(msg_type or '')
    if not match:
        raise InputError(f'message type {msg_type!r}: expected pkg/msg/Name')
    pkg, namespace, name = match.groups()
    return f'{pkg}/{namespace or "msg"}/{name}'


def _share_prefixes() -> list[str]:
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    seen: list[str] = []
    for prefix in prefixes:
        if prefix not in seen:
            seen.append(prefix)
    return seen


@functools.lru_cache(maxsize=256)
def _load(full_type: str) -> tuple[str, str]:
    """(.msg text, RIHS01 hash or '') of ``pkg/msg/Name``; InputError if nowhere found."""
    pkg, namespace, name = full_type.split('/')
    for prefix in _share_prefixes():
        base = os.path.join(prefix, 'share', pkg, namespace, name)
        if os.path.isfile(base + '.msg'):
            with open(base + '.msg', encoding='utf-8') as stream:
                text = stream.read()
            type_hash = ''
            try:
                with open(base + '.json', encoding='utf-8') as stream:
                    hashes = json.load(stream).get('type_hashes', [])
                type_hash = next((h['hash_string'] for h in hashes
                                  if h.get('type_name') == full_type), '')
            except (OSError, ValueError, KeyError, TypeError):
                type_hash = ''
            if not type_hash and full_type in EMBEDDED:
                type_hash = EMBEDDED[full_type][1]
            return text, type_hash
    if full_type in EMBEDDED:
        return EMBEDDED[full_type]
    raise InputError(f'message type {full_type}: no .msg definition found '
                     f'(searched share/ of {os.pathsep.join(_share_prefixes())})')


def _dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        deps.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(deps)


@functools.lru_cache(maxsize=256)
def message_definition(msg_type: str) -> MessageDefinition:
    """The full ros2msg schema of ``msg_type``, exactly as rosbag2 (Jazzy) builds it.

    Raises
    ------
    InputError
        If the type or one of its dependencies has no ``.msg`` file and no embedded copy.
    """
    root = normalize_type(msg_type)
    seen: set[str] = set()

    def append(written_name: str, depth: int) -> str:
        if depth <= 0:
            raise InputError(f'message type {root}: definition nested too deeply')
        full = normalize_type(written_name)
        text, _ = _load(full)
        out = text
        for dep in _dependencies(text, full.split('/')[0]):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + SEPARATOR + f'MSG: {dep}\n' + append(dep, depth - 1)
        return out

    text = append(root, 50)
    return MessageDefinition(root, text, _load(root)[1])


def default_qos_profiles() -> list[dict]:
    """The offered QoS that ``ros2 bag record`` (Jazzy) stores for a default rclpy publisher.

    Discovery does not report history/depth, so rosbag2 records ``unknown``/0; durations
    are ``RMW_DURATION_INFINITE``.
    """
    infinite = {'sec': 9223372036, 'nsec': 854775807}
    return [{
        'history': 'unknown', 'depth': 0, 'reliability': 'reliable',
        'durability': 'volatile', 'deadline': dict(infinite), 'lifespan': dict(infinite),
        'liveliness': 'automatic', 'liveliness_lease_duration': dict(infinite),
        'avoid_ros_namespace_conventions': False}]
