"""ROS 2 parameter files and declared parameters, without rclpy.

A params file has the standard layout ``NODE: ros__parameters: {...}`` (``/**`` matches
every node). Nested mappings become dotted names, as ROS 2 flattens them:
``dynamics: {a: 4.7e-8}`` is the parameter ``dynamics.a``. Every consumer (nodes, CLI,
simulator, controller) works on such flat ``{name: value}`` dicts, described by
:class:`ParamSpec` lists so that nodes can declare them with defaults and descriptions.
"""
from __future__ import annotations

import copy
import functools
import math
import os
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import yaml

from .errors import InputError
from .files import atomic_output, check_input

__all__ = ['ParamSpec', 'flatten', 'load_params_file', 'load_params_sections', 'parse_yaml',
           'ros_params_files', 'check_ros_params_files',
           'resolve_params', 'dump_params_file', 'positive', 'non_negative', 'finite',
           'one_of', 'probability', 'seed_range', 'SEED_MAX']


def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Flatten nested mappings into dotted names, as ROS 2 does for params files."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of :func:`flatten`, for writing readable params files."""
    tree: dict[str, Any] = {}
    for name, value in flat.items():
        node = tree
        parts = name.split('.')
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return tree


#: libyaml's parser when PyYAML has it (10-20x faster than the pure-Python one; the same
#: safe constructor and resolver)
_SAFE_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


class DuplicateKeyError(yaml.YAMLError):
    """A mapping of a YAML document gives one key twice (``line``: 1-based)."""

    def __init__(self, key: Any, line: int):
        super().__init__(f"line {line}: key '{key}' given twice")
        self.key = key
        self.line = line


