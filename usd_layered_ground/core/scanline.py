"""Vertical scanlines through a triangle mesh, in float64.

Each triangle is rasterized onto the vertical columns under it: the height
where it crosses each column, and whether it faces up or down there. From
those crossings:

- :func:`columns_winding` (and :func:`columns_inside`): the winding number of a
  closed mesh at points stacked in columns, the inside test of mesh colliders;
- :func:`column_tops`: the highest crossing of each column, the rest height of
  a ground given as a mesh.

Everything is elementwise float64 in a fixed order (no BLAS, no ray caster),
so a column's answer is the same bits on every machine; a column through an
edge or a vertex is a tie broken by the closed edge test and, for the
colliders, by nudging the columns off the lattice (:data:`_COLUMN_NUDGE`).
"""

from __future__ import annotations

import numpy as np

#: Column positions are nudged by this fraction of a cell (irrational ratios), so a
#: column never passes exactly through a mesh edge or vertex shared by two triangles.
_COLUMN_NUDGE = (1.4142135623e-7, 1.7320508075e-7)
#: crossings gathered at once by :func:`column_tops`: bounds its memory (~0.5 GiB)
_TOPS_CHUNK = 1 << 22


def _crossings(tris: np.ndarray, xc: np.ndarray, yc: np.ndarray, i_lo, i_hi, j_lo, j_hi, *,
               detail: bool = False):
    """(col, z, area) — every crossing of a triangle with a column: the column
    ``j * len(xc) + i`` at (xc[i], yc[j]), the height there, and the triangle's
    signed projected area (above zero: it faces up). Triangle t covers the
    columns i_lo[t]..i_hi[t] by j_lo[t]..j_hi[t] (its bound's); a column on
    an edge is inside (closed test), and a vertical triangle crosses nothing.
    ``detail``: also the triangle of each crossing and its barycentric weights (N, 3)."""
    ni = len(xc)
    cnt_i, cnt_j = i_hi - i_lo + 1, j_hi - j_lo + 1
    keep = (cnt_i > 0) & (cnt_j > 0)
    empty = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    if detail:
        empty += (np.zeros(0, np.int64), np.zeros((0, 3)))
    if not keep.any():
        return empty
    t_idx = np.flatnonzero(keep)
    per = (cnt_i * cnt_j)[t_idx]
    tri = np.repeat(t_idx, per)
    local = np.arange(per.sum()) - np.repeat(np.cumsum(per) - per, per)
    ci = i_lo[tri] + local % cnt_i[tri]
    cj = j_lo[tri] + local // cnt_i[tri]
    x = xc[ci]
    y = yc[cj]
    a, b, c = tris[tri, 0], tris[tri, 1], tris[tri, 2]

    # signed areas of the sub-triangles: the point is inside when all share the sign
    def edge(p, q):
        return (q[:, 0] - p[:, 0]) * (y - p[:, 1]) - (q[:, 1] - p[:, 1]) * (x - p[:, 0])
    w0, w1, w2 = edge(b, c), edge(c, a), edge(a, b)
    area = w0 + w1 + w2
    hit = (area != 0) & (((w0 >= 0) & (w1 >= 0) & (w2 >= 0)) | ((w0 <= 0) & (w1 <= 0) & (w2 <= 0)))
    if not hit.any():
        return empty
    w0, w1, w2, area = w0[hit], w1[hit], w2[hit], area[hit]
    z = (w0 * a[hit, 2] + w1 * b[hit, 2] + w2 * c[hit, 2]) / area
    if detail:
        return cj[hit] * ni + ci[hit], z, area, tri[hit], np.stack([w0, w1, w2], axis=1) / area[:, None]
    return cj[hit] * ni + ci[hit], z, area


def columns_inside(tris: np.ndarray, xs: np.ndarray, ys: np.ndarray, heights: np.ndarray, *,
                   sealed: bool = False) -> np.ndarray:
    """(nk, nj, ni) bool — inside test of a closed mesh at points stacked in
    vertical columns: :func:`columns_winding` above zero."""
    return columns_winding(tris, xs, ys, heights, sealed=sealed) > 0


