"""Short horizontal segments through a triangle mesh: where along each its inside ends.

For each segment ``p0 -> p0 + e`` (``e`` horizontal, up to a cell or so long),
:func:`last_inside` answers the largest ``s`` in [0, 1] such that ``p0 + s e``
is inside a closed mesh, and :func:`open_last_inside` the same for an open or
badly wound one (its exact generalized winding number above one half), as the
close-up outline of a hole asks it (a hole's boundary vertex moved, within its
layer, onto the collider's contour).

The winding number at ``p0`` is counted along a vertical ray, as the columns of
:mod:`.scanline` count it, and then carried along the segment: every triangle
the segment crosses adds or takes one. Both are one test, a point in a
triangle projected along a direction (down the ray: onto the horizontal plane;
along the segment: onto the vertical plane across it), made in coordinates
relative to the point, so an edge two triangles share gives them exactly
opposite signed areas (``p x q`` of the edge's two corners, each corner's
coordinates computed once for the point) and a tie (an area exactly zero) is
broken the same way for both, as if the point were moved up by an
infinitesimal, then sideways by a smaller one: a segment through an edge or a
vertex crosses exactly one of the triangles there, and one in the plane of a
horizontal face is above it, as :func:`~.scanline.columns_winding` has it (a
crossing exactly at the point's height is not above it). Each segment is first
moved off the lattice by :data:`~.scanline._COLUMN_NUDGE` of a cell, as the
columns are, so that a segment starting on a grid vertex does not start on a
mesh edge laid along the grid either.

Everything is elementwise float64 in a fixed order (no BLAS, no ray caster), and
a segment's answer depends on its own ``p0``, ``e`` and the triangles alone, not
on the other segments asked with it: the candidate pairs, found by binning the
segments on a lattice (each triangle takes the bins its bound covers, as the
columns' rasterization does, in chunks of :data:`_PAIR_CHUNK`), are kept by exact
comparisons of the pair's own bounds, and the lattice, which depends on all the
segments, only ever adds pairs that those comparisons drop.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import fixed
from .caps import _CAP_SLACK, _settled, cap_boundary, near_cap_points
from .mesh import soup_winding_numbers
from .scanline import _COLUMN_NUDGE, reaching

#: candidate (triangle, segment) pairs tested at once: bounds the memory (~0.5 GiB)
_PAIR_CHUNK = 1 << 22
#: the triangles' bounds are widened by this fraction of their size (and of
#: their distance from the segments' origin) when culling: far beyond any
#: rounding of the tests, so no pair that could cross is ever culled
_MARGIN = 1e-9
#: the samples along a segment where the caps of an open mesh could change its answer
_SAMPLES = 9


class Walk(NamedTuple):
    """Answer of :func:`walk`: a mesh's winding number along segments."""

    start: np.ndarray  #: (N,) int64 — the winding number at each segment's (nudged) start
    seg: np.ndarray  #: (C,) int64 — each crossing's segment, ascending
    s: np.ndarray  #: (C,) float64 — where along it, in [0, 1], ascending within a segment
    delta: np.ndarray  #: (C,) int64 — what it adds to the winding number: +1 entering, -1 leaving
    tri: np.ndarray  #: (C,) int64 — the triangle crossed


def last_inside(tris: np.ndarray, p0: np.ndarray, e: np.ndarray, *, sealed: bool = False, sign: int = 1,
                cell: tuple[float, float] | None = None) -> np.ndarray:
    """(N,) float64 — for each segment ``p0[n] -> p0[n] + e[n]``, the largest
    ``s`` in [0, 1] where ``p0 + s e`` is inside a closed mesh, -inf where no
    point of it is.

    tris : (T, 3, 3) float64 — the mesh's triangles in the ground frame,
        counter-clockwise seen from outside (as :func:`~.scanline.columns_winding`
        takes them); p0, e : (N, 3) float64, ``e[:, 2] == 0``.
    sealed : every edge's uses in the mesh cancel, and ``tris`` may be only the
        triangles reaching below the highest ``p0`` (:func:`~.scanline.reaching`):
        the vertical ray counts the crossings below the start.
    sign : -1 under a mirroring pose (wound inward in the ground frame): inside
        is a winding number below zero.
    cell : the grid's cell (du, dv): each segment is moved by
        :data:`~.scanline._COLUMN_NUDGE` of it (as the columns are) and the
        segments are binned by it; by default by the segment's own length.

    Inside at ``s = 1`` answers 1; otherwise the last crossing that leaves the
    inside (the boundary point itself); a segment that only touches the inside
    at a point (entering and leaving at the same ``s``) answers -inf there.
    """
    p, e = _nudged(p0, e, cell)
    return _answer(walk(tris, p, e, sealed=sealed, cell=cell), sign)


