"""Refined top-layer tiles in the output (contract v6, parameter ``refine`` > 1).

A top-layer tile that refines at frame F (:mod:`..core.refine`) gets, from F on,
the mesh of :func:`..core.refined_mesh.refined_topology`: samples of
``faceVertexCounts``, ``faceVertexIndices`` and ``primvars:st`` at F and at each
later frame a neighbour refines (its fine sides change), the first with the
rest class's value as a key at F - 1 when F is not the first frame; and
``points``, ``extent``, ``primvars:normals``, ``primvars:displayOpacity`` and
``holeIndices`` of the current length at those frames and at every other frame
the tile changes. ``Get(t)`` at every integer frame is that frame's mesh;
readers tell the mesh from its ``faceVertexIndices``. A coarse side keeps the
carving grid's vertices with the carving grid's points and normals, exactly as
an unrefined neighbour writes them; a fine side holds the same fine vertices
as the refined neighbour's. Each face takes the opacity of the carving-grid
face it lies in.

A bake with ``refine`` 1 authors neither refinement parameter and is stamped
v5: it is laid out exactly as a v5 bake (:func:`written`).
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf

from ..core import fixed
from ..core.accumulate import on as accumulates
from ..core.grid import column_bounds
from ..core.refined_mesh import identify, is_refined_count, lattice_heights
from ..core.state import NORMALS, OPACITY, POINTS, REFINED, GroundState
from ..usd import contract as C

#: The parameters a bake authors only with refinement on.
REFINE_PARAMS = ("refine", "refine_stretch")


#: The parameters a bake authors only with a softness image (shot.softness: contract v8).
SOFTNESS_PARAMS = ("softness_field", "softness_channel")


def written(values: dict) -> tuple[dict, int]:
    """The parameter values a bake with ``values`` authors, and the contract version it is stamped with
    (before the layout's: v7 with a cover, v8 art-directed, v9 outlined). ``accumulation_rate`` is authored only
    when it accumulates, the softness image's parameters only for an image (an art-directed bake's, v8),
    ``outline`` only when it is 'contour' (v9)."""
    if not accumulates(values.get("accumulation_rate", 0.0)):
        values = {k: v for k, v in values.items() if k != "accumulation_rate"}
    if not values.get("softness_field"):
        values = {k: v for k, v in values.items() if k not in SOFTNESS_PARAMS}
    if values.get("outline", "cells") == "cells":  # (a contour bake's alone: v9)
        values = {k: v for k, v in values.items() if k != "outline"}
    if values.get("refine", 1) > 1:
        return values, C.REFINED_VERSION
    return {k: v for k, v in values.items() if k not in REFINE_PARAMS}, C.UNREFINED_VERSION


def refined_values(state: GroundState, rest, r: int, c: int, what: set, lut: np.ndarray) -> dict:
    """The values (numpy) of the ground's refined top-layer tile (r, c) that the state kinds
    ``what`` write, by the writer's attribute keys (:meth:`.writer.Writer.kind_attrs`).

    rest : the writer's :class:`.rest_tiles.RestTiles` (the tile frames, the ground's grid)
    lut : (256,) float32 — displayOpacity of each stored opacity
    Points are tile-local and, like normals, in stage axes; st are the ground-wide UVs.
    """
    g, fine = rest.grid, state.fine
    f = fine.f
    j0, j1, i0, i1 = g.tile_faces(r, c)
    fh, fw = j1 - j0, i1 - i0
    r0, c0 = state.grid.tile_origin
    topo = fine.topology(r - r0, c - c0)
    keep = topo.index >= 0
    a, b = np.arange(f * fw + 1) / f, np.arange(f * fh + 1) / f  # lattice steps in cells: m * f / f == m
    out = {}
    if REFINED in what:
        xs, ys = g.x0 + g.du * (i0 + a), g.y0 + g.dv * (j0 + b)  # as RestTiles.st: (x - x0) / width
        st = np.empty((topo.points, 2), dtype=np.float32)
        st[:, 0] = np.broadcast_to(((xs - g.x0) / (g.du * g.nu)).astype(np.float32), keep.shape)[keep]
        st[:, 1] = np.broadcast_to(((ys - g.y0) / (g.dv * g.nv)).astype(np.float32)[:, None], keep.shape)[keep]
        out.update(counts=np.ascontiguousarray(topo.counts, np.int32),
                   indices=np.ascontiguousarray(topo.indices, np.int32), st=st)
    if OPACITY in what:
        op = state.opacity_tile(0, r, c).ravel()[topo.parents]
        out.update(opacity=lut[op], holes=np.flatnonzero(op == 0).astype(np.int32))
    if POINTS in what or NORMALS in what:
        heights, normals = fine.written(state, r - r0, c - c0)
        p = np.empty((len(heights), 3))
        p[:, 0] = np.broadcast_to(g.du * a, keep.shape)[keep]
        p[:, 1] = np.broadcast_to((g.dv * b)[:, None], keep.shape)[keep]
        p[:, 2] = heights
        pts = p.astype(np.float32) if rest._identity else fixed.transform(p, rest._R).astype(np.float32)
        out.update(points=pts, extent=np.stack(column_bounds(pts)), normals=rest.to_stage(normals))
    return out


# --- reading and checking -------------------------------------------------------------
def rest_size(prim) -> tuple[int, int] | None:
    """(fh, fw) — the faces of a tile prim's rest tile (its rest class's grid quads)."""
    rest = prim.GetStage().GetPrimAtPath(Sdf.Path(C.REST_PATH).AppendChild(prim.GetName()))
    idx = rest.GetAttribute("faceVertexIndices").Get() if rest else None
    if idx is None or len(idx) < 4:
        return None
    q = np.asarray(idx).reshape(-1, 4)
    fw = int(q[0, 3] - q[0, 0]) - 1
    return len(q) // fw, fw


def topology_problem(prim, idx: np.ndarray, counts: np.ndarray, points: int) -> str | None:
    """Why a tile mesh with n-gons or another point count than its rest tile is no
    refined top-layer tile of the contract (:func:`..core.refined_mesh.refined_topology`), or None."""
    size = rest_size(prim)
    if size is None:
        return "the tile's rest tile in </LayeredGround/Rest> has no grid quads to refine"
    fh, fw = size
    topo = identify(fh, fw, idx)
    if topo is None or not prim.GetPath().pathString.startswith(C.layer_path(0) + "/"):
        return (f"faces of {points} points that are no refined top-layer tile of {fh} x {fw} faces "
                f"(core.refined_mesh.refined_topology; lower layers never refine)")
    if not np.array_equal(counts, topo.counts) or points != topo.points:
        return (f"{points} points and {len(counts)} faces, not the {topo.points} and {len(topo.counts)} of "
                f"its faceVertexIndices' refined tile (refine {topo.f}, fine sides {topo.sides})")
    return None


def seams_agree(bake: C.Bake):
    """Problems where a refined top-layer tile's border and a neighbour's disagree: at every
    sample time of its points, the vertices on each shared edge must be the same ones (no
    T-junction: a fine side against a fine side, the carving grid's against the carving
    grid's), with the same heights and normals, bit for bit."""
    from ..usd import tokens

    g, up = bake.grid, 2 if bake.up == "Z" else 1
    for r, c, spec in bake.tile_specs(0):
        path = Sdf.Path(C.tile_path(0, r, c)).AppendProperty(tokens.COUNTS)
        if not bake.layer.ListTimeSamplesForPath(path):
            continue
        for t in bake.layer.ListTimeSamplesForPath(Sdf.Path(C.tile_path(0, r, c)).AppendProperty(tokens.POINTS)):
            mine = _edges(bake, r, c, t, up)
            for (dr, dc), side, other in (((0, 1), "right", "left"), ((0, -1), "left", "right"),
                                          ((1, 0), "top", "bottom"), ((-1, 0), "bottom", "top")):
                if 0 <= r + dr < g.tiles_v and 0 <= c + dc < g.tiles_u:
                    theirs = _edges(bake, r + dr, c + dc, t, up)
                    a, b = mine[side], theirs[other]
                    why = "its vertices are not the neighbour's (a T-junction)" if a.keys() != b.keys() else \
                        next((f"its {w}s differ from the neighbour's" for w, i in (("height", 0), ("normal", 1))
                              if not all(np.array_equal(a[k][i], b[k][i]) for k in a)), None)
                    if why:
                        yield f"<{C.tile_path(0, r, c)}> at t={t:g}: on its {side} seam with " \
                              f"<{C.tile_path(0, r + dr, c + dc)}>, {why}"


def _edges(bake: C.Bake, r: int, c: int, t: float, up: int) -> dict:
    """{side: {position: (height, normal)}} of a top-layer tile's border vertices at t, the
    positions along each side in quarter cells (the finest refinement's steps)."""
    from ..core.refined_mesh import FACTORS
    from ..usd import tokens

    j0, j1, i0, i1 = bake.grid.tile_faces(r, c)
    fh, fw = j1 - j0, i1 - i0
    pts = np.asarray(bake.tile_value(0, r, c, tokens.POINTS, t)).reshape(-1, 3)
    nrm = np.asarray(bake.tile_value(0, r, c, tokens.NORMALS, t)).reshape(-1, 3)
    topo = identify(fh, fw, bake.value_at(bake.tile_attr(0, r, c, tokens.INDICES), t))
    index = np.arange((fh + 1) * (fw + 1)).reshape(fh + 1, fw + 1) if topo is None else topo.index
    step = FACTORS[-1] // (1 if topo is None else topo.f)
    out = {}
    for side, line in (("bottom", index[0]), ("top", index[-1]), ("left", index[:, 0]), ("right", index[:, -1])):
        out[side] = {step * k: (pts[v, up], nrm[v]) for k, v in enumerate(line.tolist()) if v >= 0}
    return out


def top_profile(bake: C.Bake, ground_axis: int, coord: float, t: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The top layer's ground heights along a slice at fixed ground x (``ground_axis`` 0) or y
    (1) = ``coord``, at t, at every vertex the refined tiles it crosses hold: (positions along
    the slice, increasing; heights), both (M,) float64. None when the slice crosses no refined tile."""
    from ..usd import tokens

    g, up = bake.grid, 2 if bake.up == "Z" else 1
    fixed0, dfix = (g.x0, g.du) if ground_axis == 0 else (g.y0, g.dv)
    index = min(max(int(np.floor((coord - fixed0) / dfix)), 0), (g.nu if ground_axis == 0 else g.nv) - 1)
    pos, hts, refined = [], [], False
    for s in range(g.tiles_v if ground_axis == 0 else g.tiles_u):
        r, c = (s, index // g.tile) if ground_axis == 0 else (index // g.tile, s)
        j0, j1, i0, i1 = g.tile_faces(r, c)
        v = bake.tile_value(0, r, c, tokens.POINTS, t)
        v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
        topo = identify(j1 - j0, i1 - i0, bake.value_at(bake.tile_attr(0, r, c, tokens.INDICES), t))
        f = 1 if topo is None or len(v) != topo.points else topo.f
        refined |= f > 1
        h = lattice_heights(v[:, up], topo) if f > 1 else v[:, up].reshape(j1 - j0 + 1, i1 - i0 + 1)
        if ground_axis == 0:
            h = h.T  # rows along the slice's fixed axis
        a0, b0 = (i0, j0) if ground_axis == 0 else (j0, i0)
        along0, dalong = (g.y0, g.dv) if ground_axis == 0 else (g.x0, g.du)
        q = np.clip((coord - (fixed0 + a0 * dfix)) / (dfix / f), 0, h.shape[0] - 1)
        a = min(int(q), h.shape[0] - 2)
        line = h[a] + (q - a) * (h[a + 1] - h[a])
        p = along0 + dalong * (b0 + np.arange(len(line)) / f)
        pos.append(p if not pos else p[1:])
        hts.append(line if not hts else line[1:])
    return (np.concatenate(pos), np.concatenate(hts)) if refined else None


# --- checkpoints ----------------------------------------------------------------------
def fine_record(state: GroundState) -> tuple[list, dict[str, np.ndarray]]:
    """What a checkpoint keeps of the fine top layer (:class:`..core.refine.FineTop`), which no
    sample gives back: the refined tiles' (row, col), for the record's JSON, and as resume
    attributes the fine displacement of each tile changed since the last checkpoint (float64)
    and the carving grid's normals of each refined tile (float32; its samples hold the fine
    surface's). Tiles by the ground's indices."""
    fine, (r0, c0) = state.fine, state.grid.tile_origin
    arrays = {C.resume_attr_name("fine", r + r0, c + c0): fine.tiles[(r, c)] for r, c in fine.unsaved}
    arrays.update({C.resume_attr_name("coarseNormals", r + r0, c + c0): state.normals_tile(0, r + r0, c + c0)
                   for r, c in fine.refined})
    fine.unsaved.clear()
    return sorted([r + r0, c + c0] for r, c in fine.refined), arrays


def restore_fine(state: GroundState, writer, record: dict, f: int) -> list[tuple[int, int]]:
    """Put the fine top layer of a partial file's resume record back into ``state`` (refine
    ``f``); return the refined tiles whose last points sample is not what the restored state
    writes (a damaged file)."""
    from ..core.refine import FineTop
    from ..usd import tokens

    state.fine = fine = FineTop(state.grid, f)
    (r0, c0), g = state.grid.tile_origin, state.grid
    spec = writer.layer.GetPrimAtPath(C.RESUME_PATH)
    for attr in spec.attributes if spec else ():
        parsed = C.parse_resume_attr_name(attr.name)
        if parsed is None or parsed[0] not in ("fine", "coarseNormals"):
            continue
        kind, r, c = parsed
        j0, j1, i0, i1 = g.tile_faces(r - r0, c - c0)
        value = np.asarray(attr.default)
        if kind == "fine":
            fine.tiles[(r - r0, c - c0)] = value.astype(np.float64).reshape(f * (j1 - j0) + 1, f * (i1 - i0) + 1)
        else:
            state.load_normals(0, r, c, value.astype(np.float32).reshape(j1 - j0 + 1, i1 - i0 + 1, 3))
    fine.refined = {(int(r) - r0, int(c) - c0) for r, c in record.get("refined", [])}
    bad = []
    for r, c in sorted(fine.refined):
        path = Sdf.Path(C.tile_path(0, r + r0, c + c0)).AppendProperty(tokens.POINTS)
        times = writer.layer.ListTimeSamplesForPath(path)
        got = np.asarray(writer.layer.QueryTimeSample(path, times[-1])) if times else None
        want = np.asarray(refined_values(state, writer.rest, r + r0, c + c0, {POINTS}, np.zeros(256))["points"])
        if got is None or not np.array_equal(got, want):
            bad.append((r + r0, c + c0))
    return bad