def columns_winding(tris: np.ndarray, xs: np.ndarray, ys: np.ndarray, heights: np.ndarray, *,
                    sealed: bool = False) -> np.ndarray:
    """(nk, nj, ni) int32 — winding number of a closed mesh at points stacked in vertical columns.

    tris : (T, 3, 3) float64 — the mesh's triangles in the ground frame,
        counter-clockwise seen from outside
    xs, ys : (ni,), (nj,) — column positions; heights : (nk, nj, ni) — test heights

    Every layer's test points share the grid's columns, so one vertical
    scanline per column answers them all: each triangle is rasterized onto
    the columns under it, giving the height where it crosses the column and
    whether it faces up (an exit, going up) or down (an entry). The winding
    number is the exits above a point minus the entries. Exact for triangles
    without boundary (closed, consistently wound), concave ones included, and
    it needs no acceleration structure: a deforming mesh costs the same at
    every sample.

    sealed : every edge's uses in ``tris`` cancel (a closed mesh, or an open
        one with its caps), so each column's crossings sum to zero and the
        exits above a point minus the entries equal the entries below it
        minus the exits: only the triangles that reach below the highest
        point are rasterized (a walker's feet, not its body), and the
        crossings below are counted. A triangle left out is higher than the
        point everywhere, its crossings too (an interpolated height is off
        its corners' range by a few ulps at most).
    """
    nk, nj, ni = heights.shape
    out = np.zeros((nk, nj, ni), dtype=np.int32)
    if sealed and len(tris):
        z = tris[:, :, 2]
        lo = np.minimum(np.minimum(z[:, 0], z[:, 1]), z[:, 2])
        hi = np.maximum(np.maximum(z[:, 0], z[:, 1]), z[:, 2])
        tris = tris[lo - 1e-12 * np.maximum(np.abs(lo), np.abs(hi)) <= heights.max()]
    if len(tris) == 0 or ni == 0 or nj == 0:
        return out
    du = (xs[-1] - xs[0]) / (ni - 1) if ni > 1 else 1.0
    dv = (ys[-1] - ys[0]) / (nj - 1) if nj > 1 else 1.0
    px = xs[0] + _COLUMN_NUDGE[0] * du
    py = ys[0] + _COLUMN_NUDGE[1] * dv
    ax, ay, bx, by, cx, cy = (tris[:, m, d] for m in range(3) for d in range(2))
    # elementwise min/max: numpy reduces a length-3 axis slowly
    i_lo = np.maximum(np.ceil((np.minimum(np.minimum(ax, bx), cx) - px) / du), 0).astype(np.int64)
    i_hi = np.minimum(np.floor((np.maximum(np.maximum(ax, bx), cx) - px) / du), ni - 1).astype(np.int64)
    j_lo = np.maximum(np.ceil((np.minimum(np.minimum(ay, by), cy) - py) / dv), 0).astype(np.int64)
    j_hi = np.minimum(np.floor((np.maximum(np.maximum(ay, by), cy) - py) / dv), nj - 1).astype(np.int64)
    col, z, area = _crossings(tris, px + np.arange(ni) * du, py + np.arange(nj) * dv, i_lo, i_hi, j_lo, j_hi)
    if not len(col):
        return out
    sign = np.where(area > 0, 1, -1).astype(np.int32)  # faces up: an exit going up
    # per column, the crossings as a padded table: (columns hit, most crossings)
    order = np.lexsort((z, col))
    col, z, sign = col[order], z[order], sign[order]
    cols, start, counts = np.unique(col, return_index=True, return_counts=True)
    width = int(counts.max())
    slot = np.arange(len(col)) - np.repeat(start, counts)
    row = np.repeat(np.arange(len(cols)), counts)
    Z = np.full((len(cols), width), -np.inf)
    S = np.zeros((len(cols), width), dtype=np.int32)
    Z[row, slot] = z
    S[row, slot] = sign
    h = heights.reshape(nk, nj * ni)[:, cols]  # (nk, C)
    winding = np.sum((Z[None, :, :] > h[:, :, None]) * S[None, :, :], axis=2, dtype=np.int32)
    if sealed:  # the crossings below: those above less all of them
        winding -= S.sum(axis=1)
    flat = out.reshape(nk, nj * ni)
    flat[:, cols] = winding
    return out


