"""Lengths: a number in stage units, or text with a unit suffix (``2cm``,
``0.5m``, ``10mm``), converted with the stage's ``metersPerUnit``."""

from __future__ import annotations

import math
import re

from ..errors import ParameterError

UNIT_METERS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "km": 1000.0, "in": 0.0254, "ft": 0.3048}
_LENGTH_RE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([a-z]*)\s*$")
#: What a length given as text must look like, for error messages.
LENGTH_HINT = (f"expected a number in stage units or a length such as 2cm, 0.5m, 10mm "
               f"(units: {', '.join(UNIT_METERS)})")


def split_length(text: str) -> tuple[float, str] | None:
    """``(number, unit)`` of a length given as text (unit "" for stage units),
    or None when it is not one."""
    m = _LENGTH_RE.match(text)
    if not m or (m.group(2) and m.group(2) not in UNIT_METERS):
        return None
    return float(m.group(1)), m.group(2)


def parse_length(value: float | str, meters_per_unit: float, *, what: str) -> float:
    """A length in stage units from a number (stage units) or text with a unit suffix."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        out = float(value)
    else:
        parsed = split_length(str(value))
        if parsed is None:
            raise ParameterError(f"{what} = {value!r}: {LENGTH_HINT}")
        out, unit = parsed
        if unit:
            out = out * UNIT_METERS[unit] / meters_per_unit
    if not math.isfinite(out) or out <= 0:
        raise ParameterError(f"{what} = {value!r}: must be a length > 0")
    return out


#: metersPerUnit -> the unit's name, for the units a stage commonly uses
_UNIT_NAMES = {1.0: "m", 0.01: "cm", 0.001: "mm", 0.1: "dm", 1000.0: "km", 0.0254: "in", 0.3048: "ft"}


def unit_names(meters_per_unit: float) -> tuple[str, str]:
    """(length, volume) unit names of a stage: ``("cm", "cm³")``, or
    ``("units of 0.05 m", "(units of 0.05 m)³")`` for an uncommon unit."""
    for mpu, name in _UNIT_NAMES.items():
        if abs(meters_per_unit - mpu) <= 1e-9 * mpu:
            return name, f"{name}³"
    name = f"units of {meters_per_unit:g} m"
    return name, f"({name})³"