def _nudged(p0, e, cell):
    """The segments' starts moved off the lattice (by ``cell``, else by each one's length), and ``e``."""
    p = np.array(p0, dtype=np.float64).reshape(-1, 3)
    e = np.asarray(e, dtype=np.float64).reshape(-1, 3)
    if cell is not None:
        du, dv = (float(c) for c in cell)
        p[:, 0] += _COLUMN_NUDGE[0] * du
        p[:, 1] += _COLUMN_NUDGE[1] * dv
    else:
        length = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1])
        p[:, 0] += _COLUMN_NUDGE[0] * length
        p[:, 1] += _COLUMN_NUDGE[1] * length
    return p, e


def _answer(w: Walk, sign: int, n: int | None = None) -> np.ndarray:
    """The largest inside ``s`` of each segment from its :class:`Walk`."""
    n = len(w.start) if n is None else n
    start = sign * w.start
    d = sign * w.delta
    out = np.full(n, -np.inf)
    end = start.copy()
    if len(d):
        csum = np.cumsum(d)
        first = np.searchsorted(w.seg, w.seg, side="left")  # each crossing's segment's first
        before = start[w.seg] + (csum - d) - (csum[first] - d[first])
        ok = before > 0  # inside just before it
        np.maximum.at(out, w.seg[ok], w.s[ok])
        np.add.at(end, w.seg, d)
    out[end > 0] = 1.0
    return out


def walk(tris: np.ndarray, p: np.ndarray, e: np.ndarray, *, sealed: bool = False,
         cell: tuple[float, float] | None = None) -> Walk:
    """The winding number of a mesh at each segment's start ``p`` (N, 3) (by a
    vertical ray: the crossings above, or with ``sealed`` minus those below)
    and every crossing along ``p -> p + e``, sorted by segment, then ``s``, then
    leaving before entering. ``p`` as given: nudged already (:func:`last_inside`)."""
    n = len(p)
    wind = np.zeros(n, dtype=np.int64)
    segs, ss, ds, ts = [], [], [], []
    box = _boxes(tris), _boxes(np.stack([p, p + e], axis=1)), tuple(np.ascontiguousarray(p[:, d]) for d in range(3))
    for tri, seg in _pairs(box[0], p, e, cell):
        ray, cross = _meeting(box, p, tri, seg, sealed)
        tri_v, seg_v = tri[ray], seg[ray]
        plus, minus = _ray(tris, p, tri_v, seg_v, sealed)
        wind += np.bincount(seg_v[plus], minlength=n) - np.bincount(seg_v[minus], minlength=n)
        tri, seg = tri[cross], seg[cross]
        hit, s, delta = _along(tris, p, e, tri, seg)
        segs.append(seg[hit])
        ss.append(s)
        ds.append(delta)
        ts.append(tri[hit])
    if not segs:
        z = np.zeros(0, dtype=np.int64)
        return Walk(wind, z, np.zeros(0), z, z)
    seg, s, delta, tri = (np.concatenate(a) for a in (segs, ss, ds, ts))
    order = np.lexsort((delta, s, seg))
    return Walk(wind, seg[order], s[order], delta[order], tri[order])


def _boxes(corners):
    """(lo, hi), each three contiguous (M,) columns — the bounds of triangles or segments (M, k, 3)."""
    lo, hi = corners[:, 0].copy(), corners[:, 0].copy()
    for k in range(1, corners.shape[1]):
        np.minimum(lo, corners[:, k], out=lo)
        np.maximum(hi, corners[:, k], out=hi)
    return tuple(tuple(np.ascontiguousarray(b[:, d]) for d in range(3)) for b in (lo, hi))