def _chunked_crossings(tris: np.ndarray, xs: np.ndarray, ys: np.ndarray, *, detail: bool = False):
    """:func:`_crossings` of the triangles in chunks of about ``_TOPS_CHUNK`` candidate
    crossings, in triangle order: yields (the chunk's first triangle, its crossings), so
    memory stays bounded however many triangles cover a column."""
    if not (len(tris) and len(xs) and len(ys)):
        return
    x, y = tris[:, :, 0], tris[:, :, 1]
    i_lo = np.searchsorted(xs, x.min(axis=1), side="left")
    i_hi = np.searchsorted(xs, x.max(axis=1), side="right") - 1
    j_lo = np.searchsorted(ys, y.min(axis=1), side="left")
    j_hi = np.searchsorted(ys, y.max(axis=1), side="right") - 1
    per = np.maximum(i_hi - i_lo + 1, 0) * np.maximum(j_hi - j_lo + 1, 0)
    before = np.cumsum(per) - per  # the crossing candidates of the triangles before each
    start = 0
    while start < len(tris):
        end = max(start + 1, int(np.searchsorted(before, before[start] + _TOPS_CHUNK, side="right")))
        s = slice(start, end)
        yield start, _crossings(tris[s], xs, ys, i_lo[s], i_hi[s], j_lo[s], j_hi[s], detail=detail)
        start = end


def column_tops(tris: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The highest crossing of a mesh in each column at (xs[i], ys[j]).

    tris : (T, 3, 3) float64 — the triangles; xs (ni,), ys (nj,) ascending.
    Returns heights (nj, ni) float64 and ``hit`` (nj, ni) bool; a column no
    triangle crosses has height -inf. A column's answer depends on its own
    position and the triangles alone, not on the other columns asked with it:
    a window of columns gets the very floats the whole grid gets there.
    Triangles are taken in chunks, so memory stays bounded on large grounds.
    """
    xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    ni, nj = len(xs), len(ys)
    top = np.full(nj * ni, -np.inf)
    for _, (col, z, _area) in _chunked_crossings(tris, xs, ys):
        np.maximum.at(top, col, z)  # the highest: the same whatever the order
    top = top.reshape(nj, ni)
    return top, np.isfinite(top)


def column_weights(tris: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The highest crossing of a mesh in each column at (xs[i], ys[j]), as
    :func:`column_tops` finds it, by its triangle and barycentric weights: a value
    given at the triangles' corners interpolates there (a primvar painted on the
    ground, :mod:`..shot.softness`). Returns triangle (nj, ni) int64, -1 where no
    triangle crosses, and weights (nj, ni, 3) float64; of equal heights, the later
    triangle's. A column's answer depends on its own position and the triangles alone,
    as :func:`column_tops`'s, and the triangles are taken in the same chunks, so memory
    stays bounded however many triangles cover a column."""
    xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    ni, nj = len(xs), len(ys)
    tri_of = np.full(nj * ni, -1, dtype=np.int64)
    weights = np.zeros((nj * ni, 3))
    best = np.full(nj * ni, -np.inf)
    for start, (col, z, _, tri, w) in _chunked_crossings(tris, xs, ys, detail=True):
        if len(col):
            order = np.lexsort((tri, z, col))  # of equal heights, the later triangle last
            col, z, tri, w = col[order], z[order], tri[order], w[order]
            last = np.flatnonzero(np.append(col[1:] != col[:-1], True))
            col, z, tri, w = col[last], z[last], tri[last], w[last]
            take = z >= best[col]  # a later chunk's triangle wins a tie, as a later one in a chunk
            col = col[take]
            best[col], tri_of[col], weights[col] = z[take], tri[take] + start, w[take]
    return tri_of.reshape(nj, ni), weights.reshape(nj, ni, 3)


def reaching(gv: np.ndarray, triangles: np.ndarray, top: float) -> np.ndarray:
    """The rows of ``triangles`` with a corner below ``top``, give or take a
    billionth of the highest point: every triangle that the scanline of a
    sealed mesh (:func:`columns_winding`) keeps, and a few more."""
    z = gv[:, 2]
    low = z - 1e-9 * float(np.abs(z).max()) <= top
    return np.flatnonzero(low[triangles[:, 0]] | low[triangles[:, 1]] | low[triangles[:, 2]])


def column_points(xs: np.ndarray, ys: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """(nk * nj * ni, 3) float64 — the points of columns ``xs`` x ``ys`` at ``heights`` (nk, nj, ni)."""
    nk, nj, ni = heights.shape
    pts = np.empty((nk, nj, ni, 3))
    pts[..., 0] = xs[None, None, :]
    pts[..., 1] = ys[None, :, None]
    pts[..., 2] = heights
    return pts.reshape(-1, 3)
