"""Hole outlines on the colliders' contours (``outline`` ``contour``): which vertices of a
layer move within it, and where to.

The thesis carves whole faces (III.2.1), so a hole's edge is a staircase of cells. With
``outline`` ``contour``, at each frame every vertex of a layer on the edge between a face a
collider carved (and covers at this frame) and a face no collider reached at this frame moves,
within the layer, onto the colliders' contour:

- its direction d is the horizontal part of the outward normal of the nearest collider surface
  (of each collider that carved, its sample whose centre is nearest the vertex: the one that
  passed it; the first in name order of equal surfaces), where that is at least
  :data:`LEAST_SLOPE` long and within 90 degrees of the faces' direction; else the faces'
  direction: from the mean of its carved faces' centres to the mean of its uncarved ones' (in
  cells). Neighbours on one edge then move side by side, square to the contour. A vertex whose
  two means meet (a saddle of two diagonal holes) stays;
- along d it may move until one of its offsets reaches :data:`MOST` of a cell; the contour point
  is the farthest point of that segment inside a collider at any of the frame's samples
  (:func:`.contour.last_inside`: the swept outline of the sub-steps, of every collider at once,
  so two holes pulling one vertex give one answer whatever their order); where no point of it
  is inside, the contour lies beyond its inner end (the vertex's carved face is inside), and
  the vertex goes there, held back by the reach;
- a vertex moved at an earlier frame keeps, of its old and new places, the farther along d;
- no face folds, carved or not: each of the two triangles it is drawn as (:data:`TRIS`) keeps
  at least :data:`LEAST_AREA` of its rest area. Where a frame's moves would break that, every
  moving corner of such a face is held back, 1 / :data:`HOLD_STEPS` of its move at a time, until
  no face would; at worst the face is kept as it was. A hole's edge along a face's diagonal
  (a contour at 45 degrees) leaves one of its triangles thin: that is a shape, not a fold.

Nothing else moves a vertex: an edge that softness, refill, settling, fresh matter or an edit
makes stays on the grid, and a moved vertex none of whose faces is carved any more
(:func:`release`) goes back to the grid, taking back with it any moved neighbour that would
otherwise fold a face between them. A moved vertex keeps
its height (its layer's rest height at its grid position) and its ``st``. A vertex on the
ground's border moves along the border only; its corners stay.

The offsets are held per tile of each layer, like the normals (:class:`Outline`): a seam vertex
is written into every tile holding it, so tiles agree.
"""

from __future__ import annotations

import numpy as np

from . import fixed
from .contour import last_inside
from .grid import Grid
from .state import OPACITY, POINTS, GroundState, holders

#: a vertex moves at most this many cells along either axis
MOST = 0.45
#: the two triangles a face is drawn as: USD's, Hydra's and Blender's fan from its first corner
#: (corners counter-clockwise from (j, i): (j, i), (j, i + 1), (j + 1, i + 1), (j + 1, i))
TRIS = ((0, 1, 2), (0, 2, 3))
#: the least share of its rest area each of them keeps (at rest: half a cell each)
LEAST_AREA = 0.02
#: a move that would take a face below that is held back by 1 / HOLD_STEPS of it at a time
HOLD_STEPS = 16

#: the four faces around a vertex (row, column offsets) and their centres from it, in cells (x, y)
_FACES = ((-1, -1), (-1, 0), (0, -1), (0, 0))
_CENTRES = np.array([(-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)])


