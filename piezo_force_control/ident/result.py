"""The common result of every estimator: a value with its uncertainty, or why there is none.

An estimator never invents a number: when a segment is missing, too short or too noisy,
the parameter comes back as :meth:`Estimate.null` with the reason, and the params file
keeps the default for it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

#: a parameter whose relative standard uncertainty exceeds this is reported as null
DEFAULT_MAX_RELATIVE_UNCERTAINTY = 0.25


@dataclass
class Estimate:
    """One identified parameter.

    Attributes
    ----------
    name : str
        Parameter name (``alpha_o``, ``a``, ``hysteresis.beta`` ...).
    value : float or None
        The estimate in SI units (``unit``), None when not identifiable.
    uncertainty : float or None
        Standard uncertainty (1 sigma), same unit; None when unknown.
    unit : str
        SI unit of value and uncertainty.
    reason : str
        Why the value is None, or a short note on how it was obtained.
    details : dict
        Method-specific figures (segment times, residuals, 95 % interval ...).
    """

    name: str
    value: float | None
    uncertainty: float | None = None
    unit: str = ''
    reason: str = ''
    details: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def null(cls, name: str, reason: str, unit: str = '', **details) -> 'Estimate':
        """A parameter the recording cannot give, with the reason (one line)."""
        return cls(name, None, None, unit, reason, dict(details))

    @property
    def ok(self) -> bool:
        """True when a finite value is available."""
        return self.value is not None and math.isfinite(self.value)

    @property
    def relative_uncertainty(self) -> float:
        """uncertainty / |value| (inf when unknown or the value is zero)."""
        if not self.ok or self.uncertainty is None or self.value == 0:
            return math.inf
        return abs(self.uncertainty) / abs(self.value)

    def ci95(self) -> tuple[float, float] | None:
        """Approximate 95 % interval value +- 1.96 sigma."""
        if not self.ok or self.uncertainty is None:
            return None
        return (self.value - 1.96 * self.uncertainty, self.value + 1.96 * self.uncertainty)

    def gated(self, max_relative: float = DEFAULT_MAX_RELATIVE_UNCERTAINTY,
              what: str = 'segment too short or too noisy') -> 'Estimate':
        """This estimate, or a null one when its relative uncertainty exceeds
        ``max_relative`` (the rejected number stays in the reason, not in ``value``)."""
        if not self.ok:
            return self
        rel = self.relative_uncertainty
        if rel <= max_relative:
            return self
        unc = 'unknown' if self.uncertainty is None else f'{self.uncertainty:.3g}'
        return Estimate.null(
            self.name, f'not identifiable ({what}): estimate {self.value:.4g} +- {unc} '
            f'{self.unit}, relative uncertainty {100 * rel:.0f} % > {100 * max_relative:.0f} %',
            self.unit, **self.details)

    def as_dict(self) -> dict[str, Any]:
        """JSON form: ``{"value", "uncertainty", "unit", "reason", ...details}``."""
        out: dict[str, Any] = {'value': self.value if self.ok else None,
                               'uncertainty': self.uncertainty if self.ok else None,
                               'unit': self.unit, 'reason': self.reason}
        interval = self.ci95()
        if interval is not None:
            out['ci95'] = list(interval)
        out.update(self.details)
        return out

    def __str__(self) -> str:
        if not self.ok:
            return f'{self.name}: not identified ({self.reason})'
        unc = '' if self.uncertainty is None else f' +- {self.uncertainty:.3g}'
        return f'{self.name} = {self.value:.5g}{unc} {self.unit}'.rstrip()
