"""Refinement of the stretched top layer (parameters ``refine``, ``refineStretch``).

The thesis's top layer is the carving grid, so a high rim stands on few
vertices and reads blocky (VI.1 names the stretched top layer as the
method's limit). With ``refine`` = f > 1 the top layer also carries a *fine*
displacement, f times finer along each side, in every tile a collider's rules
reach (:class:`FineTop`). Each frame the rules are evaluated again at the fine
vertices themselves (:func:`refine_step`): the contact set is the carving
grid's carved top faces, the rings and the filter keep their widths in stage
units (a ring is f fine vertices wide, a filter of half-width s takes s * f),
and the motion gate is evaluated at the fine positions; the proposals combine
by their maximum over the frame's starting fine heights, as the carving grid's
do (:mod:`.rules`). Nothing is interpolated but the rest surface between its
vertices and, once, the heights of a tile first reached (they are the rest
surface's there, as no rule reached it before).

A top-layer tile *refines* for the rest of the shot at the first frame one of
its carving-grid face edges is longer than ``refine_stretch`` times its length
at rest; only then is it written fine (:mod:`.refined_mesh`). A side it shares
with a refined neighbour is fine: both tiles hold every fine vertex of the seam,
at heights and normals each computes alike, bit for bit (:meth:`FineTop._wide`).
Every other side keeps the carving grid's vertices only, at the carving grid's
heights and normals, as the unrefined neighbour writes them. So seams are the
same vertices on both sides: no crack, no T-junction. The carving grid's state (every layer's opacity and
normals, the top layer's coarse heights) goes on as without refinement, so
every other rule, the report and the lower layers are unchanged.
"""

from __future__ import annotations

import numpy as np

from .collision import footprint, hit_mask
from .displacement import bulge_height, depth_cap, ring_chain
from .grid import Grid, rest_normals, vertices_of_faces
from .motion import UPWARD, ColliderFrame
from .refined_mesh import BOTTOM, FACTORS, LEFT, RIGHT, TOP, Topology, refined_topology
from .rings import adaptive_filter, box_means, euclidean_distance, ring_lift
from .rule_params import RuleParams
from .state import NORMALS, OPACITY, POINTS, REFINED, GroundState


def upsample(values: np.ndarray, f: int) -> np.ndarray:
    """(f (nj - 1) + 1, f (ni - 1) + 1) float64 — bilinear interpolation of a vertex
    window (nj, ni); at the window's own vertices exactly its values (a + u (b - a), u = 0)."""
    v = np.asarray(values, dtype=np.float64)
    if f == 1:
        return v.copy()
    nj, ni = v.shape
    u = np.arange(f) / f
    row = (v[:, :-1, None] + u * (v[:, 1:, None] - v[:, :-1, None])).reshape(nj, -1)
    row = np.concatenate([row, v[:, -1:]], axis=1)
    col = (row[:-1, None, :] + u[:, None] * (row[1:, None, :] - row[:-1, None, :])).reshape(-1, row.shape[1])
    return np.concatenate([col, row[-1:]], axis=0)


def _up_faces(mask: np.ndarray, f: int) -> np.ndarray:
    """(f nj, f ni) bool — each face of an (nj, ni) face mask as its f x f fine faces."""
    return np.repeat(np.repeat(mask, f, axis=0), f, axis=1)


def _rings(contact: np.ndarray, f: int, count: int) -> np.ndarray:
    """Grid rings (:func:`.rings.grid_rings`) counted in carving-grid faces on the fine
    lattice: a fine vertex ceil(d / f) carving-grid steps from the contact set (d its
    chessboard distance in fine steps) is in that ring; a vertex of the carving grid gets
    exactly the carving grid's ring."""
    from scipy import ndimage  # (on first use: importing SciPy is 0.3 s of a start-up)
    if not contact.any():
        return np.full(contact.shape, -1, dtype=np.int16)
    d = ndimage.distance_transform_cdt(~contact, metric="chessboard")
    r = (d + f - 1) // f
    out = r.astype(np.int16)
    out[r > count] = -1
    return out