class Outline:
    """Where the vertices of each layer are moved: (dx, dy) ground units and a flag ``traced``
    (1: a contour placed it) per vertex, in one (T + 1, T + 1, 3) float64 slot per tile and
    layer that ever moved one; a vertex without a slot is on the grid."""

    def __init__(self, grid: Grid):
        self.grid = grid
        T = grid.tile
        self._slot_of = np.full((grid.layers, grid.tiles_v, grid.tiles_u), -1, dtype=np.int32)
        self._store = np.zeros((0, T + 1, T + 1, 3))
        self._count = 0
        #: (layer, row, column) tiles, this grid's, changed since the last checkpoint took them
        self.unsaved: set[tuple[int, int, int]] = set()

    # -- reading -----------------------------------------------------------------------
    def get(self, layers: np.ndarray, vj: np.ndarray, vi: np.ndarray) -> np.ndarray:
        """(N, 3) float64 — (dx, dy, traced) of vertices ``(layers, vj, vi)``."""
        g, T = self.grid, self.grid.tile
        r, c = np.minimum(vj // T, g.tiles_v - 1), np.minimum(vi // T, g.tiles_u - 1)
        slot = self._slot_of[layers, r, c]
        out = np.zeros((len(vj), 3))
        has = slot >= 0
        if has.any():
            out[has] = self._store[slot[has], (vj - r * T)[has], (vi - c * T)[has]]
        return out

    def tile(self, layer: int, r: int, c: int) -> np.ndarray | None:
        """((fh + 1), (fw + 1), 2) float64 — the offsets of this grid's tile (r, c) of ``layer``
        (a view), or None: every vertex on the grid."""
        slot = int(self._slot_of[layer, r, c])
        if slot < 0:
            return None
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        return self._store[slot, :j1 - j0 + 1, :i1 - i0 + 1, :2]

    def tiles(self):
        """Every (layer, row, column) with a slot, this grid's, in order."""
        return [tuple(x) for x in np.argwhere(self._slot_of >= 0).tolist()]

    def slot_values(self, layer: int, r: int, c: int) -> np.ndarray:
        """((fh + 1), (fw + 1), 3) float64 — a slot's values (dx, dy, traced) (a view)."""
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        return self._store[int(self._slot_of[layer, r, c]), :j1 - j0 + 1, :i1 - i0 + 1]

    # -- writing -----------------------------------------------------------------------
    def _slot(self, key: tuple[int, int, int]) -> int:
        slot = int(self._slot_of[key])
        if slot >= 0:
            return slot
        if self._count == len(self._store):  # grow by doubling
            grown = np.zeros((max(16, 2 * self._count),) + self._store.shape[1:])
            grown[:self._count] = self._store[:self._count]
            self._store = grown
        slot = self._count
        self._count += 1
        self._slot_of[key] = slot
        return slot

    def load(self, layer: int, r: int, c: int, values: np.ndarray) -> None:
        """Put back one tile's (dx, dy, traced) ((fh + 1), (fw + 1), 3) as a resume record holds it."""
        slot = self._slot((layer, r, c))
        self._store[slot, :values.shape[0], :values.shape[1]] = values

    def set(self, state: GroundState, layers: np.ndarray, vj: np.ndarray, vi: np.ndarray,
            values: np.ndarray) -> None:
        """Give vertices ``(layers, vj, vi)`` the (dx, dy, traced) ``values`` (N, 3), in every
        tile holding each; their tiles' points are marked changed."""
        if len(vj) == 0:
            return
        g, T = self.grid, self.grid.tile
        rr, cc, src = holders(g, vj, vi)
        kk = layers[src]
        for key in sorted(set(zip(kk.tolist(), rr.tolist(), cc.tolist()))):
            self._slot(key)
            self.unsaved.add(key)
        slot = self._slot_of[kk, rr, cc]
        self._store[slot, vj[src] - rr * T, vi[src] - cc * T] = values[src]
        state._mark(np.unique((kk * g.tiles_v + rr) * g.tiles_u + cc), POINTS)


# -- the frame's tracing ---------------------------------------------------------------
def _reached(hits, layer: int, vwin) -> np.ndarray:
    """(faces of vwin) bool — faces of ``layer`` any of ``hits`` covers."""
    from .collision import hit_mask

    got = hit_mask(hits, layer, vwin)
    if got is None:
        j0, j1, i0, i1 = vwin
        return np.zeros((j1 - j0 - 1, i1 - i0 - 1), dtype=bool)
    return got


def _touch(faces: np.ndarray) -> np.ndarray:
    """(nj + 1, ni + 1) bool — vertices touching a True face of ``faces`` (nj, ni)."""
    nj, ni = faces.shape
    pad = np.zeros((nj + 2, ni + 2), dtype=bool)
    pad[1:-1, 1:-1] = faces
    rows = pad[:-1] | pad[1:]
    return rows[:, :-1] | rows[:, 1:]


def _hit_window(g: Grid, hits) -> tuple[int, int, int, int]:
    """The vertex window of the faces of ``hits`` grown by one face."""
    j0 = min(h.window[0] for h in hits)
    j1 = max(h.window[1] for h in hits)
    i0 = min(h.window[2] for h in hits)
    i1 = max(h.window[3] for h in hits)
    return max(j0 - 1, 0), min(j1 + 1, g.nv) + 1, max(i0 - 1, 0), min(i1 + 1, g.nu) + 1


def _around(faces: np.ndarray, vj: np.ndarray, vi: np.ndarray) -> np.ndarray:
    """(N, 4) bool — of the four faces around each vertex ``(vj, vi)`` of a window (:data:`_FACES`),
    those true in ``faces`` (the window's, (nj, ni)); a face off the window is not."""
    pad = np.zeros((faces.shape[0] + 2, faces.shape[1] + 2), dtype=bool)
    pad[1:-1, 1:-1] = faces
    return np.stack([pad[vj + 1 + dj, vi + 1 + di] for dj, di in _FACES], axis=1)


def trace(state: GroundState, hits: list, poses: list, reached_hits: list, facing: list) -> int:
    """Move this frame's edge vertices onto the colliders' contour (see the module).

    hits : every collider's hits that carved at this frame (all its sub-steps)
    poses : every pose of every collider at this frame's samples
    reached_hits : the faces colliders cover at this frame, those painted softness kept too
    facing : for each collider that carved (in name order), its poses at the frame's samples,
        whose surface normals turn the vertices' directions (:func:`_normal_direction`)
    Returns the vertices moved.
    """
    ol: Outline = state.outline
    g = state.grid
    if not hits:
        return 0
    # The candidates: in each layer hit, vertices touching a face carved and covered at this
    # frame and a face no collider reached.
    cand, classes = [], []
    by_layer: dict[int, list] = {}
    for h in hits:
        by_layer.setdefault(h.layer, []).append(h)
    for k in sorted(by_layer):
        j0, j1, i0, i1 = vwin = _hit_window(g, by_layer[k])
        carved = state.opacity[k, j0:j1 - 1, i0:i1 - 1] == 0
        clear = ~carved & ~_reached(reached_hits, k, vwin)
        vj, vi = np.nonzero(_touch(carved & _reached(by_layer[k], k, vwin)) & _touch(clear))
        cand.append(np.stack([np.full(len(vj), k), vj + j0, vi + i0], axis=1))
        classes.append((_around(carved, vj, vi), _around(clear, vj, vi)))
    cand = np.concatenate(cand)
    if not len(cand):
        return 0
    k, vj, vi = (np.ascontiguousarray(x, dtype=np.int64) for x in cand.T)
    carved, clear = (np.concatenate(c) for c in zip(*classes))
    nc, nu = carved.sum(axis=1), clear.sum(axis=1)
    cx = (carved[:, :, None] * _CENTRES[None]).sum(axis=1) / np.maximum(nc, 1)[:, None]
    ux = (clear[:, :, None] * _CENTRES[None]).sum(axis=1) / np.maximum(nu, 1)[:, None]
    d = ux - cx
    length = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
    keep = (nc > 0) & (nu > 0) & (length > 1e-9)
    k, vj, vi, d, length = k[keep], vj[keep], vi[keep], d[keep], length[keep]
    if not len(k):
        return 0
    u = d / length[:, None]
    cell = np.array([g.du, g.dv])
    x = g.vertex_x[vi]
    y = g.vertex_y[vj]
    z = state.rest[vj, vi] - k * g.spacing
    u = _normal_direction(facing, np.stack([x, y, z], axis=1), u, cell)
    # the ground's border vertices move along the border only (its corners not at all)
    u[(vi == 0) | (vi == g.nu), 0] = 0.0
    u[(vj == 0) | (vj == g.nv), 1] = 0.0
    size = np.sqrt(u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1])
    keep = size > 1e-9
    k, vj, vi, x, y, z = k[keep], vj[keep], vi[keep], x[keep], y[keep], z[keep]
    u = u[keep] / size[keep, None]
    if not len(k):
        return 0
    reach = MOST / np.maximum(np.abs(u[:, 0]), np.abs(u[:, 1]))  # along u, in cells
    old = ol.get(k, vj, vi)
    # the segment, ground frame: from -reach to +reach cells along u through the vertex on the grid
    p0 = np.stack([x - reach * u[:, 0] * cell[0], y - reach * u[:, 1] * cell[1], z], axis=1)
    e = np.stack([2 * reach * u[:, 0] * cell[0], 2 * reach * u[:, 1] * cell[1], np.zeros(len(k))], axis=1)
    best = np.full(len(k), -np.inf)
    for posed in poses:
        lo, hi = posed.ground_bounds
        near = np.flatnonzero((np.minimum(p0[:, 0], p0[:, 0] + e[:, 0]) <= hi[0])
                              & (np.maximum(p0[:, 0], p0[:, 0] + e[:, 0]) >= lo[0])
                              & (np.minimum(p0[:, 1], p0[:, 1] + e[:, 1]) <= hi[1])
                              & (np.maximum(p0[:, 1], p0[:, 1] + e[:, 1]) >= lo[1])
                              & (z <= hi[2]) & (z >= lo[2]))
        if len(near):
            best[near] = np.maximum(best[near], last_inside(posed, p0[near], e[near], (g.du, g.dv)))
    # No point of the segment inside: the contour lies beyond its start (the vertex's carved face
    # is inside), so the vertex goes as far as it may (held back).
    best[~np.isfinite(best)] = 0.0
    t = (2 * best - 1) * reach  # along u, cells
    was = old[:, 2] > 0
    along_old = (old[:, 0] / cell[0]) * u[:, 0] + (old[:, 1] / cell[1]) * u[:, 1]
    take = ~(was & (along_old >= t))
    if not take.any():
        return 0
    at = np.flatnonzero(take)
    new = np.zeros((len(at), 3))
    new[:, 0] = t[at] * u[at, 0] * cell[0]
    new[:, 1] = t[at] * u[at, 1] * cell[1]
    new[:, 2] = 1.0
    return _commit(state, k[at], vj[at], vi[at], new)


