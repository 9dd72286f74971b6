"""The values the writer authors for a frame's dirty tiles, made per kind for
every tile at once (:meth:`.writer.Writer.write_frame`): one gather of the
tiles' opacity or normals from the state, one pass of numpy over the batch,
then one Vt array per tile.

Each array is the one a tile-by-tile writer would make, to the bit: the
opacity divided in float32 (a correctly rounded division, the same bits as a
table of the 256 quotients and 5x faster than gathering from one), holes from
one flat ``np.flatnonzero`` (8x faster than ``np.nonzero`` in 2-d), normals
converted by ``FromNumpy`` from flat rows (13 us a tile against 18 us for an
(N, 3) array), on a Z-up stage straight from the state's store.
"""

from __future__ import annotations

import numpy as np
from pxr import Vt

from ..core.state import OPACITY, GroundState
from .rest_tiles import RestTiles

#: displayOpacity = stored uint8 opacity / 255, in float32
_OPACITY_SCALE = np.float32(255)



Key = tuple[int, int, int]  #: a tile of the ground: (layer, row, column)


def by_size(state: GroundState, keys: list[Key]) -> dict[tuple[int, int], list[Key]]:
    """Tiles grouped by their size in faces: each group is one batch."""
    if not keys:
        return {}
    g, t = state.grid, state.grid.tile
    if g.nv % t == 0 and g.nu % t == 0:  # every tile whole
        return {(t, t): keys}
    fh, fw = state.tile_sizes(keys)
    groups: dict[tuple[int, int], list[Key]] = {}
    for key, size in zip(keys, zip(fh.tolist(), fw.tolist())):
        groups.setdefault(size, []).append(key)
    return groups


def hole_values(state: GroundState, rest: RestTiles, holes_form: str, keys: list[Key]) -> dict[Key, dict]:
    """{tile: {attribute key: (value, bytes)}} — what the hole form ``holes_form``
    writes of each tile's opacity, made for all ``keys`` at once."""
    out: dict[Key, dict] = {}
    for (fh, fw), group in by_size(state, keys).items():
        ops = state.opacity_tiles(group).reshape(len(group), -1)
        whole = ops.min(axis=1) == 255
        faces = fh * fw
        if holes_form != "topology":
            lut = ops.astype(np.float32) / _OPACITY_SCALE
            carved = np.flatnonzero(ops.ravel() == 0)
            face = (carved % faces).astype(np.int32)
            ends = np.searchsorted(carved, faces * np.arange(len(group) + 1))
        if holes_form != "opacity":
            counts0, indices0 = rest.topo(fh, fw)
            quads = rest.quads(fh, fw)
        for n, key in enumerate(group):
            got = out[key] = {}
            if holes_form != "topology":
                if whole[n]:
                    opacity, holes = rest.opaque(faces)
                else:
                    opacity = Vt.FloatArray.FromNumpy(lut[n])
                    holes = Vt.IntArray.FromNumpy(face[ends[n]:ends[n + 1]])
                got[OPACITY] = (opacity, 4 * faces)
                got["holes"] = (holes, 4 * len(holes))
            if holes_form != "opacity":
                # a carved face (opacity 0) is left out; every face kept is opaque
                counts, indices = counts0, indices0
                if not whole[n]:
                    kept = quads[ops[n] > 0]
                    counts = Vt.IntArray.FromNumpy(np.full(len(kept), 4, np.int32))
                    indices = Vt.IntArray.FromNumpy(kept.ravel())
                got["counts"] = (counts, 4 * len(counts))
                got["indices"] = (indices, 4 * len(indices))
    return out


def normals_values(state: GroundState, rest: RestTiles, keys: list[Key]) -> dict[Key, tuple]:
    """{tile: (normals in stage axes, bytes)}, made for all ``keys`` at once; rest
    normals are shared by every layer."""
    out: dict[Key, tuple] = {}
    own = []
    for key in keys:
        if state.has_normal_overrides(*key):
            own.append(key)
        else:
            v = rest.rest_normals(key[1], key[2])
            out[key] = (v, 12 * len(v))
    for group in by_size(state, own).values():
        if rest.identity:  # the store's own rows (views of whole tiles), no copy
            rows = state.normals_rows(group)
        else:
            rows = rest.to_stage(state.normals_tiles(group).reshape(-1, 3)).reshape(len(group), -1)
        # one flat float32 row per tile: FromNumpy of a flat array is the faster path
        for key, row in zip(group, rows):
            out[key] = (Vt.Vec3fArray.FromNumpy(row), 4 * len(row))
    return out