class FineTop:
    """The fine top layer (factor ``f``) of the tiles a collider's rules reached.

    tiles : {(r, c): (f fh + 1, f fw + 1) float64} — fine displacement above the rest
        surface, stage units, by the state's tile (row, column)
    refined : the tiles written refined (they stretched past ``refine_stretch``)

    A checkpoint keeps both in the resume record (:mod:`..output.refined`).
    """

    def __init__(self, grid: Grid, f: int):
        if f not in FACTORS[1:]:
            raise ValueError(f"refine factor must be one of {FACTORS[1:]}, got {f}")
        self.grid, self.f = grid, f
        self.tiles: dict[tuple[int, int], np.ndarray] = {}
        self.refined: set[tuple[int, int]] = set()
        self.unsaved: set[tuple[int, int]] = set()  #: tiles changed since the last checkpoint took them

    def _vertex_range(self, r: int, c: int) -> tuple[int, int, int, int]:
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        return j0, j1 + 1, i0, i1 + 1

    def _tile(self, state: GroundState, r: int, c: int) -> np.ndarray:
        got = self.tiles.get((r, c))
        if got is None:  # first reached: its heights so far (the rest surface's) on the lattice
            a0, a1, b0, b1 = self._vertex_range(r, c)
            got = self.tiles[(r, c)] = upsample(state.displacement[a0:a1, b0:b1], self.f)
            self.unsaved.add((r, c))
        return got

    def _overlaps(self, vwin):
        j0, j1, i0, i1 = vwin
        f = self.f
        rows, cols = self.grid.tiles_of_vertices(j0, j1, i0, i1)
        for r in rows:
            for c in cols:
                a0, a1, b0, b1 = self._vertex_range(r, c)
                ja, jb, ia, ib = max(a0, j0), min(a1, j1), max(b0, i0), min(b1, i1)
                if ja < jb and ia < ib:
                    yield (r, c), (slice(f * (ja - a0), f * (jb - 1 - a0) + 1), slice(f * (ia - b0), f * (ib - 1 - b0) + 1)), \
                        (slice(f * (ja - j0), f * (jb - 1 - j0) + 1), slice(f * (ia - i0), f * (ib - 1 - i0) + 1))

    def gather(self, state: GroundState, vwin: tuple[int, int, int, int]) -> np.ndarray:
        """(f (nj - 1) + 1, f (ni - 1) + 1) float64 — the fine displacement over a vertex window."""
        j0, j1, i0, i1 = vwin
        out = np.empty((self.f * (j1 - j0 - 1) + 1, self.f * (i1 - i0 - 1) + 1))
        for rc, mine, theirs in self._overlaps(vwin):
            out[theirs] = self._tile(state, *rc)[mine]
        return out

    def scatter(self, state: GroundState, vwin: tuple[int, int, int, int], values: np.ndarray) -> set:
        """Set the fine displacement over a vertex window; return the tiles that changed."""
        changed = set()
        for rc, mine, theirs in self._overlaps(vwin):
            t = self._tile(state, *rc)
            if not np.array_equal(t[mine], values[theirs]):
                t[mine] = values[theirs]
                changed.add(rc)
        self.unsaved |= changed
        return changed

    # --- what a refined tile writes ------------------------------------------------
    def sides(self, r: int, c: int) -> int:
        """The fine sides (:mod:`.refined_mesh` bits) of the state's tile (r, c): those with a
        refined neighbour across them."""
        return sum(bit for bit, (dr, dc) in ((BOTTOM, (-1, 0)), (RIGHT, (0, 1)), (TOP, (1, 0)), (LEFT, (0, -1)))
                   if (r + dr, c + dc) in self.refined)

    def topology(self, r: int, c: int) -> Topology:
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        return refined_topology(j1 - j0, i1 - i0, self.f, self.sides(r, c))

    def _wide(self, state: GroundState, r: int, c: int):
        """(h, crop): the fine surface over the tile's vertices grown by one carving-grid
        vertex — the fine displacement box-filtered over one face (:func:`_box`), carved
        faces' vertices at rest, on the rest surface — and the tile's part of it. Past the
        state's grid (the ground's edge, or a large ground's window, which no rule reaches)
        the displacement is 0. Every value is computed from its own neighbourhood alone, in
        one order, so two tiles compute their seam alike, bit for bit, and a bake over a
        window as the bake of the whole ground."""
        g, f = self.grid, self.f
        a0, a1, b0, b1 = self._vertex_range(r, c)
        e0, e1, d0, d1 = max(a0 - 1, 0), min(a1 + 1, g.nv + 1), max(b0 - 1, 0), min(b1 + 1, g.nu + 1)
        pad = ((f * (e0 - a0 + 1), f * (a1 + 1 - e1)), (f * (d0 - b0 + 1), f * (b1 + 1 - d1)))
        disp = _box(np.pad(self.gather(state, (e0, e1, d0, d1)), pad), f // 2)
        disp[np.pad(vertices_of_faces(_up_faces(state.opacity[0, e0:e1 - 1, d0:d1 - 1] == 0, f)), pad)] = 0.0
        rest = np.pad(upsample(state.rest[e0:e1, d0:d1], f), pad, mode="edge")
        crop = (slice(f, f * (a1 - a0) + 1), slice(f, f * (b1 - b0) + 1))
        return rest + disp, crop

    def _coarse_sides(self, r: int, c: int, out: np.ndarray, coarse: np.ndarray) -> None:
        """Put the carving grid's ``coarse`` values on ``out``'s coarse sides and its corners."""
        f, sides = self.f, self.sides(r, c)
        for bit, line, value in ((BOTTOM, out[0, ::f], coarse[0]), (TOP, out[-1, ::f], coarse[-1]),
                                 (LEFT, out[::f, 0], coarse[:, 0]), (RIGHT, out[::f, -1], coarse[:, -1])):
            if not sides & bit:
                line[...] = value
        for j in (0, -1):
            for i in (0, -1):
                out[j, i] = coarse[j, i]

    def written(self, state: GroundState, r: int, c: int) -> tuple[np.ndarray, np.ndarray]:
        """What a refined tile (state tile r, c) writes, at its points in order: heights (N,)
        float64, ground frame, and unit normals (N, 3) float32. Inside and on its fine sides,
        the fine surface of :meth:`_wide` and its geometry's normals (central differences,
        across the seams too); on its coarse sides and corners, the carving grid's heights
        and normals, so every seam agrees. Only what is written is filtered; the state is
        the rules'."""
        a0, a1, b0, b1 = self._vertex_range(r, c)
        h, crop = self._wide(state, r, c)
        n = rest_normals(h, self.grid.du / self.f, self.grid.dv / self.f)[crop].copy()
        h = h[crop].copy()
        self._coarse_sides(r, c, h, state.rest[a0:a1, b0:b1] + state.displacement[a0:a1, b0:b1])
        self._coarse_sides(r, c, n, state.normals_tile(0, *_ground(state, r, c)))
        keep = self.topology(r, c).index >= 0
        return h[keep], n[keep]


def _box(v: np.ndarray, s: int) -> np.ndarray:
    """(nj, ni) float64 — the mean of the (2 s + 1)^2 box around each vertex, 0 past the
    border, summed offset by offset in one order: a vertex's mean depends on its box alone,
    not on the window around it (a summed-area table's would)."""
    nj, ni = v.shape
    total, padded = np.zeros((nj, ni)), np.pad(v, s)
    for dj in range(2 * s + 1):
        for di in range(2 * s + 1):
            total += padded[dj:dj + nj, di:di + ni]
    return total / (2 * s + 1) ** 2


def _ground(state: GroundState, r: int, c: int) -> tuple[int, int]:
    r0, c0 = state.grid.tile_origin
    return r + r0, c + c0


def stretched(state: GroundState, r: int, c: int, k: float) -> bool:
    """Whether a carving-grid face edge of the state's top-layer tile (r, c), over the displaced
    surface, is longer than k times its length at rest (3D lengths: a rest surface's own slope
    stretches nothing)."""
    g = state.grid
    j0, j1, i0, i1 = g.tile_faces(r, c)
    rest = state.rest[j0:j1 + 1, i0:i1 + 1]
    h = rest + state.displacement[j0:j1 + 1, i0:i1 + 1]
    for axis, d in ((1, g.du), (0, g.dv)):
        if np.any(np.hypot(d, np.diff(h, axis=axis)) > k * np.hypot(d, np.diff(rest, axis=axis))):
            return True
    return False


def _proposal(state: GroundState, fine: FineTop, cf: ColliderFrame, rp: RuleParams, case: str,
              vwin: tuple[int, int, int, int]):
    """(heights, changes) over the fine lattice of ``vwin``: :mod:`.displacement`'s ring
    rule, or its upward bulge, evaluated at the fine vertices; None when it asks for none."""
    from scipy import ndimage  # (on first use: importing SciPy is 0.3 s of a start-up)
    g, f = state.grid, fine.f
    j0, j1, i0, i1 = vwin
    top_faces = hit_mask(cf.hits, 0, vwin)
    ring = top_faces is not None and top_faces.any()
    foot = None if ring else footprint(cf.hits, vwin)
    if not ring and (case != UPWARD or foot is None or not foot.any()):
        return None
    prev = fine.gather(state, vwin)
    rest = upsample(state.rest[j0:j1, i0:i1], f)
    sizes, R = rp.filter_sizes * f, len(rp.ring_heights)  # III.2.5: the same widths, in fine vertices
    if ring:  # IV.5.3, IV.6.1: displacement's ring chain, with the fine lattice's rings
        xs = g.x0 + g.du * ((g.i_off + i0) + np.arange(prev.shape[1]) / f)
        ys = g.y0 + g.dv * ((g.j_off + j0) + np.arange(prev.shape[0]) / f)
        half = None

        # A fine vertex's ring is where it lies between the rings, in carving-grid steps (the
        # grid rings' chessboard distance, or the exact one): its lift and filter half-width
        # are its two rings' blended, as euclidean rings blend lifts (the thesis's cure for
        # blocky rings); on a carving-grid vertex, exactly that vertex's ring, lift and width.
        def grow(contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            nonlocal half
            if rp.euclidean:
                rho = euclidean_distance(contact, g.du / f, g.dv / f, g.cell)
            else:
                rho = ndimage.distance_transform_cdt(~contact, metric="chessboard") / f
            inside = (rho > 0) & (rho <= R)
            half = np.where(inside, np.rint(f * np.interp(rho, np.arange(1, R + 1), rp.filter_sizes))
                            .astype(np.int64), 0)
            return inside, ring_lift(rho, rp.ring_heights, euclidean=True)

        return ring_chain(prev, rest, vertices_of_faces(_up_faces(top_faces, f)), cf, rp, case,
                          xs, ys, grow, lambda blocky: box_means(blocky, half),
                          cap=depth_cap(state, vwin, top_faces))
    fv = vertices_of_faces(_up_faces(foot, f))  # IV.6.3: the bulge from below
    height = bulge_height(cf.posed, float(rest[fv].min()), rp, g.cell)
    if height is None:
        return None
    inner = ndimage.distance_transform_edt(fv)
    rings = _rings(fv, f, R)
    blocky = np.where(fv, height * inner / inner.max(), np.where(rings > 0, 0.0, prev))
    target = np.minimum(adaptive_filter(blocky, np.where(fv, 1, rings), filter_sizes=sizes), rp.max_height)
    changes = fv | (rings > 0)
    return np.where(changes, np.maximum(prev, target), prev), changes


def reach(state: GroundState, frames: list[ColliderFrame], rp: RuleParams) -> None:
    """Before the frame's rules: give every tile a collider's rules may reach its fine top
    layer, from the frame's starting heights (:meth:`FineTop._tile`), so nothing of this
    frame's carving-grid rise is interpolated into it."""
    if rp.refine <= 1:
        return
    if state.fine is None:
        state.fine = FineTop(state.grid, rp.refine)
    for cf in frames:
        vwin = cf.window(state.grid, grow=rp.margin)
        if vwin is not None:
            for rc, _, _ in state.fine._overlaps(vwin):
                state.fine._tile(state, *rc)


def refine_step(state: GroundState, frames: list[ColliderFrame], rp: RuleParams,
                cases: dict[str, str]) -> set[tuple[int, int]]:
    """The frame's rules on the fine top layer (after :func:`.rules.apply_rules` on the
    carving grid, whose carving and normals it reads), then the tiles that refine now.

    Marks refined tiles dirty where their fine heights changed, and a tile that refines
    at this frame dirty in every kind. Returns the tiles that refined at this frame.
    """
    if rp.refine <= 1:
        return set()
    if state.fine is None:
        state.fine = FineTop(state.grid, rp.refine)
    fine, g, f = state.fine, state.grid, state.fine.f
    props = []
    for cf in frames:
        vwin = cf.window(g, grow=rp.margin)
        if vwin is not None and len(rp.ring_heights):
            got = _proposal(state, fine, cf, cf.rules or rp, cases[cf.name], vwin)  # (its own rules, capped)
            if got is not None:
                props.append((vwin, *got))
    changed: set[tuple[int, int]] = set()
    if props:
        U = (min(p[0][0] for p in props), max(p[0][1] for p in props),
             min(p[0][2] for p in props), max(p[0][3] for p in props))
        start = fine.gather(state, U)
        raw, moving, carved = start.copy(), np.zeros(start.shape, bool), np.zeros(start.shape, bool)
        for (j0, j1, i0, i1), heights, changes in props:  # combined by their maximum (core.rules)
            sl = (slice(f * (j0 - U[0]), f * (j1 - 1 - U[0]) + 1), slice(f * (i0 - U[2]), f * (i1 - 1 - U[2]) + 1))
            raw[sl] = np.maximum(raw[sl], heights)
            moving[sl] |= changes
            carved[sl] |= vertices_of_faces(_up_faces(state.opacity[0, j0:j1 - 1, i0:i1 - 1] == 0, f))
        top = max([rp.max_height, *(cf.rules.max_height for cf in frames if cf.rules is not None)])
        new = np.where(moving, np.maximum(start, np.minimum(raw, top)), start)
        new[carved] = 0.0  # IV.5.3: carved faces of the top layer keep their vertices at rest
        if state.rigid is not None:  # painted softness: a fine vertex between rigid ones is rigid
            rigid = upsample(state.rigid[U[0]:U[1], U[2]:U[3]].astype(np.float64), f) == 1.0
            new[rigid] = start[rigid]
        changed = fine.scatter(state, U, new)
    now = set()
    for rc in sorted((changed | state.dirty_tiles(0, POINTS)) - fine.refined):
        j0, j1, i0, i1 = g.tile_faces(*rc)
        if j1 - j0 >= 2 and i1 - i0 >= 2 and rc in fine.tiles and stretched(state, *rc, rp.refine_stretch):
            fine.refined.add(rc)
            now.add(rc)
    # A refined tile's mesh changes with its refined neighbours (its fine sides); its written
    # surface reads the fine top layer one carving-grid vertex around it.
    near = {(r + dr, c + dc) for r, c in now for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1))}
    for rc in now | (near & fine.refined):
        state.mark_dirty((0, *rc), (OPACITY, NORMALS, POINTS, REFINED))
    near = {(r + dr, c + dc) for r, c in changed for dr in (-1, 0, 1) for dc in (-1, 0, 1)}
    for rc in near & fine.refined:
        state.mark_dirty((0, *rc), (POINTS, NORMALS))
    return now