def _meeting(box, p, tri, seg, sealed):
    """Of the candidate pairs, those whose triangle could cross the segment's
    vertical ray (its bound over the start: above it, or with ``sealed`` at or
    below it) and those whose triangle could cross the segment (the bounds meet,
    its heights span the segment's). Exact comparisons: a pair left out crosses
    nothing in :func:`_ray` or :func:`_along` either (a corner's coordinate less the
    point's has the sign of their difference), so which pairs are candidates
    never changes an answer."""
    (tlo, thi), (slo, shi), start = box  # each a tuple of contiguous columns
    lx, ly, lz, hx, hy, hz = (c[tri] for c in (*tlo, *thi))
    x, y, h = (c[seg] for c in start)
    over = (lx <= x) & (x <= hx) & (ly <= y) & (y <= hy)
    ray = over & ((lz <= h) if sealed else (hz > h))
    ax, ay, bx, by = slo[0][seg], slo[1][seg], shi[0][seg], shi[1][seg]
    cross = (lx <= bx) & (ax <= hx) & (ly <= by) & (ay <= hy) & (lz <= h) & (h <= hz)
    return np.flatnonzero(ray), np.flatnonzero(cross)


def _edge(a1, a2, b1, b2):
    """The signed area ``a x b`` of two corners seen from the point (the origin),
    and its sign, a tie (exactly zero) broken as if the point were moved by
    (eta, eps), eps >> eta > 0: the sign of ``(b - a)`` 's first coordinate,
    else minus its second. Exactly antisymmetric in ``a``, ``b``: the edge's
    other triangle gets its negation."""
    w = a1 * b2 - a2 * b1
    g = np.sign(w)
    tie = np.flatnonzero(w == 0)
    if len(tie):
        d1, d2 = b1[tie] - a1[tie], b2[tie] - a2[tie]
        g[tie] = np.where(d1 != 0, np.sign(d1), -np.sign(d2))
    return w, g


def _in_projected(c1, c2, depth):
    """Where the origin is inside the triangles of corners (c1[k], c2[k]) k = 0..2:
    (hit, orientation +1 counter-clockwise / -1, the depth there interpolated
    from the corners' ``depth``). A triangle seen edge-on (zero area) is missed."""
    w0, g0 = _edge(c1[1], c2[1], c1[2], c2[2])  # opposite corner 0
    w1, g1 = _edge(c1[2], c2[2], c1[0], c2[0])
    w2, g2 = _edge(c1[0], c2[0], c1[1], c2[1])
    area = w0 + w1 + w2
    hit = (g0 == g1) & (g1 == g2) & (area != 0)
    w0, w1, w2, area = w0[hit], w1[hit], w2[hit], area[hit]
    z = (w0 * depth[0][hit] + w1 * depth[1][hit] + w2 * depth[2][hit]) / area
    return hit, g0[hit].astype(np.int64), z


def _ray(tris, p, tri, seg, sealed):
    """The vertical ray from each pair's segment start against its triangle:
    (the pairs adding +1, those adding -1) to the start's winding number, as
    :func:`~.scanline.columns_winding` counts it: a face up crossed above the
    point is an exit (+1); with ``sealed`` the crossings at or below it, negated."""
    x0, y0, h = p[seg, 0], p[seg, 1], p[seg, 2]
    hit, orient, z = _in_projected([tris[tri, k, 0] - x0 for k in range(3)],
                                   [tris[tri, k, 1] - y0 for k in range(3)],
                                   [tris[tri, k, 2] - h for k in range(3)])
    idx = np.flatnonzero(hit)
    if sealed:
        counted, orient = z <= 0, -orient
    else:
        counted = z > 0
    return idx[counted & (orient > 0)], idx[counted & (orient < 0)]


def _along(tris, p, e, tri, seg):
    """Each pair's segment against its triangle, seen along the segment: in
    the vertical plane across it, u the corner's side (``e`` turned left) and z
    its height, the depth ``s |e|^2``. (which pairs cross in [0, 1], the s there,
    what the crossing adds: counter-clockwise in (u, z) faces along ``e``, a way out)."""
    x0, y0, h = p[seg, 0], p[seg, 1], p[seg, 2]
    ex, ey = e[seg, 0], e[seg, 1]
    dx = [tris[tri, k, 0] - x0 for k in range(3)]
    dy = [tris[tri, k, 1] - y0 for k in range(3)]
    hit, orient, depth = _in_projected([dy[k] * ex - dx[k] * ey for k in range(3)],
                                       [tris[tri, k, 2] - h for k in range(3)],
                                       [dx[k] * ex + dy[k] * ey for k in range(3)])
    length2 = ex[hit] * ex[hit] + ey[hit] * ey[hit]
    keep = length2 > 0
    s = np.where(keep, depth / np.where(keep, length2, 1.0), -1.0)
    keep &= (s >= 0) & (s <= 1)
    idx = np.flatnonzero(hit)[keep]
    out = np.zeros(len(seg), dtype=bool)
    out[idx] = True
    return out, s[keep], -orient[keep]


