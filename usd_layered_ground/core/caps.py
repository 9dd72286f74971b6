"""Open meshes closed by caps, and their inside test at points in vertical columns.

An open or badly wound mesh has no inside of its own: its generalized winding
number says how far a point is wrapped. :func:`cap_boundary` closes each of its
boundary loops (:class:`~.mesh.Boundary`) by a fan of triangles from the loop's
apex, so the scanline (:mod:`.scanline`) counts the winding number of mesh and
caps exactly; :func:`cap_bound` bounds what a cap adds at a distance, so the
caps are summed exactly (libigl's winding numbers) only where they could change
the answer. :func:`open_columns_inside` is the whole test, as
:func:`~.collision.collide` asks it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import fixed
from .mesh import Boundary, soup_winding_numbers
from .scanline import column_points, columns_winding, reaching


class Caps(NamedTuple):
    """Answer of :func:`cap_boundary`: the triangles that close a mesh."""

    tris: np.ndarray  #: (B, 3, 3) float64 — one triangle per boundary edge
    apex: np.ndarray  #: (L, 3) float64 — each loop's apex: the mean of its vertices
    radius: np.ndarray  #: (L,) float64 — the loop's farthest vertex from its apex
    area: np.ndarray  #: (L,) float64 — the area of the loop's cap


def cap_boundary(vertices: np.ndarray, boundary: Boundary) -> Caps:
    """A fan of triangles over each boundary loop, from the loop's apex.

    The triangle of a boundary edge (u, v) is (v, u, apex): it cancels the
    edge, and its two other edges cancel between neighbours of the loop. The
    mesh and its caps together have no boundary, so along any ray the signed
    count of their crossings is their winding number, an integer; the mesh's
    own winding number is that count minus the caps'.
    """
    e, loop = boundary.edges, boundary.loops
    if boundary.count == 0:  # every edge's uses cancel (a non-manifold, closed mesh)
        return Caps(np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    start = np.take(vertices, e[:, 0], axis=0)
    # the edges come loop after loop: each loop's sums are one reduceat
    first = np.searchsorted(loop, np.arange(boundary.count))
    apex = np.add.reduceat(start, first, axis=0) / np.diff(np.append(first, len(e)))[:, None]
    tris = np.empty((len(e), 3, 3))
    tris[:, 0] = np.take(vertices, e[:, 1], axis=0)
    tris[:, 1] = start
    tris[:, 2] = apex[loop]
    d = start - tris[:, 2]
    radius = np.sqrt(np.maximum.reduceat(fixed.dot(d, d), first))
    u, w = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    cx = u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1]
    cy = u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2]
    cz = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]
    area = 0.5 * np.add.reduceat(np.sqrt(cx * cx + cy * cy + cz * cz), first)
    return Caps(tris, apex, radius, area)


def cap_bound(caps: Caps, n, d) -> np.ndarray:
    """The most loop ``n``'s cap (or each loop's, n a slice) adds to the
    winding number at distance ``d`` from its apex: its area over 4 pi times
    the squared distance beyond its radius (a face's solid angle is at most
    its area over its squared distance), inf within it."""
    gap = np.asarray(d, dtype=np.float64) - caps.radius[n]
    return np.where(gap > 0, caps.area[n] / (4 * math.pi * np.maximum(gap, 1e-150) ** 2),
                    np.where(caps.area[n] > 0, np.inf, 0.0))


#: At a point where the caps are not summed, they add less than this to the
#: winding number all together, so the scanline's integer decides there.
_CAP_SLACK = 0.4


def open_columns_inside(shape, gv: np.ndarray, to_local: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                        heights: np.ndarray) -> np.ndarray:
    """Inside test of an open or badly wound mesh at points in vertical columns:
    its exact winding number above one half.

    ``shape`` is the :class:`~.shapes.MeshShape`, ``gv`` (V, 3) its points in the
    ground frame and ``to_local`` (4, 4) the ground-to-local transform of its pose.
    The winding number is the mesh's as posed in the ground frame, its sign
    turned by a mirroring pose: under rotations, translations and uniform
    scales it is the local frame's, which :meth:`~.shapes.MeshShape.contains` takes,
    and under any pose it depends only on where the mesh is, not on how its
    points and transform share the pose (solid angles, so an open mesh's
    winding numbers near its holes, change under a non-uniform scale).

    The mesh is closed by a fan of caps over each boundary loop
    (:func:`cap_boundary`). The scanline of
    :func:`~.scanline.columns_winding` counts the winding number of mesh and caps, an
    integer; the mesh's is that minus the caps'. A cap seen from a point adds
    at most its area over 4 pi times the squared distance to its nearest
    point (:func:`cap_bound`), so each loop's
    cap is summed exactly only at the points near it (:func:`_near_caps`),
    where it could add more than its share of ``_CAP_SLACK``. Where the sum
    is nearer than ``_CAP_SLACK`` to one half and the bound of the caps left
    out does not settle it, every cap is summed. A point where every cap
    together adds less than ``_SETTLED`` (:func:`_settled`) is answered by
    the integer alone, as any of those sums would answer it. Points outside
    the shape's local bound are outside, as in :meth:`~.shapes.MeshShape.contains`.
    """
    loops = shape.boundary
    caps = cap_boundary(gv, loops)
    low = shape.triangles[reaching(gv, shape.triangles, float(heights.max()))]
    nt = len(low)
    tris = np.empty((nt + len(caps.tris), 3, 3))
    np.take(gv, low, axis=0, out=tris[:nt], mode="clip")  # 'raise' would buffer
    tris[nt:] = caps.tris
    sign = -1 if fixed.det3(to_local[:3, :3]) < 0 else 1  # a mirroring pose turns winding numbers
    whole = sign * columns_winding(tris, xs, ys, heights, sealed=True).reshape(-1)
    winding = whole.astype(np.float64)
    pts = column_points(xs, ys, heights)
    near = _near_caps(caps, xs, ys, heights)
    if any(len(idx) for idx in near):
        keep = np.zeros(len(pts), dtype=bool)
        for idx in near:
            keep[idx] = True
        keep[_settled(caps, loops, pts, np.flatnonzero(keep))] = False
        near = [idx[keep[idx]] for idx in near]
    for n, idx in enumerate(near):
        if len(idx):
            winding[idx] -= sign * soup_winding_numbers(pts[idx], caps.tris[loops.loop_edges(n)])
    unsure = np.flatnonzero(np.abs(winding - 0.5) <= _CAP_SLACK)
    if len(unsure):
        left = np.zeros(len(winding))  # the bound of the caps left out
        for n, idx in enumerate(near):
            out = np.ones(len(winding), dtype=bool)
            out[idx] = False
            out = unsure[out[unsure]]
            left[out] += cap_bound(caps, n, fixed.norm(pts[out] - caps.apex[n]))
        unsure = unsure[np.abs(winding[unsure] - 0.5) <= left[unsure]]
        if len(unsure):
            winding[unsure] = whole[unsure] - sign * soup_winding_numbers(pts[unsure], caps.tris)
    inside = winding > 0.5
    hit = np.flatnonzero(inside)
    lo, hi = shape.bounds()
    local = fixed.affine(pts[hit], to_local)
    inside[hit] = np.all((local >= lo) & (local <= hi), axis=1)
    return inside.reshape(heights.shape)


#: Where the caps together add less than this (in magnitude) to the winding
#: number, the scanline's integer, at least one half away, decides: so would
#: any sum of the caps, whatever its rounding.
_SETTLED = 0.45


def _settled(caps: Caps, loops, pts: np.ndarray, idx: np.ndarray, *, reach: np.ndarray | None = None) -> np.ndarray:
    """The points ``pts[idx]`` where all the caps together add less than
    ``_SETTLED`` to the winding number: each cap at most its area over 4 pi
    times the squared distance to its nearest point, here bounded below by
    the distances to its loop's box and to its ball (:func:`cap_bound`). The
    caps far from all those points add their most over the points' box.
    ``reach`` (len(pts),): each point stands for the ball of that radius about
    it (a segment, by its middle and half its length), settled everywhere in it."""
    first = np.searchsorted(loops.loops, np.arange(loops.count))
    lo = np.minimum.reduceat(caps.tris[:, 1], first)  # each loop's vertices (its apex is their mean)
    hi = np.maximum.reduceat(caps.tris[:, 1], first)
    q = pts[idx]
    r = None if reach is None else reach[idx]
    q_lo, q_hi = (q.min(axis=0), q.max(axis=0)) if r is None else (q.min(axis=0) - r.max(), q.max(axis=0) + r.max())
    gap = np.maximum(np.maximum(lo - q_hi, q_lo - hi), 0)
    most = _cap_most(caps.area, fixed.norm(gap))
    far = most < 0.01 / len(most)
    total = np.full(len(idx), float(most[far].sum()))
    qx, qy, qz = (np.ascontiguousarray(q[:, k]) for k in range(3))
    for n in np.flatnonzero(~far).tolist():
        (lx, ly, lz), (hx, hy, hz), (ax, ay, az) = lo[n].tolist(), hi[n].tolist(), caps.apex[n].tolist()
        gx, gy, gz = (np.maximum(np.maximum(a - c, c - b), 0) for a, b, c in ((lx, hx, qx), (ly, hy, qy), (lz, hz, qz)))
        box = np.sqrt(gx * gx + gy * gy + gz * gz)
        ball = np.sqrt((qx - ax) ** 2 + (qy - ay) ** 2 + (qz - az) ** 2) - float(caps.radius[n])
        near = np.maximum(box, ball) if r is None else np.maximum(box, ball) - r
        total += _cap_most(caps.area[n], near)
    return idx[total < _SETTLED]


def _cap_most(area, d):
    """The most a cap of ``area`` adds to the winding number at distance ``d`` from it."""
    return np.where(d > 0, area / (4 * math.pi * np.maximum(d, 1e-150) ** 2), np.where(area > 0, np.inf, 0.0))


def _near_caps(caps: Caps, xs: np.ndarray, ys: np.ndarray, heights: np.ndarray) -> list[np.ndarray]:
    """For each loop, the flat indices of the column points (nk, nj, ni) where
    its cap may add its share of ``_CAP_SLACK`` or more to the winding number.

    The loops far from every point (whose bounds over the points' box add up
    to a quarter of the slack at most) take that much and are never summed;
    the others share the rest equally, and each is near within its radius and
    then ``sqrt(area / (4 pi share))`` of its apex.
    """
    nk, nj, ni = heights.shape
    reach = _cap_reach(caps, np.array([xs[0], ys[0], heights.min()]), np.array([xs[-1], ys[-1], heights.max()]))
    ax, ay = caps.apex[:, 0], caps.apex[:, 1]
    i = np.searchsorted(xs, np.concatenate([ax - reach, ax + reach])).reshape(2, -1).T.tolist()
    j = np.searchsorted(ys, np.concatenate([ay - reach, ay + reach])).reshape(2, -1).T.tolist()
    out = []
    for (cx, cy, cz), r, (i0, i1), (j0, j1) in zip(caps.apex.tolist(), reach.tolist(), i, j):
        if r < 0 or i0 == i1 or j0 == j1:
            out.append(np.zeros(0, dtype=np.int64))
            continue
        dx, dy = xs[i0:i1] - cx, ys[j0:j1] - cy
        dz = heights[:, j0:j1, i0:i1] - cz
        k, j, i = np.nonzero(dz * dz + (dy * dy)[:, None] + (dx * dx)[None, :] < r * r)
        out.append((k * nj + j + j0) * ni + i + i0)
    return out


def near_cap_points(caps: Caps, pts: np.ndarray) -> list[np.ndarray]:
    """For each loop, the indices of the points ``pts`` (N, 3) where its cap may add its share of
    ``_CAP_SLACK`` or more to the winding number: :func:`_near_caps` for points anywhere (the
    loops far from all of them take a quarter of the slack at most and are never summed)."""
    reach = _cap_reach(caps, pts.min(axis=0), pts.max(axis=0))
    out = []
    for apex, r in zip(caps.apex, reach.tolist()):
        if r < 0:
            out.append(np.zeros(0, dtype=np.int64))
            continue
        d = pts - apex
        out.append(np.flatnonzero(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2] < r * r))
    return out


def _cap_reach(caps: Caps, box_lo: np.ndarray, box_hi: np.ndarray) -> np.ndarray:
    """(L,) float64 — how far from its apex each loop's cap may add its share of ``_CAP_SLACK``
    to the winding number at points in the box ``box_lo``-``box_hi``; -1 for the loops far from
    the whole box (their bounds add up to a quarter of the slack at most: never summed)."""
    reach = fixed.norm(caps.apex - np.clip(caps.apex, box_lo, box_hi))
    most = cap_bound(caps, slice(None), reach)
    order = np.argsort(most, kind="stable")
    far = order[:int(np.searchsorted(np.cumsum(most[order]), 0.25 * _CAP_SLACK, side="right"))]
    share = (_CAP_SLACK - float(most[far].sum())) / max(1, len(caps.apex) - len(far))
    reach = caps.radius + np.sqrt(caps.area / (4 * math.pi * share))
    reach[far] = -1.0
    return reach
