"""Keyed parameters: a value with time samples, read at every frame.

The parameters where a ramp over a shot makes sense (``Spec.keyable``) may be
authored with time samples on the ground prim. A :class:`Keyed` holds them;
:meth:`Keyed.at` resolves one at a timecode as USD does: held before the
first and after the last sample, linear between two samples for numbers and
for number lists of equal length, held for booleans.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any


@dataclass(frozen=True)
class Keyed:
    """Time samples ``((t, value), ...)``, in time order."""

    samples: tuple[tuple[float, Any], ...]

    def at(self, t: float) -> Any:
        s = self.samples
        if t <= s[0][0]:
            return s[0][1]
        if t >= s[-1][0]:
            return s[-1][1]
        lo = max(i for i, (ts, _) in enumerate(s) if ts <= t)
        (t0, a), (t1, b) = s[lo], s[lo + 1]
        if t == t0 or isinstance(a, bool):
            return a
        u = (t - t0) / (t1 - t0)
        if isinstance(a, (int, float)):
            return (1.0 - u) * a + u * b
        if isinstance(a, (tuple, list)) and len(a) == len(b):
            return tuple((1.0 - u) * x + u * y for x, y in zip(a, b))
        return a  # lists of other lengths hold, as USD holds them

    def to_json(self) -> dict:
        return {"keyed": [[t, list(v) if isinstance(v, tuple) else v] for t, v in self.samples]}


def ever_on(v: Any) -> bool:
    """Whether a value, or any time sample of a :class:`Keyed` one, is on (true, or not 0):
    conserve mode or a rate that acts at some time of the shot."""
    return any(bool(x) for _, x in v.samples) if isinstance(v, Keyed) else bool(v)


def at_time(params, t: float):
    """``params`` (a :class:`~.specs.Params`) with every keyed value resolved at t."""
    keyed = {name: v.at(t) for name, v in vars(params).items() if isinstance(v, Keyed)}
    return replace(params, **keyed) if keyed else params