def _pairs(tbox, p, e, cell):
    """Yield (triangle, segment) index arrays: every pair whose bounds (the
    triangles' ``tbox``, from :func:`_boxes`, widened by :data:`_MARGIN`) meet, and some more, in chunks of
    about :data:`_PAIR_CHUNK`. Segments are binned by their bound's low corner on
    a lattice of ``cell`` (or of the longest segment's bound); each triangle
    takes the bins its bound, grown down by the largest segment bound, covers,
    row by row: a row's bins hold a run of the sorted segments."""
    (tx_lo, ty_lo, _), (tx_hi, ty_hi, _) = tbox
    n = len(p)
    if n == 0 or len(tx_lo) == 0:
        return
    end = p[:, :2] + e[:, :2]
    lo = np.minimum(p[:, :2], end)
    ext = np.max(np.maximum(p[:, :2], end) - lo, axis=0)
    origin = lo.min(axis=0)
    if cell is not None:
        size = np.array([float(c) for c in cell])
    else:
        span = np.maximum(lo.max(axis=0) - origin, ext)
        size = np.where(ext > 0, ext, np.where(span > 0, span, 1.0))
    bi = np.floor((lo - origin) / size).astype(np.int64)
    nb = bi.max(axis=0) + 1
    key = bi[:, 1] * nb[0] + bi[:, 0]
    order = np.argsort(key, kind="stable")
    key = key[order]
    tlo, thi = np.stack([tx_lo, ty_lo], axis=1), np.stack([tx_hi, ty_hi], axis=1)
    slack = _MARGIN * (thi - tlo + np.abs(tlo - origin) + np.abs(thi - origin) + size)
    b_lo = np.floor((tlo - slack - ext - origin) / size)
    b_hi = np.floor((thi + slack - origin) / size)
    b_lo = np.maximum(b_lo, 0)
    b_hi = np.minimum(b_hi, nb - 1)
    t_idx = np.flatnonzero(np.all(b_hi >= b_lo, axis=1))
    if not len(t_idx):
        return
    i_lo, i_hi = b_lo[t_idx, 0].astype(np.int64), b_hi[t_idx, 0].astype(np.int64)
    j_lo, rows = b_lo[t_idx, 1].astype(np.int64), (b_hi[t_idx, 1] - b_lo[t_idx, 1]).astype(np.int64) + 1
    # one entry per (triangle, bin row): its run of sorted segments
    r_t = np.repeat(np.arange(len(t_idx)), rows)
    r_j = j_lo[r_t] + np.arange(len(r_t)) - np.repeat(np.cumsum(rows) - rows, rows)
    first = np.searchsorted(key, r_j * nb[0] + i_lo[r_t], side="left")
    count = np.searchsorted(key, r_j * nb[0] + i_hi[r_t], side="right") - first
    before = np.cumsum(count) - count
    start = 0
    while start < len(r_t):
        stop = max(start + 1, int(np.searchsorted(before, before[start] + _PAIR_CHUNK, side="right")))
        c = count[start:stop]
        if c.sum():
            local = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
            yield t_idx[np.repeat(r_t[start:stop], c)], order[np.repeat(first[start:stop], c) + local]
        start = stop


