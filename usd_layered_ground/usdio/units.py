"""Colliders authored in other units than the shot's: USD does not rescale a
reference, payload or sublayer whose layer says another ``metersPerUnit``, so
a metre asset referenced into a centimetre shot is 100 x too small. Each
collider's layers are looked at once, when the colliders are found."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

from pxr import Sdf, Usd

_KEY = "metersPerUnit"


def _authored(layer: Sdf.Layer) -> float | None:
    root = layer.pseudoRoot
    return float(root.GetInfo(_KEY)) if root.HasInfo(_KEY) else None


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


def mismatch(prim: Usd.Prim, stage_mpu: float) -> tuple[Sdf.Layer, float] | None:
    """The first layer the prim comes from that authors a metersPerUnit other than the stage's
    (and that value), or None."""
    for layer in _candidate_layers(prim):
        mpu = _authored(layer)
        if mpu is not None and not math.isclose(mpu, stage_mpu, rel_tol=1e-9):
            return layer, mpu
    return None


def warn_of_foreign_units(sources, stage_mpu: float) -> None:
    """Warn once per collider prim (``sources``: ColliderSources) whose layers author another
    metersPerUnit than the stage's."""
    seen = set()
    for src in sources:
        key = str(src.prim.GetPath())
        if key in seen:
            continue
        seen.add(key)
        got = mismatch(src.prim, stage_mpu)
        if got is None:
            continue
        layer, mpu = got
        name = layer.realPath or layer.identifier
        warnings.warn(f"collider <{src.path}> comes from @{Path(name).name}@, which says metersPerUnit = "
                      f"{mpu:g}, while the stage says {stage_mpu:g}: USD does not rescale a reference, "
                      f"payload or sublayer, so it is read in the stage's units, {stage_mpu / mpu:g} x the size "
                      f"it was modelled at; scale it where you reference it",
                      stacklevel=4)
