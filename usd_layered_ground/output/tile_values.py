"""The values the writer authors for a frame's dirty tiles, made per kind for
every tile at once (:meth:`.writer.Writer.write_frame`): one gather of the
tiles' opacity or normals from the state, one pass of numpy over the batch,
then one numpy array per tile (the author makes the Vt arrays:
:mod:`.authoring`), or None where the tile holds its rest value.

Each array is the one a tile-by-tile writer would make, to the bit: the
opacity divided in float32 (a correctly rounded division, the same bits as a
table of the 256 quotients and 5x faster than gathering from one), holes from
one flat ``np.flatnonzero`` (8x faster than ``np.nonzero`` in 2-d), normals
as flat rows (``FromNumpy`` converts them 13 us a tile against 18 us for an
(N, 3) array), on a Z-up stage straight from the state's store.
"""

from __future__ import annotations

import numpy as np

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


def hole_values(state: GroundState, rest: RestTiles, holes_form: str, keys: list[Key]) -> dict[Key, tuple]:
    """{tile: (values, bytes)} — what the hole form ``holes_form`` writes of each tile's
    opacity, made for all ``keys`` at once: one array (None: the rest value) and its bytes
    per attribute, in :func:`.authoring.kind_attrs` order (opacity and holes, then
    counts and indices)."""
    out: dict[Key, tuple] = {}
    flat, topology = holes_form != "topology", holes_form != "opacity"
    for (fh, fw), group in by_size(state, keys).items():
        ops = state.opacity_tiles(group).reshape(len(group), -1)
        whole = (ops.min(axis=1) == 255).tolist()
        faces = fh * fw
        if flat:
            lut = ops.astype(np.float32) / _OPACITY_SCALE
            carved = np.flatnonzero(ops.ravel() == 0)
            face = (carved % faces).astype(np.int32)
            ends = np.searchsorted(carved, faces * np.arange(len(group) + 1)).tolist()
            at_rest = ((None, None), (4 * faces, 0))  # (the rest class's: all opaque, no holes)
        if topology:
            quads = rest.quads(fh, fw)
            rest_topology = ((None, None), (4 * faces, 16 * faces))  # (the rest class's topology)
        for n, key in enumerate(group):
            if flat:
                if whole[n]:
                    got = at_rest
                else:
                    holes = face[ends[n]:ends[n + 1]]
                    got = ((lut[n], holes), (4 * faces, 4 * len(holes)))
            if topology:
                # a carved face (opacity 0) is left out; every face kept is opaque
                if whole[n]:
                    top = rest_topology
                else:
                    kept = quads[ops[n] > 0]
                    top = ((np.full(len(kept), 4, np.int32), kept.ravel()), (4 * len(kept), 16 * len(kept)))
                got = top if not flat else (got[0] + top[0], got[1] + top[1])
            out[key] = got
    return out


def normals_values(state: GroundState, rest: RestTiles, keys: list[Key]) -> dict[Key, tuple]:
    """{tile: ((normals in stage axes, flat float32, or None: the rest normals,), (bytes,))},
    made for all ``keys`` at once."""
    out: dict[Key, tuple] = {}
    own = []
    g = rest.grid
    for key, has in zip(keys, state.normal_overrides(keys).tolist()):
        if has:
            own.append(key)
        else:
            j0, j1, i0, i1 = g.tile_faces(key[1], key[2])
            out[key] = ((None,), (12 * (j1 - j0 + 1) * (i1 - i0 + 1),))
    for group in by_size(state, own).values():
        if rest.identity:  # the store's own rows (views of whole tiles), no copy
            rows = state.normals_rows(group)
        else:
            rows = rest.to_stage(state.normals_tiles(group).reshape(-1, 3)).reshape(len(group), -1)
        # one flat float32 row per tile: FromNumpy of a flat array is the faster path
        nbytes = (4 * len(rows[0]),)
        for key, row in zip(group, rows):
            out[key] = ((row,), nbytes)
    return out