#: a collider's surface normal turns a vertex's direction where its horizontal part is at least
#: this long (a unit normal): elsewhere (under a collider's flat bottom) the faces' direction holds
LEAST_SLOPE = 0.2


def _normal_direction(facing: list, p: np.ndarray, u: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """(N, 2) unit directions, in cells: at each vertex ``p`` (N, 3), the horizontal part of the
    outward normal of the nearest collider surface, where it is at least :data:`LEAST_SLOPE`
    long and within 90 degrees of the faces' direction ``u`` (N, 2); ``u`` elsewhere. Neighbours
    on one edge then move side by side, square to the contour, not along the staircase of the
    cells.

    facing : for each collider that carved at this frame (in name order), its poses at the
        frame's samples (in time order). Each vertex asks each collider's pose whose centre is
        nearest it (the earliest of equals): the sample that passed it, for a collider that
        crosses many cells in a frame; the nearest surface of those wins (the first collider of
        equals)."""
    best = np.full(len(p), np.inf)
    normal = np.zeros((len(p), 3))
    for poses in facing:
        if len(poses) == 1:
            pick = np.zeros(len(p), dtype=np.int64)
        else:
            centres = np.array([q.centre for q in poses])  # (P, 3)
            dx = p[:, None, 0] - centres[None, :, 0]
            dy = p[:, None, 1] - centres[None, :, 1]
            pick = np.argmin(dx * dx + dy * dy, axis=1)
        for n in np.unique(pick).tolist():
            at = np.flatnonzero(pick == n)
            posed = poses[n]
            near = posed.shape.closest(posed.to_local_points(p[at]))
            q = fixed.affine(near.points, posed.to_ground)
            dist = fixed.norm(q - p[at])
            take = dist < best[at]
            if take.any():
                best[at[take]] = dist[take]
                normal[at[take]] = posed.normals_to_ground(near.normals[take])
    h = normal[:, :2] / cell[None, :]  # (in cells)
    size = np.sqrt(h[:, 0] * h[:, 0] + h[:, 1] * h[:, 1])
    flat = np.sqrt(normal[:, 0] * normal[:, 0] + normal[:, 1] * normal[:, 1])
    ok = (flat >= LEAST_SLOPE) & ((h[:, 0] * u[:, 0] + h[:, 1] * u[:, 1]) > 0)
    out = u.copy()
    out[ok] = h[ok] / size[ok, None]
    return out


def release(state: GroundState) -> int:
    """Put back on the grid the moved vertices of the tiles whose faces changed since the
    writer last took them that have no carved face any more (refill, settling, fresh matter
    or an edit filled around them); returns how many."""
    ol: Outline = state.outline
    g, T = state.grid, state.grid.tile
    ks, js, is_ = [], [], []
    for layer, r, c in np.argwhere(state.changed(OPACITY) & (ol._slot_of >= 0)).tolist():
        if ol._slot_of[layer, r, c] < 0:
            continue
        vals = ol.slot_values(layer, r, c)
        lj, li = np.nonzero(vals[..., 2] > 0)
        if len(lj):
            ks.append(np.full(len(lj), layer))
            js.append(lj + r * T)
            is_.append(li + c * T)
    if not ks:
        return 0
    k, vj, vi = (np.concatenate(x).astype(np.int64) for x in (ks, js, is_))
    carved = np.zeros(len(k), dtype=bool)
    for dj, di in _FACES:
        fj, fi = vj + dj, vi + di
        ok = (fj >= 0) & (fj < g.nv) & (fi >= 0) & (fi < g.nu)
        carved |= ok & (state.opacity[k, np.clip(fj, 0, g.nv - 1), np.clip(fi, 0, g.nu - 1)] == 0)
    off = ~carved
    if not off.any():
        return 0
    at = np.flatnonzero(off)
    return _back_to_grid(state, k[at], vj[at], vi[at])


def _back_to_grid(state: GroundState, k, vj, vi) -> int:
    """Put vertices ``(k, vj, vi)`` back on the grid, and with them any moved neighbour of a
    face that would fold otherwise (a neighbour moved toward a released vertex's place), until
    none would: the grid itself folds nothing. Returns how many changed."""
    ol: Outline = state.outline
    g = state.grid
    W = (g.nv + 1) * (g.nu + 1)
    keys = np.unique(k * W + vj * (g.nu + 1) + vi)
    while True:
        k, rem = np.divmod(keys, W)
        vj, vi = np.divmod(rem, g.nu + 1)
        fk, fj, fi = _faces_around(g, k, vj, vi)
        cj = np.stack([fj, fj, fj + 1, fj + 1], axis=1).ravel()
        ci = np.stack([fi, fi + 1, fi + 1, fi], axis=1).ravel()
        ck = np.repeat(fk, 4)
        ckey = ck * W + cj * (g.nu + 1) + ci
        off = ol.get(ck, cj, ci)[:, :2]
        pos = np.searchsorted(keys, ckey).clip(max=len(keys) - 1)
        going = keys[pos] == ckey
        off[going] = 0.0
        bad = _folds(g, ci, cj, off)
        more = ((~going).reshape(-1, 4) & bad[:, None] & (off != 0).any(axis=1).reshape(-1, 4)).ravel()
        if not more.any():
            break
        keys = np.union1d(keys, ckey[more])
    k, rem = np.divmod(keys, W)
    vj, vi = np.divmod(rem, g.nu + 1)
    old = ol.get(k, vj, vi)
    changed = np.flatnonzero((old != 0).any(axis=1))
    if len(changed):
        ol.set(state, k[changed], vj[changed], vi[changed], np.zeros((len(changed), 3)))
    return len(changed)


def _faces_around(g: Grid, k, vj, vi):
    """The faces (layer, row, column) around vertices ``(k, vj, vi)``, once each, in order."""
    fk = np.repeat(k, 4)
    fj = (vj[:, None] + np.array([-1, -1, 0, 0])[None]).ravel()
    fi = (vi[:, None] + np.array([-1, 0, -1, 0])[None]).ravel()
    ok = (fj >= 0) & (fj < g.nv) & (fi >= 0) & (fi < g.nu)
    fkey = np.unique((fk[ok] * g.nv + fj[ok]) * g.nu + fi[ok])
    fk, rem = np.divmod(fkey, g.nv * g.nu)
    fj, fi = np.divmod(rem, g.nu)
    return fk, fj, fi


def _folds(g: Grid, ci: np.ndarray, cj: np.ndarray, off: np.ndarray) -> np.ndarray:
    """(faces,) bool — the faces whose corners ``(cj, ci)`` (4 a face, counter-clockwise from
    (j, i)), moved by ``off`` (ground units), leave a triangle of :data:`TRIS` under
    :data:`LEAST_AREA` of its rest area."""
    px = (ci + off[:, 0] / g.du).reshape(-1, 4)
    py = (cj + off[:, 1] / g.dv).reshape(-1, 4)
    bad = np.zeros(len(px), dtype=bool)
    for a, b, c in TRIS:
        cross = (px[:, b] - px[:, a]) * (py[:, c] - py[:, a]) - (py[:, b] - py[:, a]) * (px[:, c] - px[:, a])
        bad |= cross < LEAST_AREA  # (cross: twice the triangle's area, 1 at rest)
    return bad


def _commit(state: GroundState, k, vj, vi, new) -> int:
    """Set the proposed values, less what the no-fold rule holds back (see the module);
    returns how many vertices changed."""
    ol: Outline = state.outline
    g = state.grid
    order = np.lexsort((vi, vj, k))  # (one entry per vertex, in a fixed order)
    k, vj, vi, new = k[order], vj[order], vi[order], new[order]
    first = np.ones(len(k), dtype=bool)
    first[1:] = (k[1:] != k[:-1]) | (vj[1:] != vj[:-1]) | (vi[1:] != vi[:-1])
    k, vj, vi, new = k[first], vj[first], vi[first], new[first]
    old = ol.get(k, vj, vi)
    share = np.ones(len(k))  # of its move each vertex makes: a sixteenth less at each fold it takes part in
    W = (g.nv + 1) * (g.nu + 1)
    keys = k * W + vj * (g.nu + 1) + vi  # ascending
    fk, fj, fi = _faces_around(g, k, vj, vi)  # the faces around the changes, once
    # each face's corners, counter-clockwise: (j, i), (j, i + 1), (j + 1, i + 1), (j + 1, i)
    cj = np.stack([fj, fj, fj + 1, fj + 1], axis=1).ravel()
    ci = np.stack([fi, fi + 1, fi + 1, fi], axis=1).ravel()
    ck = np.repeat(fk, 4)
    ckey = ck * W + cj * (g.nu + 1) + ci
    base = ol.get(ck, cj, ci)[:, :2]
    pos = np.searchsorted(keys, ckey).clip(max=max(len(keys) - 1, 0))
    mine = keys[pos] == ckey
    at = pos[mine]
    mine4 = mine.reshape(-1, 4)
    check = np.arange(len(fk))  # the faces to test: all, then those around a move held back
    while len(check):  # (each pass holds moves back; after HOLD_STEPS a held one is undone: the old state folds nothing)
        rows = (check[:, None] * 4 + np.arange(4)[None]).ravel()
        off = base[rows]
        m = mine[rows]
        src = pos[rows][m]
        off[m] = old[src, :2] + share[src, None] * (new[src, :2] - old[src, :2])
        bad = _folds(g, ci[rows], cj[rows], off)
        if not bad.any():
            break
        held = np.unique(pos[rows][(mine4[check] & bad[:, None]).ravel()])
        held = held[share[held] > 0]
        if not len(held):
            break  # (a face folded before this frame: nothing of this frame's to hold)
        share[held] = np.maximum(share[held] - 1.0 / HOLD_STEPS, 0.0)
        # the faces with a corner held back: the only ones whose test can change
        hit = np.zeros(len(keys), dtype=bool)
        hit[held] = True
        check = np.flatnonzero((mine4 & hit[pos].reshape(-1, 4)).any(axis=1))
    value = old.copy()
    value[:, :2] = old[:, :2] + share[:, None] * (new[:, :2] - old[:, :2])
    value[:, 2] = np.where(share > 0, new[:, 2], old[:, 2])
    changed = np.flatnonzero((value != old).any(axis=1))
    if len(changed):
        ol.set(state, k[changed], vj[changed], vi[changed], value[changed])
    return len(changed)
