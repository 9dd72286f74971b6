"""What ``usdlayer info`` counts in a bake's root layer: faces, time samples,
and the faces carved at each frame (see :mod:`usd_layered_ground.tools.info`)."""

from __future__ import annotations

import numpy as np
from pxr import Sdf

from ..core.refined_mesh import coarse_of, identify
from ..usd import contract as C
from ..usd import tokens
from ..usd.contract import Bake


def file_format(bake: Bake) -> str:
    """``usda``, ``usdc``, ...: the file format USD read the bake with."""
    return bake.layer.GetFileFormat().formatId


def time_sample_count(bake: Bake) -> int:
    """Time samples of every attribute in the root layer, held keys and variants included."""
    layer = bake.layer

    def count(prim: Sdf.PrimSpec) -> int:
        n = sum(layer.GetNumTimeSamplesForPath(p.path) for p in prim.properties)
        n += sum(count(v.primSpec) for vset in prim.variantSets.values() for v in vset.variants.values())
        return n + sum(count(child) for child in prim.nameChildren)

    return count(layer.pseudoRoot)


def face_count(bake: Bake) -> int:
    """Faces of all tiles of all layers, counted from their faceVertexCounts.

    Contract v2 holds every tile once, in the rest class; v1 in every layer.
    """
    if bake.has_rest:
        holders, per_tile = [bake.rest_specs()], bake.layers
    else:
        holders, per_tile = [bake.tile_specs(k) for k in range(bake.layers)], 1
    faces = 0
    for specs in holders:
        for _, _, tile in specs:
            counts = tile.attributes.get("faceVertexCounts")
            if counts is not None and counts.HasInfo("default"):
                faces += len(counts.default) * per_tile
    if bake.cover is not None:  # v7: the tiles under the rest cover, at the carving grid's faces
        g = bake.grid
        for r, c in bake.tiles():
            if bake.covered(r, c):
                j0, j1, i0, i1 = g.tile_faces(r, c)
                faces += (j1 - j0) * (i1 - i0) * bake.layers
    return faces


def cover_summary(bake: Bake) -> tuple[int, int, str] | None:
    """(tiles reached, cover blocks, cover form) of a sparse bake (v7); None for any other."""
    if bake.cover is None:
        return None
    blocks = [child for child in bake.layer.GetPrimAtPath(C.REST_PATH).nameChildren
              if C.parse_cover_name(child.name)]
    return len(bake.reached_tiles()), len(blocks), bake.cover.form


def carved_per_frame(bake: Bake, frames: np.ndarray) -> np.ndarray:
    """(F,) int64 — total ``len(holeIndices)`` over every tile of every layer at each
    of ``frames`` (holes "topology": the faces its faceVertexCounts leaves out):
    the faces carved so far. Tiles at rest have no spec in their layer, and no holes."""
    carved = np.zeros(frames.shape, np.int64)
    topology = bake.holes == "topology"
    for k in range(bake.layers):
        for r, c, tile in bake.hole_specs(k):
            attr = tile.attributes.get(tokens.COUNTS if topology else tokens.HOLES)
            if attr is None:
                continue
            j0, j1, i0, i1 = bake.grid.tile_faces(r, c)
            n = _holes_at(bake.layer, attr, frames, _coarse_holes(bake, tile, j1 - j0, i1 - i0)
                          if k == 0 and not topology else len)
            if topology:
                n = (j1 - j0) * (i1 - i0) - n
            carved += n
    return carved


def _coarse_holes(bake: Bake, tile: Sdf.PrimSpec, fh: int, fw: int):
    """len(holeIndices) of a top-layer tile's sample at t, in carving-grid faces: a refined
    sample's (contract v6) counted from its displayOpacity sample at t. A tile whose
    faceVertexCounts have no time samples keeps the rest topology, never refined: ``len``."""
    rc = C.parse_tile_name(tile.name)
    if bake.layer.GetNumTimeSamplesForPath(bake.tile_attr(0, *rc, tokens.COUNTS)) == 0:
        return len
    opacity = tile.attributes.get(tokens.OPACITY)
    indices = bake.tile_attr(0, *rc, tokens.INDICES)

    def count(value, t) -> int:
        op = bake.layer.QueryTimeSample(opacity.path, t) if opacity is not None and len(value) else None
        if op is None or len(op) == fh * fw:
            return len(value)
        got = coarse_of(np.asarray(op), fh, fw, faces=True, indices=bake.value_at(indices, t))
        return len(value) if len(got) != fh * fw else int(np.count_nonzero(got == 0))
    return count


