"""The small base class of every physics block.

A block is one named piece of physics (``hysteresis``, ``creep``, ``object`` ...) with its
parameters declared as :class:`~piezo_force_control.params.ParamSpec` under its own prefix
(``hysteresis.beta``) and, for the optional ones, an ``enabled`` switch. Blocks only hold
validated numbers; :class:`~piezo_force_control.physics.plant.CantileverPlant` turns them
into the coefficients of the one simulation kernel.
"""
from __future__ import annotations

from typing import Any, ClassVar, Mapping

from ..params import ParamSpec, resolve_params


class PhysicsBlock:
    """Base of the physics blocks: declared parameters, values, on/off switch.

    Subclasses set ``name`` (the parameter prefix), ``summary`` (one line),
    ``default_enabled`` (``None`` for a block that is always on) and ``PARAMETERS``
    (specs with short names). Cross-field checks go in :meth:`check`.
    """

    name: ClassVar[str] = ''
    summary: ClassVar[str] = ''
    default_enabled: ClassVar[bool | None] = None
    PARAMETERS: ClassVar[tuple[ParamSpec, ...]] = ()

    def __init__(self, values: Mapping[str, Any] | None = None, where: str = ''):
        head = f'{self.name}.'
        given = {head + k: v for k, v in (values or {}).items()}
        resolved = resolve_params(self.parameter_specs(), given, where=where)
        self.values: dict[str, Any] = {k[len(head):]: v for k, v in resolved.items()}
        self.check(where)

    @classmethod
    def local_specs(cls) -> list[ParamSpec]:
        specs = list(cls.PARAMETERS)
        if cls.default_enabled is not None:
            specs.insert(0, ParamSpec('enabled', cls.default_enabled, '',
                                      f'switch the {cls.name} block on ({cls.summary})'))
        return specs

    @classmethod
    def parameter_specs(cls) -> list[ParamSpec]:
        """Specs with full dotted names (``<block>.<field>``), as nodes declare them."""
        return [ParamSpec(f'{cls.name}.{s.name}', s.default, s.unit, s.description, s.checks)
                for s in cls.local_specs()]

    @property
    def enabled(self) -> bool:
        return bool(self.values.get('enabled', True))

    def __getitem__(self, field: str) -> Any:
        return self.values[field]

    def check(self, where: str) -> None:
        """Cross-field validation; raise InputError naming the field."""

    def to_params(self) -> dict[str, Any]:
        """The block's values with full dotted names."""
        return {f'{self.name}.{k}': v for k, v in self.values.items()}

    def __repr__(self) -> str:
        state = '' if self.default_enabled is None else ('on ' if self.enabled else 'off ')
        fields = ', '.join(f'{k}={v!r}' for k, v in self.values.items() if k != 'enabled')
        return f'{type(self).__name__}({state}{fields})'