class _UniqueKeyLoader(_SAFE_LOADER):
    """The safe loader, refusing a key given twice in one mapping (PyYAML keeps the last
    silently). Merge keys (``<<``) may be overridden, as YAML allows."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == 'tag:yaml.org,2002:merge':
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    duplicate = key in seen
                    seen.add(key)
                except TypeError:             # unhashable: the constructor says so
                    continue
                if duplicate:
                    raise DuplicateKeyError(key, key_node.start_mark.line + 1)
        return super().construct_mapping(node, deep=deep)


def parse_yaml(text: str, where: str) -> Any:
    """The YAML document of ``text`` (safe types only), every key of a mapping once.

    Parameters
    ----------
    text
        The document.
    where
        What ``text`` is (a file name, a flag), the prefix of the error.

    Raises
    ------
    InputError
        ``WHERE: line N: key 'x' given twice``, or ``WHERE: not valid YAML (line N)``.
    """
    try:
        return copy.deepcopy(_parse_yaml(text))       # the cached parse stays as read
    except DuplicateKeyError as exc:
        raise InputError(f'{where}: {exc}') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        line = f' (line {mark.line + 1})' if mark is not None else ''
        raise InputError(f'{where}: not valid YAML{line}') from None


@functools.lru_cache(maxsize=64)
def _parse_yaml(text: str) -> Any:
    """The YAML document of ``text``, parsed once per distinct text (bringup reads the
    same params files for every node's merged parameters: 68 parses, 0.5-1 s, before)."""
    return yaml.load(text, Loader=_UniqueKeyLoader)


def load_params_sections(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """Read a params file into ``{node_name: {dotted.name: value}}``.

    Raises
    ------
    InputError
        The file is missing, is not YAML, or lacks the ``ros__parameters`` layout.
    """
    path = os.fspath(path)
    check_input(path, 'params file')
    try:
        with open(path, encoding='utf-8-sig') as stream:      # -sig: a BOM is dropped
            text = stream.read()
    except IsADirectoryError:
        raise InputError(f'{path}: is a directory, expected a params file') from None
    except OSError as exc:
        raise InputError(f'{path}: cannot read params file: {exc.strerror}') from None
    except UnicodeDecodeError as exc:
        raise InputError(f'{path}: not UTF-8 text (byte {exc.start}); expected a YAML '
                         f'params file') from None
    document = parse_yaml(text, path)
    if not isinstance(document, Mapping) or not document:
        raise InputError(f'{path}: expected "NODE: ros__parameters: ..." at the top level')
    sections = {}
    for node, body in document.items():
        if not isinstance(body, Mapping) or 'ros__parameters' not in body:
            raise InputError(f'{path}: {node}: missing "ros__parameters"')
        params = body['ros__parameters']
        if params is None:
            params = {}
        if not isinstance(params, Mapping):
            raise InputError(f'{path}: {node}.ros__parameters: expected a mapping')
        sections[str(node).lstrip('/')] = flatten(params)
    return sections


def ros_params_files(argv: Iterable[str]) -> list[str]:
    """The params files named in a node's command line (``--params-file FILE`` within
    ``--ros-args``, as ``ros2 run``/``ros2 launch`` pass them)."""
    files, in_ros, expect = [], False, False
    for arg in argv:
        if expect:
            files.append(arg)
            expect = False
        elif arg == '--ros-args':
            in_ros = True
        elif arg == '--':
            in_ros = False
        elif in_ros and arg == '--params-file':
            expect = True
    return files


def check_ros_params_files(argv: Iterable[str]) -> None:
    """Read every params file of a node's command line as this package reads params files
    (rcl's own parser takes a key given twice silently, the last value winning).

    Raises
    ------
    InputError
        The first file that is missing, not a regular file, not YAML, without the
        ``ros__parameters`` layout, or with a key given twice
        (``FILE: line N: key 'x' given twice``).
    """
    for path in ros_params_files(argv):
        load_params_sections(path)


def load_params_file(path: str | os.PathLike, node: str) -> dict[str, Any]:
    """The flat parameters of one node in a params file (``/**`` sections merged first).

    A namespaced key (``/ns/cantilever``) matches the node's base name too.
    """
    sections = load_params_sections(path)
    merged: dict[str, Any] = dict(sections.get('**', {}))
    matched = '**' in sections
    for key, params in sections.items():
        if key != '**' and (key == node or key.rsplit('/', 1)[-1] == node):
            merged.update(params)
            matched = True
    if not matched:
        raise InputError(f'{os.fspath(path)}: no section for node "{node}" '
                         f'(sections: {", ".join(sorted(sections))})')
    return merged


def dump_params_file(path: str | os.PathLike, sections: Mapping[str, Mapping[str, Any]],
                     header: str = '') -> None:
    """Write ``{node: flat params}`` as a params file, atomically (temp file + rename)."""
    document = {node: {'ros__parameters': unflatten(params)}
                for node, params in sections.items()}
    text = yaml.safe_dump(document, sort_keys=False, default_flow_style=None)
    if header:
        text = ''.join(f'# {line}\n' for line in header.splitlines()) + text
    with atomic_output(path) as tmp:
        with open(tmp, 'w', encoding='utf-8') as stream:
            stream.write(text)


# --- declared parameters -------------------------------------------------------------

Check = Callable[[Any], 'str | None']


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter: dotted name, default, SI unit, description, checks.

    ``checks`` are callables returning ``None`` when the value is fine or a short reason
    (``'must be > 0'``) when it is not.
    """

    name: str
    default: Any
    unit: str
    description: str
    checks: tuple[Check, ...] = field(default=())

    def coerce(self, value: Any, where: str = '') -> Any:
        """Return ``value`` converted to the default's type, or raise InputError."""
        prefix = f'{where}: ' if where else ''
        kind = type(self.default)
        try:
            if kind is bool:
                if not isinstance(value, bool):
                    raise TypeError
                out = value
            elif kind is float:
                if isinstance(value, bool):
                    raise TypeError
                out = float(value)
            elif kind is int:
                if isinstance(value, bool) or (isinstance(value, float)
                                               and not value.is_integer()):
                    raise TypeError
                out = int(value)
            elif kind is str:
                if not isinstance(value, str):
                    raise TypeError
                out = value
            elif kind in (list, tuple):
                if not isinstance(value, (list, tuple)):
                    raise TypeError
                if self.default and isinstance(self.default[0], str):
                    if not all(isinstance(v, str) for v in value):
                        raise TypeError
                    out = list(value)
                else:
                    # YAML 1.1 reads 1e-08 (no dot) as a string; ROS reads it as a number
                    if any(isinstance(v, bool) for v in value):
                        raise TypeError
                    out = [float(v) for v in value]
            else:
                out = value
        except (TypeError, ValueError):
            expected = kind.__name__
            if kind in (list, tuple):
                expected = ('list of str' if self.default and isinstance(self.default[0], str)
                            else 'list of numbers')
            raise InputError(f'{prefix}{self.name}: expected {expected}, '
                             f'got {value!r}') from None
        for check in self.checks:
            reason = check(out)
            if reason:
                raise InputError(f'{prefix}{self.name}: {reason}, got {value!r}')
        return out


def resolve_params(specs: Iterable[ParamSpec], given: Mapping[str, Any], where: str = '',
                   allow_unknown: bool = False) -> dict[str, Any]:
    """Defaults overlaid with ``given``, each value coerced and checked.

    Raises
    ------
    InputError
        Naming the first bad or unknown field (prefixed by ``where``, e.g. the file).
    """
    specs = list(specs)
    by_name = {spec.name: spec for spec in specs}
    if not allow_unknown:
        unknown = sorted(set(given) - set(by_name))
        if unknown:
            prefix = f'{where}: ' if where else ''
            raise InputError(f'{prefix}{unknown[0]}: unknown parameter')
    out = {spec.name: spec.default for spec in specs}
    for name, value in given.items():
        if name in by_name:
            out[name] = by_name[name].coerce(value, where)
    return out


def _all_finite(value: Any) -> bool:
    values = value if isinstance(value, (list, tuple)) else [value]
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def finite(value: Any) -> str | None:
    return None if _all_finite(value) else 'must be finite'


def positive(value: Any) -> str | None:
    values = value if isinstance(value, (list, tuple)) else [value]
    if not _all_finite(value):
        return 'must be finite'
    return None if all(v > 0 for v in values) else 'must be > 0'


def non_negative(value: Any) -> str | None:
    values = value if isinstance(value, (list, tuple)) else [value]
    if not _all_finite(value):
        return 'must be finite'
    return None if all(v >= 0 for v in values) else 'must be >= 0'


def probability(value: Any) -> str | None:
    if not _all_finite(value):
        return 'must be finite'
    return None if 0.0 <= value <= 1.0 else 'must be within [0, 1]'


#: the largest noise seed: the nodes take a seed as a ROS 2 integer parameter (int64), and
#: the command line and the params files take the same ones
SEED_MAX = 2**63 - 1


def seed_range(value: Any) -> str | None:
    """A noise seed: an integer within 0..SEED_MAX (numpy's SeedSequence refuses < 0)."""
    ok = isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= SEED_MAX
    return None if ok else f'must be an integer within 0..{SEED_MAX}'


def one_of(*choices: str) -> Check:
    def check(value: Any) -> str | None:
        return None if value in choices else f'must be one of {", ".join(choices)}'
    return check
