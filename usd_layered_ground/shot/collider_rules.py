"""A collider's own rule parameters: read from its ``LayeredGroundColliderAPI``, checked, and
resolved at each frame over the ground's (docs/parameters.md, A collider's own rule parameters).

``ringHeights``, ``displacementScale``, ``displacementMax``, ``blendFraction``,
``compression`` and ``conserve``, authored on a collider (or on the group with the API
that stands for it), override the ground's values for the matter that collider moves,
whatever source gave the ground's (flags, a parameter file, the ground prim): flags and
files set the ground. Only authored values count, and of them only those that differ from
the ground's (at some key): one equal to the ground's throughout changes nothing. Keyed,
they are resolved at every frame as the ground's keyed parameters are (:mod:`..params.keyed`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from ..params import SPEC_BY_NAME, Params, replace
from ..params.check import check_own_rules
from ..params.keyed import Keyed
from ..usd.parameters import collider_rules


@dataclass(frozen=True)
class OwnRules:
    """One collider's own rule parameters, checked: by parameter name, a value or a :class:`Keyed`."""

    values: dict[str, Any]

    @property
    def keyed(self) -> bool:
        """Whether one of them has time samples: they may change from frame to frame."""
        return any(isinstance(v, Keyed) for v in self.values.values())

    def over(self, ground: Params, t: float) -> Params:
        """The ground's parameters at ``t`` (keyed ones resolved) with this collider's own at ``t``."""
        return replace(ground, **{k: v.at(t) if isinstance(v, Keyed) else v for k, v in self.values.items()})

    def record(self) -> dict:
        """What the output records of them (by USD attribute name, keyed ones as their keys)."""
        return {SPEC_BY_NAME[k].usd.split(":", 1)[1]: (v.to_json() if isinstance(v, Keyed) else
                                                       list(v) if isinstance(v, tuple) else v)
                for k, v in sorted(self.values.items())}


def read_own_rules(colliders: list, ground: Params) -> dict[str, dict]:
    """Read and check every collider's own rule parameters against the ground's parameters
    ``ground`` (its ring count, its refinement), setting each collider's ``rules`` (an
    :class:`OwnRules`, or None: the ground's). Returns the record of them, by collider
    path (empty when no collider has any). Raises ParameterError naming the attribute."""
    record: dict[str, dict] = {}
    seen: dict[str, OwnRules | None] = {}  # by prim path: the instances of a prototype share it
    for src in colliders:
        key = str(src.prim.GetPath())
        if key not in seen:
            found = collider_rules(src.prim)
            own = check_own_rules({k: v for k, (_, v) in found.items()},
                                  {k: o for k, (o, _) in found.items()}, ground) if found else {}
            own = {k: v for k, v in own.items() if _differs(v, getattr(ground, k))}
            seen[key] = OwnRules(own) if own else None
        src.rules = seen[key]
        if src.rules is not None:
            record[src.path] = src.rules.record()
    return record


def _differs(own, ground) -> bool:
    """Whether a collider's checked value (or keys) differs from the ground's at some time: one
    equal to the ground's throughout changes nothing, so it is no art direction (no record,
    no v8 stamp: the bake is byte for byte the one without it)."""
    if isinstance(own, Keyed) and isinstance(ground, Keyed):
        return own.samples != ground.samples
    if isinstance(own, Keyed):
        return any(v != ground for _, v in own.samples)
    return isinstance(ground, Keyed) or own != ground


def record_text(record: dict) -> str:
    """The record as the output's customData holds it: JSON text, keys sorted."""
    return json.dumps(record, sort_keys=True, separators=(",", ":"))