def open_last_inside(shape, gv: np.ndarray, to_local: np.ndarray, p0: np.ndarray, e: np.ndarray, *,
                     cell: tuple[float, float] | None = None) -> np.ndarray:
    """(N,) float64 — :func:`last_inside` for an open or badly wound
    :class:`~.shapes.MeshShape` (``shape.watertight`` false), whose inside is
    its exact generalized winding number above one half, as
    :func:`~.caps.open_columns_inside` has it at column points; ``gv`` (V, 3)
    its points in the ground frame, ``to_local`` (4, 4) the ground-to-local
    transform of its pose (a mirroring one turns the sign).

    The mesh is closed by its caps (:func:`~.caps.cap_boundary`) and walked
    (:func:`walk`): the integer winding number of mesh and caps along each
    segment. Where the caps together add less than ``_SETTLED`` anywhere on
    the segment (:func:`~.caps._settled`, each segment a ball about its middle) that integer decides, as it
    does at the columns. Elsewhere the exact winding number (the integer less
    every cap's, :func:`~.mesh.soup_winding_numbers`) is taken at
    :data:`_SAMPLES` points evenly along the segment and just before each of
    its crossings of the mesh, and the answer is the largest sample inside
    and within the shape's local bound (a point outside it is outside, as in
    :func:`~.caps.open_columns_inside`): exact at a crossing of the mesh,
    within an eighth of the segment where the winding number passes one
    half smoothly (across a hole).
    """
    p, e = _nudged(p0, e, cell)
    n = len(p)
    loops = shape.boundary
    caps = cap_boundary(gv, loops)
    low = shape.triangles[reaching(gv, shape.triangles, float(p[:, 2].max()) if n else 0.0)]
    nt = len(low)
    tris = np.empty((nt + len(caps.tris), 3, 3))
    np.take(gv, low, axis=0, out=tris[:nt], mode="clip")
    tris[nt:] = caps.tris
    sign = -1 if fixed.det3(to_local[:3, :3]) < 0 else 1
    w = walk(tris, p, e, sealed=True, cell=cell)
    out = _answer(w, sign, n)
    if not len(caps.tris) or n == 0:
        return out
    half = 0.5 * e
    mid = p + half
    unsure = np.setdiff1d(np.arange(n), _settled(caps, loops, mid, np.arange(n), reach=fixed.norm(half)))
    if not len(unsure):
        return out
    # samples (segment, s): evenly, and just before each crossing of the mesh (not of a cap)
    grid = np.linspace(0.0, 1.0, _SAMPLES)
    mesh_cross = np.flatnonzero(np.isin(w.seg, unsure) & (w.tri < nt))
    q_seg = np.concatenate([np.repeat(unsure, _SAMPLES), w.seg[mesh_cross]])
    q_s = np.concatenate([np.tile(grid, len(unsure)), w.s[mesh_cross]])
    # the integer just before each sample: the crossings of its segment before it
    k_seg = np.concatenate([w.seg, q_seg])
    k_s = np.concatenate([w.s, q_s])
    k_d = np.concatenate([w.delta, np.zeros(len(q_seg), dtype=np.int64)])
    k_q = np.concatenate([np.zeros(len(w.seg), dtype=np.int64), np.ones(len(q_seg), dtype=np.int64)])
    order = np.lexsort((-k_q, k_s, k_seg))  # a sample before a crossing at its very s
    csum = np.cumsum(k_d[order])
    k_seg_o = k_seg[order]
    first = np.searchsorted(k_seg_o, k_seg_o, side="left")
    before = csum - k_d[order] - (csum[first] - k_d[order][first])
    is_q = k_q[order] == 1
    whole = w.start[k_seg_o[is_q]] + before[is_q]
    q_seg, q_s = k_seg_o[is_q], k_s[order][is_q]
    pts = p[q_seg] + q_s[:, None] * e[q_seg]
    # each loop's cap summed exactly where it could add its share of the slack, the others
    # bounded; where the sum is still within the slack of one half, every cap (caps._near_caps)
    winding = sign * whole.astype(np.float64)
    for m, idx in enumerate(near_cap_points(caps, pts)):
        if len(idx):
            winding[idx] -= sign * soup_winding_numbers(pts[idx], caps.tris[loops.loop_edges(m)])
    again = np.flatnonzero(np.abs(winding - 0.5) <= _CAP_SLACK)
    if len(again):
        winding[again] = sign * (whole[again] - soup_winding_numbers(pts[again], caps.tris))
    inside = winding > 0.5
    lo, hi = shape.bounds()
    local = fixed.affine(pts, to_local)
    inside &= np.all((local >= lo) & (local <= hi), axis=1)
    best = np.full(n, -np.inf)
    np.maximum.at(best, q_seg[inside], q_s[inside])
    out[unsure] = best[unsure]
    return out

