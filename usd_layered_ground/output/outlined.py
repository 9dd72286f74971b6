"""The resume record of hole outlines (``outline`` 'contour', :mod:`..core.outline`).

The points samples of a contour bake hold where its vertices moved in float32; a resumed bake
needs them exactly, and which were placed by a contour. Each checkpoint writes, for each tile
(row, column) one of whose layers changed since the last, one float64 array attribute
``outline_RRR_CCC`` of the resume record: for every layer of that tile with moved vertices, its
index, then its (fh + 1) x (fw + 1) x 3 values (dx, dy, traced).
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf

from ..core.state import GroundState
from ..usd import contract as C

KIND = "outline"  #: the resume attributes' kind (:func:`..usd.contract.resume_attr_name`)


def outline_record(state: GroundState) -> dict[str, np.ndarray]:
    """The resume attributes of the tiles changed since the last checkpoint (by the ground's indices);
    the checkpoint clears ``state.outline.unsaved`` once it has saved them."""
    ol, (r0, c0) = state.outline, state.grid.tile_origin
    tiles = sorted({(r, c) for _, r, c in ol.unsaved})  # (the caller clears them once saved)
    out = {}
    for r, c in tiles:
        parts = []
        for k in np.flatnonzero(ol._slot_of[:, r, c] >= 0).tolist():
            parts += [np.array([float(k)]), ol.slot_values(k, r, c).ravel()]
        out[C.resume_attr_name(KIND, r + r0, c + c0)] = np.concatenate(parts)
    return out


def restore_outline(state: GroundState, layer: Sdf.Layer) -> None:
    """Put the partial file's outline record back into ``state.outline``."""
    ol, (r0, c0), g = state.outline, state.grid.tile_origin, state.grid
    spec = layer.GetPrimAtPath(C.RESUME_PATH)
    for attr in spec.attributes if spec else ():
        parsed = C.parse_resume_attr_name(attr.name)
        if parsed is None or parsed[0] != KIND:
            continue
        _, r, c = parsed
        r, c = r - r0, c - c0
        if not (0 <= r < g.tiles_v and 0 <= c < g.tiles_u):
            continue
        j0, j1, i0, i1 = g.tile_faces(r, c)
        shape = (j1 - j0 + 1, i1 - i0 + 1, 3)
        size = 1 + shape[0] * shape[1] * 3
        value = np.asarray(attr.default, dtype=np.float64)
        for at in range(0, len(value) - size + 1, size):
            ol.load(int(value[at]), r, c, value[at + 1:at + size].reshape(shape))


def count_lower_points(layer: Sdf.Layer, layers: int) -> int:
    """The time samples of the lower layers' tile ``points`` a bake's layer holds (rest and held
    keys too): what the writer counts as it authors them (:attr:`..output.layout.LayerStack.lower_points_samples`)."""
    n = 0
    for k in range(1, layers):
        spec = layer.GetPrimAtPath(C.layer_path(k))
        for child in spec.nameChildren if spec else ():
            attr = child.attributes.get("points")
            if attr is not None:
                n += len(layer.ListTimeSamplesForPath(attr.path))
    return n
