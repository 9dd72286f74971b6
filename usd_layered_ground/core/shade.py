"""Rim normals that shade (``outline`` ``contour``): a rim normal blended toward its faces until
it faces none of them away.

A rim normal of thesis III.2.3 is the inverse of the collider's outward normal at its point
closest to the vertex (:mod:`.rim`): near a collider's underside it may point down, away from
the uncarved faces around the vertex, which then shade black from a close camera. Each such
normal n is blended toward m, the mean of the unit normals f_i of the vertex's uncarved
faces (normalised): n' = normalize(n + t m) with the least t >= 0 that makes every
dot(n', f_i) >= 0. Normalising keeps each dot's sign, so every face bounds t: from below,
t >= -dot(n, f_i) / dot(m, f_i) where dot(m, f_i) > 0, and from above, t <= dot(n, f_i) /
-dot(m, f_i) where dot(m, f_i) < 0 (the blend must not turn it away); t is the least the
lower bounds allow. Where no t meets them all (a fold: a face m itself faces away from, or
bounds that cross), the vertex keeps, of n and m, the one whose worst face it faces least away.
A normal that faces every face already is kept, bit for bit. Every
product is taken in a fixed order, without BLAS (:mod:`.fixed`).
"""

from __future__ import annotations

import numpy as np

from .state import GroundState

#: what a blended normal's dot with each of its faces is made at least, before normalising (1 + t
#: at most 3 on a grid's faces): far above the rounding of the float32 normals a bake writes
MARGIN = 3e-5
#: the four faces around a vertex: (row, column) offsets of their first corner
_AROUND = ((-1, -1), (-1, 0), (0, -1), (0, 0))


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of (..., 3) arrays, x + y + z in that order."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt(_dot(v, v))[..., None]


