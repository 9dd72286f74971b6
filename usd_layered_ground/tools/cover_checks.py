"""Validating the rest cover of a sparse bake (contract v7).

:func:`cover_problems` checks that the layout is the one its stamp says (a v7
bake has its cover record and blocks, any other every rest tile), that the
cover holds exactly the untouched faces (each block's topology is
:func:`..core.cover.block_mesh`'s for the bake's reached tiles, its vertices at
their grid places, no block missing and none more), that it is the rest
surface at rest (static, nothing over it in a layer, opaque, no holes, no
subdivision, one height and one normal on a flat ground, unit normals, its
extent, its UVs the ground-wide ones), and that no vertex on a cover seam
ever moves: at rest and at every sample of every layer, a reached tile's
vertices on a side it shares with a covered tile have the cover's heights and
normals there, bit for bit, their frames' translates applied.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np
from pxr import Sdf

from ..core import cover
from ..core.grid import column_bounds
from ..errors import InputError
from ..output.cover import cover_st
from ..usd import contract as C
from ..usd import tokens

#: x and y of a cover vertex and of a tile's vertex at the same grid place agree to this
#: fraction of a face: both are float32 offsets from a float64 frame.
PLACE_TOLERANCE = 1e-3
#: a unit normal's length, float32, within this of 1
UNIT_TOLERANCE = 1e-5


def cover_problems(bake: C.Bake) -> Iterator[str]:
    """One line per fault of a bake's layout against its stamp, and of a v7 bake's rest cover."""
    v = bake.version
    if bake.cover is None:
        if C.needs_cover(v):
            yield f"<{C.GROUND_PATH}> is stamped contract v{v} but has no {C.metadata_key(C.COVER)} customData: " \
                  f"its rest cover is unknown"
        elif bake.has_rest:
            have = {(r, c) for r, c, _ in bake.rest_specs()}
            gone = [rc for rc in bake.tiles() if rc not in have]
            if gone:
                yield f"<{C.rest_tile_path(*gone[0])}>: missing, with {len(gone) - 1} more rest tiles: a bake " \
                      f"without a rest cover holds every tile's"
        return
    if not C.may_cover(v):
        yield f"<{C.GROUND_PATH}> holds a rest cover ({C.metadata_key(C.COVER)}) but is stamped contract v{v}"
    g, reached, layer = bake.grid, bake.cover.reached, bake.layer
    up = 2 if bake.up == "Z" else 1
    made = {C.cover_name(br, bc) for br, bc, *_ in cover.blocks(g, reached)}
    rest = layer.GetPrimAtPath(C.REST_PATH)
    for child in rest.nameChildren if rest is not None else []:
        if C.parse_cover_name(child.name) and child.name not in made:
            yield f"<{child.path}>: a cover block over no untouched tile (its tiles all have rest tiles)"
    for k in range(bake.layers):
        spec = layer.GetPrimAtPath(C.layer_path(k))
        for child in spec.nameChildren if spec is not None else []:
            if C.parse_cover_name(child.name) and (child.properties or child.nameChildren):
                yield f"<{child.path}>: the rest cover is the same in every layer, inherited: nothing may be " \
                      f"authored over it"
    uvs = bake.param("uvs")
    broken = False
    for br, bc, r0, r1, c0, c1 in cover.blocks(g, reached):
        for line in _block(bake, C.cover_path(br, bc), cover.block_mesh(g, reached, r0, r1, c0, c1, bake.cover.form),
                           up, uvs is None or bool(uvs)):
            broken |= line.endswith(_UNREADABLE)
            yield line
    if not broken:  # (the seams of a block missing or of other faces say nothing more)
        yield from _seams(bake, up)


#: the ends of the lines of a block whose vertices cannot be matched with the grid's
_UNREADABLE = ("are left uncovered", "faces expected", "its faces use")


def _default(layer: Sdf.Layer, path: str):
    a = layer.GetAttributeAtPath(path)
    return None if a is None or a.default is None else np.asarray(a.default)


def _block(bake: C.Bake, path: str, want: cover.CoverMesh, up: int, uvs: bool) -> Iterator[str]:
    g, layer = bake.grid, bake.layer
    r0, r1, c0, c1 = want.block
    spec = layer.GetPrimAtPath(path)
    got = {name: _default(layer, f"{path}.{name}") for name in (tokens.COUNTS, tokens.INDICES, tokens.POINTS)}
    if spec is None or got[tokens.POINTS] is None:
        yield f"<{path}>: missing, or without points: the tiles of rows {r0}-{r1 - 1}, columns " \
              f"{c0}-{c1 - 1} without rest tiles are left uncovered"
        return
    if not (np.array_equal(got[tokens.COUNTS], want.counts) and np.array_equal(got[tokens.INDICES], want.indices)):
        yield f"<{path}>: its faces are not the untouched tiles' cover (core.cover.block_mesh, form " \
              f"{bake.cover.form}): {len(want.tiles)} tiles, {len(want.counts)} faces expected"
        return
    sampled = [a.name for a in spec.attributes if layer.GetNumTimeSamplesForPath(a.path)]
    if sampled:
        yield f"<{path}.{sampled[0]}>: time-sampled; the rest cover is static"
    n = len(want.vj2)
    pts = got[tokens.POINTS].reshape(-1, 3).astype(np.float64)
    if len(pts) != n:
        yield f"<{path}.points>: {len(pts)} points, but its faces use {n}"
        return
    placed = pts + bake.cover.offset(r0, c0)
    ground = np.stack([g.x0 + g.du * want.vi2 * 0.5, g.y0 + g.dv * want.vj2 * 0.5], -1)
    xy = placed[:, :2] if bake.up == "Z" else np.stack([placed[:, 0], -placed[:, 2]], -1)
    off = np.abs(xy - ground).max(axis=1) / g.cell if n else np.zeros(0)
    if n and off.max() > PLACE_TOLERANCE:
        i = int(np.argmax(off))
        yield f"<{path}.points>: vertex {i} lies {off[i]:.3g} faces from its grid place " \
              f"({ground[i][0]:g}, {ground[i][1]:g})"
    if bake.cover.form == "coarse" and n and np.ptp(placed[:, up]) != 0:
        yield f"<{path}.points>: heights from {placed[:, up].min():g} to {placed[:, up].max():g}; a coarse cover " \
              f"lies on a flat rest surface, at one height"
    ext = _default(layer, f"{path}.{tokens.EXTENT}")
    if ext is None or not np.array_equal(np.asarray(ext, np.float32).reshape(-1, 3),
                                         np.stack(column_bounds(got[tokens.POINTS].reshape(-1, 3)))):
        yield f"<{path}.extent>: not the bound of its points"
    nrm = _default(layer, f"{path}.{tokens.NORMALS}")
    if nrm is None or len(nrm) != n:
        yield f"<{path}.{tokens.NORMALS}>: {0 if nrm is None else len(nrm)} normals for {n} points"
    else:
        nrm = np.asarray(nrm, np.float64).reshape(-1, 3)
        bad = np.flatnonzero(np.abs(np.sqrt((nrm * nrm).sum(axis=1)) - 1) > UNIT_TOLERANCE)
        if len(bad):
            yield f"<{path}.{tokens.NORMALS}>: normal {int(bad[0])} is not of unit length"
        elif bake.cover.form == "coarse" and np.any(nrm != nrm[0]):
            yield f"<{path}.{tokens.NORMALS}>: not one normal; a coarse cover lies on a flat rest surface"
    st = spec.attributes.get(tokens.ST)
    if uvs != (st is not None):
        yield f"<{path}.{tokens.ST}>: {'missing' if uvs else 'authored'}, but the bake's uvs is {str(uvs).lower()}"
    elif st is not None and (str(st.GetInfo("interpolation")) != "vertex" or st.default is None
                             or not np.array_equal(np.asarray(st.default, np.float32).reshape(-1, 2), cover_st(g, want))):
        yield f"<{path}.{tokens.ST}>: not the ground-wide UVs at its vertices (vertex interpolation)"
    op = _default(layer, f"{path}.{tokens.OPACITY}")
    if op is None or op.tolist() != [1.0]:
        yield f"<{path}.{tokens.OPACITY}>: not the constant [1]: the rest cover is opaque"
    holes = _default(layer, f"{path}.{tokens.HOLES}")
    if holes is not None and len(holes):
        yield f"<{path}.{tokens.HOLES}>: holes in the rest cover, which no collider reaches"
    sub = spec.attributes.get("subdivisionScheme")
    if sub is None or sub.default != "none":
        yield f"<{path}.subdivisionScheme>: not none: a subdivided cover leaves the tiles' seams"


def _seams(bake: C.Bake, up: int) -> Iterator[str]:
    """A reached tile's vertices on a side shared with a covered tile keep the cover's heights
    and normals at rest and at every sample of every layer."""
    g, layer, cov = bake.grid, bake.layer, bake.cover
    sides = cover.fine_sides(~cov.reached)  # per tile, the sides it shares with a covered tile
    specs = {k: {(r, c) for r, c, _ in bake.tile_specs(k)} for k in range(bake.layers)}
    for r, c in bake.reached_tiles():
        if not sides[r, c]:
            continue
        j0, j1, i0, i1 = g.tile_faces(r, c)
        on = np.zeros((j1 - j0 + 1, i1 - i0 + 1), dtype=bool)
        s = int(sides[r, c])
        on[0, :] |= bool(s & cover.BOTTOM)
        on[:, -1] |= bool(s & cover.RIGHT)
        on[-1, :] |= bool(s & cover.TOP)
        on[:, 0] |= bool(s & cover.LEFT)
        seam = np.flatnonzero(on.ravel())
        tile_up = float(bake.tile_offset(r, c)[up])
        for name in (tokens.POINTS, tokens.NORMALS):
            want = _cover_values(bake, r, c, name, on, up)
            rest = Sdf.Path(C.rest_tile_path(r, c)).AppendProperty(name)
            checks = [(C.rest_tile_path(r, c), rest, None)]
            for k in range(bake.layers) if name == tokens.NORMALS else (0,):
                if (r, c) in specs[k]:
                    path = Sdf.Path(C.tile_path(k, r, c)).AppendProperty(name)
                    checks += [(C.tile_path(k, r, c), path, t) for t in layer.ListTimeSamplesForPath(path)]
            for where, path, t in checks:
                value = layer.QueryTimeSample(path, t) if t is not None else _default(layer, str(path))
                if value is None:
                    continue
                v = np.asarray(value, dtype=np.float64)
                if v.size != on.size * 3:
                    continue  # a refined tile: its seams are checked with the refined ones
                v = v.reshape(-1, 3)[seam]
                v = v[:, up] + tile_up if name == tokens.POINTS else v
                bad = np.flatnonzero(np.any((v != want).reshape(len(seam), -1), axis=1))
                if len(bad):
                    what = "height" if name == tokens.POINTS else "normal"
                    at = "at rest" if t is None else f"at t={t:g}"
                    yield f"<{where}.{name}> {at}: vertex {int(seam[bad[0]])} on a cover seam moved: its " \
                          f"{what} is not the cover's"
                    break


def _cover_values(bake: C.Bake, r: int, c: int, name: str, on: np.ndarray, up: int) -> np.ndarray:
    """The cover's heights (points, its block's translate applied) or normals at tile (r, c)'s
    seam vertices ``on``, from the covered neighbours' blocks."""
    g, cov = bake.grid, bake.cover
    j0, j1, i0, i1 = g.tile_faces(r, c)
    jj, ii = np.meshgrid(np.arange(j0, j1 + 1), np.arange(i0, i1 + 1), indexing="ij")
    jj, ii = jj[on], ii[on]
    out = np.full((len(jj), 3), np.nan)
    for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1)):
        nr, nc = r + dr, c + dc
        if not (0 <= nr < g.tiles_v and 0 <= nc < g.tiles_u) or not cov.covers(nr, nc):
            continue
        try:
            blk = cov.block(nr, nc)
        except InputError:
            continue  # a block missing or damaged: said by its own check
        at = blk["mesh"].vertex_of(jj * 2, ii * 2)
        data = blk[name]
        hit = at >= 0
        if data is not None:
            out[hit] = data.reshape(-1, 3)[at[hit]]
            if name == tokens.POINTS:
                out[hit] += cov.offset(nr, nc)
    return out[:, up] if name == tokens.POINTS else out
