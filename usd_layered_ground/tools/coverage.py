"""How much of each grid cell a contour bake's top layer covers: the mask map's sub-cell edge.

A bake with ``outline`` ``contour`` (contract v9) moves the vertices of a hole's edge off the
grid, so a face no longer fills its own cell: near a hole's edge a cell is partly covered by
the faces kept around it. :func:`covered` gives each cell the opacity of the faces over it,
weighted by the share of the cell they cover: the stored opacity where no corner of a face
around the cell moved, and at a hole's edge a value between, the edge's sub-cell place. The
share is counted at :data:`SAMPLES` x :data:`SAMPLES` points of each cell a face with a moved
corner may reach (its own and the eight around it), each point taken by the first of the
face's two fan triangles (USD's, Hydra's and Blender's) that holds it, a point on their shared
diagonal by the second; a cell is covered once at most.
"""

from __future__ import annotations

import numpy as np

#: sample points along each side of a cell: the share is counted to 1 / SAMPLES**2 of it
SAMPLES = 16


def _inside(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, *, on_first: bool = False) -> np.ndarray:
    """(N, S) bool — samples ``p`` (N, S, 2) strictly inside the counter-clockwise triangles
    (a, b, c) (N, 2) each; with ``on_first`` a point on the side a-b counts too (the diagonal a
    face's two fan triangles share, which runs through a cell's samples on the grid)."""
    def cross(u, v):
        return (v[:, None, 0] - u[:, None, 0]) * (p[..., 1] - u[:, None, 1]) \
            - (v[:, None, 1] - u[:, None, 1]) * (p[..., 0] - u[:, None, 0])
    first = cross(a, b)
    return (first >= 0 if on_first else first > 0) & (cross(b, c) > 0) & (cross(c, a) > 0)


def covered(xy: np.ndarray, opacity: np.ndarray) -> np.ndarray:
    """(nv, nu) float64 — each cell's opacity weighted by the share of it the top layer's faces
    cover (see the module).

    xy : (nv + 1, nu + 1, 2) float64 — the top layer's vertices, in cells from the grid's
        corner (vertex (j, i) on the grid is at (i, j))
    opacity : (nv, nu) float64 — each face's opacity
    """
    nv, nu = opacity.shape
    jj, ii = np.mgrid[0:nv + 1, 0:nu + 1]
    moved = (xy[..., 0] != ii) | (xy[..., 1] != jj)
    around = moved[:-1, :-1] | moved[:-1, 1:] | moved[1:, 1:] | moved[1:, :-1]
    out = np.where(around, 0.0, opacity)
    fj, fi = np.nonzero(around & (opacity > 0))
    if not len(fj):
        return out
    s = (np.arange(SAMPLES) + 0.5) / SAMPLES
    sy, sx = np.meshgrid(s, s, indexing="ij")
    local = np.stack([sx.ravel(), sy.ravel()], axis=1)  # (S, 2) in a cell
    corners = [xy[fj, fi], xy[fj, fi + 1], xy[fj + 1, fi + 1], xy[fj + 1, fi]]  # counter-clockwise
    share = np.zeros_like(out)
    for dj in (-1, 0, 1):
        for di in (-1, 0, 1):
            cj, ci = fj + dj, fi + di
            ok = (cj >= 0) & (cj < nv) & (ci >= 0) & (ci < nu)
            at = np.flatnonzero(ok)
            if not len(at):
                continue
            p = local[None, :, :] + np.stack([ci[at], cj[at]], axis=1)[:, None, :].astype(np.float64)
            c0, c1, c2, c3 = (q[at] for q in corners)
            first = _inside(p, c0, c1, c2)
            hit = first | _inside(p, c0, c2, c3, on_first=True)
            np.add.at(share, (cj[at], ci[at]), hit.mean(axis=1) * opacity[fj[at], fi[at]])
    return out + np.minimum(share, 1.0)