def shaded(normals: np.ndarray, faces: np.ndarray, present: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """The rim normals (N, 3) blended toward their faces (see the module).

    faces : (N, F, 3) unit normals of the faces around each vertex (F up to 4 on the grid)
    present : (N, F) bool — the faces that are there and uncarved; a vertex with none keeps
        its normal
    margin : the blend makes each dot(n + t m, f_i) at least this (before normalising), so the
        float32 normal a bake writes still faces its faces (:data:`MARGIN`)
    """
    n = np.asarray(normals, dtype=np.float64)
    f = np.asarray(faces, dtype=np.float64)
    d = _dot(n[:, None, :], f)  # (N, F)
    away = present & (d < 0)
    out = n.copy()
    need = away.any(axis=1)
    if not need.any():
        return out
    fs, ps, ds, aw = f[need], present[need], d[need], away[need]
    total = np.zeros((len(fs), 3))
    for k in range(fs.shape[1]):  # (a fixed order: face by face)
        total += np.where(ps[:, k, None], fs[:, k], 0.0)
    m = _unit(total)
    dm = _dot(m[:, None, :], fs)  # (n, F)
    # each present face bounds t: from below where m turns toward it (dm > 0), from above where
    # m turns away from it (dm < 0: the blend must stop before it faces it away)
    lower = np.where(ps & (dm > 0), (margin - ds) / np.where(dm > 0, dm, 1.0), 0.0).max(axis=1).clip(min=0.0)
    upper = np.where(ps & (dm < 0), (ds - margin) / np.where(dm < 0, -dm, 1.0), np.inf).min(axis=1)
    fold = (aw & (dm <= 0)).any(axis=1) | (lower > upper)  # no t meets every face
    blended = _unit(n[need] + lower[:, None] * m)
    # a fold keeps, of the normal and the mean, the one whose worst face is faced least away
    worst_n = np.where(ps, ds, np.inf).min(axis=1)
    worst_m = np.where(ps, dm, np.inf).min(axis=1)
    kept = np.where((worst_m > worst_n)[:, None], m, n[need])
    out[need] = np.where(fold[:, None], kept, blended)
    return out


def face_normals(state: GroundState, layer: np.ndarray, vj: np.ndarray, vi: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The unit normals (N, 4, 3) of the four faces around each vertex ``(layer, vj, vi)`` as
    the layer is written (its vertices where :mod:`.outline` moved them; the top layer's
    displaced), and (N, 4) bool: the faces that are there and uncarved. A face's normal is
    the cross product of its diagonals."""
    g = state.grid
    n = len(vj)
    # the 3 x 3 vertices around each: rows and columns vj - 1 .. vj + 1 (clipped: a face off the
    # grid is not present, whatever its corners)
    dj, di = np.meshgrid(np.arange(-1, 2), np.arange(-1, 2), indexing="ij")
    cj = np.clip(vj[:, None] + dj.ravel()[None], 0, g.nv)
    ci = np.clip(vi[:, None] + di.ravel()[None], 0, g.nu)
    ck = np.repeat(layer[:, None], 9, axis=1)
    p = np.empty((n, 9, 3))
    p[..., 0] = g.vertex_x[ci]
    p[..., 1] = g.vertex_y[cj]
    p[..., 2] = state.rest[cj, ci] - ck * g.spacing
    top = ck == 0
    p[..., 2] += np.where(top, state.displacement[cj, ci], 0.0)
    if state.outline is not None:
        p[..., :2] += state.outline.get(ck.ravel(), cj.ravel(), ci.ravel())[:, :2].reshape(n, 9, 2)
    out = np.zeros((n, 4, 3))
    present = np.zeros((n, 4), dtype=bool)
    for f, (fj, fi) in enumerate(_AROUND):
        j, i = vj + fj, vi + fi
        ok = (j >= 0) & (j < g.nv) & (i >= 0) & (i < g.nu)
        present[:, f] = ok & (state.opacity[layer, np.clip(j, 0, g.nv - 1), np.clip(i, 0, g.nu - 1)] > 0)
        c0 = (fj + 1) * 3 + (fi + 1)  # the face's corner (j, i) among the 3 x 3; (j + 1, i + 1) is c0 + 4
        a, b = p[:, c0 + 4] - p[:, c0], p[:, c0 + 3] - p[:, c0 + 1]
        c = np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                      a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)
        out[:, f] = c / np.maximum(np.sqrt(_dot(c, c)), 1e-300)[:, None]
    return out, present


def rim_shaded(state: GroundState, layer: np.ndarray, vj: np.ndarray, vi: np.ndarray,
               normals: np.ndarray) -> np.ndarray:
    """The rim normals (N, 3) of vertices ``(layer, vj, vi)`` blended by :func:`shaded` toward
    the faces around them (:func:`face_normals`)."""
    faces, present = face_normals(state, layer, vj, vi)
    return shaded(normals, faces, present, MARGIN)


def shade_top(state: GroundState, vwin: tuple[int, int, int, int]) -> int:
    """Blend every top-layer normal over the vertex window ``vwin`` that faces an uncarved face
    around it away (:func:`shaded`): after the frame's rises, a rim normal set at an earlier
    frame, or one the displaced surface's own differences give on a sharp crest, may. The
    others are kept bit for bit. Returns the vertices changed. The faces' normals are those of
    :func:`face_normals`, made once for the faces of the window and the ring around it."""
    g = state.grid
    j0, j1, i0, i1 = vwin
    a0, a1, b0, b1 = max(j0 - 1, 0), min(j1 + 1, g.nv + 1), max(i0 - 1, 0), min(i1 + 1, g.nu + 1)
    vj, vi = np.mgrid[a0:a1, b0:b1]
    p = np.empty(vj.shape + (3,))
    p[..., 0] = g.vertex_x[vi]
    p[..., 1] = g.vertex_y[vj]
    p[..., 2] = state.rest[a0:a1, b0:b1] + state.displacement[a0:a1, b0:b1]
    if state.outline is not None:
        p[..., :2] += state.outline.get(np.zeros(vj.size, dtype=np.int64), vj.ravel(), vi.ravel())[:, :2].reshape(
            vj.shape + (2,))
    a, b = p[1:, 1:] - p[:-1, :-1], p[1:, :-1] - p[:-1, 1:]  # each face's diagonals
    c = np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                  a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)
    f = c / np.maximum(np.sqrt(_dot(c, c)), 1e-300)[..., None]  # faces a0 .. a1 - 1 by b0 .. b1 - 1
    drawn = state.opacity[0, a0:a1 - 1, b0:b1 - 1] > 0
    # the window's vertices and their four faces (off the grid: not there)
    wj, wi = np.mgrid[j0:j1, i0:i1]
    wj, wi = wj.ravel(), wi.ravel()
    faces = np.zeros((len(wj), 4, 3))
    present = np.zeros((len(wj), 4), dtype=bool)
    for n, (dj, di) in enumerate(_AROUND):
        fj, fi = wj + dj - a0, wi + di - b0
        ok = (fj >= 0) & (fj < a1 - a0 - 1) & (fi >= 0) & (fi < b1 - b0 - 1)
        fj, fi = np.clip(fj, 0, a1 - a0 - 2), np.clip(fi, 0, b1 - b0 - 2)
        faces[:, n] = f[fj, fi]
        present[:, n] = ok & drawn[fj, fi]
    n = state.normals_at(0, wj, wi).astype(np.float64)
    away = (present & (_dot(n[:, None, :], faces) < 0)).any(axis=1)
    if not away.any():
        return 0
    at = np.flatnonzero(away)
    return state.set_normals(0, wj[at], wi[at], shaded(n[at], faces[at], present[at], MARGIN))
