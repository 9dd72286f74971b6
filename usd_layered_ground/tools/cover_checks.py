"""Validating the rest cover of a sparse bake (contract v7).

:func:`cover_problems` checks that the cover holds exactly the untouched
faces (each block's topology is :func:`..core.cover.block_mesh`'s for the
bake's reached tiles, its vertices at their grid places, no block missing and
none more), and that no vertex on a cover seam ever moves: at every sample of
every layer, a reached tile's vertices on a side it shares with a covered
tile have the cover's heights and normals there, bit for bit.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np
from pxr import Sdf

from ..core import cover
from ..usd import contract as C
from ..usd import tokens

#: x and y of a cover vertex and of a tile's vertex at the same grid place agree to this
#: fraction of a face: both are float32 offsets from a float64 frame.
PLACE_TOLERANCE = 1e-3


def cover_problems(bake: C.Bake) -> Iterator[str]:
    """One line per fault of a v7 bake's rest cover (nothing for other versions)."""
    if bake.cover is None:
        return
    g, reached, layer = bake.grid, bake.cover.reached, bake.layer
    up = 2 if bake.up == "Z" else 1
    made = {C.cover_name(br, bc) for br, bc, *_ in cover.blocks(g, reached)}
    rest = layer.GetPrimAtPath(C.REST_PATH)
    for child in rest.nameChildren if rest is not None else []:
        if C.parse_cover_name(child.name) and child.name not in made:
            yield f"<{child.path}>: a cover block over no untouched tile (its tiles all have rest tiles)"
    for br, bc, r0, r1, c0, c1 in cover.blocks(g, reached):
        path = C.cover_path(br, bc)
        want = cover.block_mesh(g, reached, r0, r1, c0, c1, bake.cover.form)
        got = {name: _default(layer, f"{path}.{name}") for name in (tokens.COUNTS, tokens.INDICES, tokens.POINTS)}
        if got[tokens.POINTS] is None:
            yield f"<{path}>: missing, or without points: the tiles of rows {r0}-{r1 - 1}, columns " \
                  f"{c0}-{c1 - 1} without rest tiles are left uncovered"
            continue
        if not (np.array_equal(got[tokens.COUNTS], want.counts) and np.array_equal(got[tokens.INDICES], want.indices)):
            yield f"<{path}>: its faces are not the untouched tiles' cover (core.cover.block_mesh, " \
                  f"form {bake.cover.form}): {len(want.tiles)} tiles, {len(want.counts)} faces expected"
            continue
        pts = got[tokens.POINTS].reshape(-1, 3) + bake.cover.offset(r0, c0)
        ground = np.stack([g.x0 + g.du * want.vi2 * 0.5, g.y0 + g.dv * want.vj2 * 0.5], -1)
        placed = _ground_xy(bake, pts)
        off = np.abs(placed - ground).max(axis=1) / g.cell if len(pts) else np.zeros(0)
        if len(off) and off.max() > PLACE_TOLERANCE:
            v = int(np.argmax(off))
            yield f"<{path}.points>: vertex {v} lies {off[v]:.3g} faces from its grid place " \
                  f"({ground[v][0]:g}, {ground[v][1]:g})"
    yield from _seams(bake, up)


def _ground_xy(bake: C.Bake, pts: np.ndarray) -> np.ndarray:
    """Ground x and y of stage-axis points: (X, Y) on a Z-up stage, (X, -Z) on a Y-up one."""
    return pts[:, :2] if bake.up == "Z" else np.stack([pts[:, 0], -pts[:, 2]], -1)


def _default(layer: Sdf.Layer, path: str):
    a = layer.GetAttributeAtPath(path)
    return None if a is None or a.default is None else np.asarray(a.default)


def _seams(bake: C.Bake, up: int) -> Iterator[str]:
    """A reached tile's vertices on a side shared with a covered tile keep the cover's heights
    and normals at every sample of every layer."""
    g, layer, cov = bake.grid, bake.layer, bake.cover
    sides = cover.fine_sides(~cov.reached)  # per tile, the sides it shares with a covered tile
    for k in range(bake.layers):
        for r, c, spec in bake.tile_specs(k):
            if not (0 <= r < g.tiles_v and 0 <= c < g.tiles_u) or cov.covers(r, c) or not sides[r, c]:
                continue
            j0, j1, i0, i1 = g.tile_faces(r, c)
            fh, fw = j1 - j0, i1 - i0
            on = np.zeros((fh + 1, fw + 1), dtype=bool)
            s = int(sides[r, c])
            on[0, :] |= bool(s & cover.BOTTOM)
            on[:, -1] |= bool(s & cover.RIGHT)
            on[-1, :] |= bool(s & cover.TOP)
            on[:, 0] |= bool(s & cover.LEFT)
            seam = np.flatnonzero(on.ravel())
            for name in ((tokens.POINTS,) if k == 0 else ()) + (tokens.NORMALS,):
                apath = Sdf.Path(C.tile_path(k, r, c)).AppendProperty(name)
                times = layer.ListTimeSamplesForPath(apath)
                if not times:
                    continue
                want = _cover_values(bake, r, c, name, on, up)
                for t in times:
                    v = np.asarray(layer.QueryTimeSample(apath, t), dtype=np.float64)
                    if v.size != on.size * 3:
                        continue  # a refined tile: its seams are checked with the refined ones
                    v = v.reshape(-1, 3)[seam]
                    v = v[:, up] if name == tokens.POINTS else v
                    bad = np.flatnonzero(np.any((v != want).reshape(len(seam), -1), axis=1))
                    if len(bad):
                        what = "height" if name == tokens.POINTS else "normal"
                        yield f"<{C.tile_path(k, r, c)}.{name}> at t={t:g}: vertex {int(seam[bad[0]])} on a " \
                              f"cover seam moved: its {what} is not the cover's"
                        break


def _cover_values(bake: C.Bake, r: int, c: int, name: str, on: np.ndarray, up: int) -> np.ndarray:
    """The cover's heights (points) or normals at tile (r, c)'s seam vertices ``on``, from the
    covered neighbours' blocks."""
    g, cov = bake.grid, bake.cover
    j0, j1, i0, i1 = g.tile_faces(r, c)
    jj, ii = np.meshgrid(np.arange(j0, j1 + 1), np.arange(i0, i1 + 1), indexing="ij")
    jj, ii = jj[on], ii[on]
    out = np.full((len(jj), 3), np.nan)
    for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1)):
        nr, nc = r + dr, c + dc
        if not (0 <= nr < g.tiles_v and 0 <= nc < g.tiles_u) or not cov.covers(nr, nc):
            continue
        blk = cov.block(nr, nc)
        at = blk["mesh"].vertex_of(jj * 2, ii * 2)
        data = blk[name]
        hit = at >= 0
        if data is not None:
            out[hit] = data.reshape(-1, 3)[at[hit]]
    return out[:, up] if name == tokens.POINTS else out
