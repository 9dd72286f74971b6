"""Colliders authored in other units or another up axis than the shot's: USD
neither rescales nor rotates a reference, payload or sublayer whose layer says
another ``metersPerUnit`` or ``upAxis``, so a metre asset referenced into a
centimetre shot is 100 x too small, and a Y-up asset in a Z-up shot lies on its
side. Each collider's layers are looked at once, when the colliders are found."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

from pxr import Sdf, Usd

_KEY = "metersPerUnit"
_UP = "upAxis"


def _authored(layer: Sdf.Layer, key: str = _KEY):
    root = layer.pseudoRoot
    if not root.HasInfo(key):
        return None
    value = root.GetInfo(key)
    return float(value) if key == _KEY else str(value)


def _candidate_layers(prim: Usd.Prim) -> list[Sdf.Layer]:
    """The layers holding the prim's specs, the defining (weakest) first, then the root layer
    of every layer stack its prim index brings in (a referenced asset's root layer)."""
    got = [spec.layer for spec in reversed(prim.GetPrimStack())]
    index = prim.GetPrimIndex()
    nodes = [index.rootNode] if index.IsValid() else []
    roots = []
    while nodes:
        node = nodes.pop()
        root = node.layerStack.identifier.rootLayer if node.layerStack else None
        if root is not None and node != index.rootNode:
            roots.append(root)
        nodes.extend(node.children)
    return got + roots


def _foreign(layers: list[Sdf.Layer], key: str, stage_value, same) -> tuple[Sdf.Layer, object] | None:
    """The first of ``layers`` that authors ``key`` with a value not ``same`` as the stage's
    (and that value), or None."""
    for layer in layers:
        value = _authored(layer, key)
        if value is not None and not same(value, stage_value):
            return layer, value
    return None


def _same_units(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9)


def warn_of_foreign_units(gprims, stage_mpu: float, stage_up: str | None = None) -> None:
    """Warn once per collider prim (``gprims``: ColliderGprims) whose layers author another
    metersPerUnit, or another upAxis (``stage_up``, when given), than the stage's."""
    seen = set()
    for src in gprims:
        key = str(src.prim.GetPath())
        if key in seen:
            continue
        seen.add(key)
        layers = _candidate_layers(src.prim)
        got = _foreign(layers, _KEY, stage_mpu, _same_units)
        if got is not None:
            layer, mpu = got
            warnings.warn(f"collider <{src.path}> comes from @{_name(layer)}@, which says metersPerUnit = "
                          f"{mpu:g}, while the stage says {stage_mpu:g}: USD does not rescale a reference, "
                          f"payload or sublayer, so it is read in the stage's units, {stage_mpu / mpu:g} x the "
                          f"size it was modelled at; scale it where you reference it", stacklevel=4)
        up = _foreign(layers, _UP, stage_up, str.__eq__) if stage_up is not None else None
        if up is not None:
            layer, axis = up
            warnings.warn(f"collider <{src.path}> comes from @{_name(layer)}@, which says upAxis = {axis}, "
                          f"while the stage says {stage_up}: USD does not rotate a reference, payload or "
                          f"sublayer, so it lies on its side in the shot; rotate it where you reference it",
                          stacklevel=4)


def _name(layer: Sdf.Layer) -> str:
    return Path(layer.realPath or layer.identifier).name