def refined_tiles(bake: Bake) -> list[tuple[int, int, float, int]]:
    """(row, col, frame, factor) of every refined top-layer tile (contract v6): the frame its
    faceVertexCounts first hold the refined tile's faces."""
    out = []
    for r, c, tile in bake.tile_specs(0):
        attr = tile.attributes.get(tokens.COUNTS)
        j0, j1, i0, i1 = bake.grid.tile_faces(r, c)
        for t in bake.layer.ListTimeSamplesForPath(attr.path) if attr is not None else ():
            topo = identify(j1 - j0, i1 - i0, bake.value_at(bake.tile_attr(0, r, c, tokens.INDICES), t))
            if topo is not None:
                out.append((r, c, t, topo.f))
                break
    return out


def _holes_at(layer: Sdf.Layer, spec: Sdf.AttributeSpec, frames: np.ndarray, count=None) -> np.ndarray:
    """(F,) int64 — len(holeIndices) of one tile at each frame, held as USD
    holds int arrays: the last sample at or before the frame, the first sample
    before it, the default when there are no samples."""
    times = layer.ListTimeSamplesForPath(spec.path)
    if not times:
        default = spec.default if spec.HasInfo("default") else None
        return np.full(frames.shape, 0 if default is None else len(default), np.int64)
    count = count if count is not None and count is not len else (lambda v, t: len(v))
    lengths = np.array([count(layer.QueryTimeSample(spec.path, t), t) for t in times], np.int64)
    i = np.searchsorted(np.asarray(times), frames, side="right") - 1
    return lengths[np.clip(i, 0, None)]


def outlined_lower_tiles(bake: Bake) -> int | None:
    """How many lower-layer tiles (Layer_001 on) hold time-sampled points of their own in a bake
    of ``outline`` 'contour' (contract v9: its hole edges move there); None for any other bake."""
    if bake.param("outline") != "contour":
        return None
    return sum(1 for k in range(1, bake.layers) for r, c, _ in bake.tile_specs(k)
               if bake.layer.GetNumTimeSamplesForPath(bake.tile_attr(k, r, c, tokens.POINTS)))


def art_direction(bake: Bake) -> list[str]:
    """What art direction a bake used (contract v8), one phrase each: its painted softness,
    the colliders with rule parameters of their own, its accumulation rate; empty for none."""
    import json

    prim = bake.layer.GetPrimAtPath(C.GROUND_PATH)
    data = dict(prim.customData).get(C.CUSTOM_DATA_KEY, {}) if prim else {}
    out = []
    if data.get(C.SOFTNESS):
        field = bake.param("softnessField")
        out.append(f"painted softness (the image @{field.path}@)" if field
                   else "painted softness (primvars:layeredGround:softness)")
    own = json.loads(data.get(C.COLLIDER_RULES) or "{}")
    if own:
        names = sorted({name for values in own.values() for name in values})
        out.append(f"{len(own)} collider{'s' * (len(own) != 1)} with rules of {'their' if len(own) != 1 else 'its'} "
                   f"own ({', '.join(names)})")
    spec = bake.layer.GetAttributeAtPath(Sdf.Path(f"{C.GROUND_PATH}.{C.param_attr('accumulationRate')}"))
    if spec is not None:
        n = bake.layer.GetNumTimeSamplesForPath(spec.path)
        rate = f"keyed ({n} keys)" if n else f"{float(spec.default):g}"
        out.append(f"accumulationRate {rate} layer spacings a second")
    return out
