"""The triangles of a mesh nearest a set of points, by their centroids."""

from __future__ import annotations

import math

import numpy as np

from . import fixed
from .grid import column_bounds

#: threads pay off from about this many queries on
_THREADED = 2000
#: points of a large query whose k-th distances set its margin
_SAMPLE = 64


class CentroidIndex:
    """The centroids of a mesh's triangles, and the k nearest of them to points.

    ``local`` suits a mesh that is a new shape at every sample (a deforming
    one) and is asked near one contact: each query builds a k-d tree over the
    centroids within a margin of the points' bound only. That is the answer a
    tree over every centroid gives whenever each point's k-th distance is below
    the margin, since a centroid outside is farther than the margin from every
    point. The points farther than that are asked again of the centroids
    within their k-th distance found, which bounds the true one. Without
    ``local`` one tree over every centroid serves every query (a rigid mesh,
    for all its frames).
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, *, local: bool):
        v, t = vertices, triangles
        # by coordinate, (3, T): the same sums as the corners' (a + b + c) / 3
        self.centroids = np.stack([(v[t[:, 0], d] + v[t[:, 1], d] + v[t[:, 2], d]) / 3.0
                                   for d in range(3)])
        self.local = local
        lo, hi = column_bounds(v)
        size = hi - lo
        #: a few triangles' widths: the first margin of a local query
        self.margin = 4.0 * fixed.vector_norm(size) / math.sqrt(max(len(t), 1))
        self._tree = None

    def nearest(self, p: np.ndarray, k: int) -> np.ndarray:
        """(N, k) int64 — the k triangles whose centroids are nearest each point
        (N, 3), nearest first, equal distances in triangle order."""
        c, n = self.centroids, self.centroids.shape[1]
        workers = -1 if len(p) >= _THREADED else 1
        if not self.local:
            if self._tree is None:
                self._tree = _tree(c.T)
            d, idx = self._tree.query(p, k=k, workers=workers)
            return _nearest_first(np.asarray(d).reshape(len(p), k), np.asarray(idx).reshape(len(p), k))
        lo, hi = column_bounds(p)
        margin = self.margin
        sel = self._within(lo, hi, margin)
        tree = None
        if len(p) > _SAMPLE and len(sel) >= k:
            # a margin that most points' k nearest fit in: a sample's k-th distances
            sample = p[:: len(p) // _SAMPLE]
            tree = _tree(c[:, sel].T)
            sd, _ = tree.query(sample, k=k)
            margin = max(margin, float(np.max(sd)) * 1.25)
            wider = self._within(lo, hi, margin)
            if not np.array_equal(wider, sel):  # (usually the same centroids: the same tree)
                sel, tree = wider, None
        if len(sel) < k:
            sel, tree = np.arange(n), None
        d, idx = (tree if tree is not None else _tree(c[:, sel].T)).query(p, k=k, workers=workers)
        d, idx = np.asarray(d).reshape(len(p), k), sel[np.asarray(idx).reshape(len(p), k)]
        far = np.flatnonzero(d[:, -1] >= margin) if len(sel) < n else []
        if len(far):
            # The k-th distance found bounds the true one: every centroid that
            # can be among a far point's k nearest lies within it.
            q = p[far]
            reach = float(d[far, -1].max()) * (1 + 1e-9) + 1e-300
            flo, fhi = column_bounds(q)
            sel = self._within(flo, fhi, reach)
            fd, fidx = _tree(c[:, sel].T).query(q, k=k, workers=-1 if len(q) >= _THREADED else 1)
            d[far], idx[far] = np.asarray(fd).reshape(len(q), k), sel[np.asarray(fidx).reshape(len(q), k)]
        return _nearest_first(d, idx)

    def _within(self, lo: np.ndarray, hi: np.ndarray, margin: float) -> np.ndarray:
        """Indices of the centroids in the box [lo - margin, hi + margin]."""
        c = self.centroids
        near = np.ones(c.shape[1], dtype=bool)
        for dim in range(3):
            near &= (c[dim] >= lo[dim] - margin) & (c[dim] <= hi[dim] + margin)
        return np.flatnonzero(near)


def _tree(points: np.ndarray):
    from scipy.spatial import cKDTree  # imported on first use: 0.2 s of every start-up otherwise

    # an unbalanced tree builds twice as fast and queries as fast
    return cKDTree(points, leafsize=32, balanced_tree=False, compact_nodes=False)


def _nearest_first(d: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Each row of ``idx`` ordered by distance ``d``, equal distances by index:
    the same order whatever tree found them."""
    order = np.lexsort((idx, d), axis=-1)
    return np.take_along_axis(idx, order, axis=-1)



#: distances within this fraction of the mesh's size of the nearest are a tie
TIE = 1e-9


def nearest_candidate(d2: np.ndarray, cand: np.ndarray, size: float) -> np.ndarray:
    """(N,) int — for each row, the column of the nearest candidate triangle.

    ``d2`` (N, k) holds each point's squared distances to the triangles
    ``cand`` (N, k), given nearest centroid first (:meth:`CentroidIndex.nearest`).
    Triangles whose distance lies within ``TIE`` x ``size`` (the mesh's
    diagonal) of the nearest one are a tie, and the tie goes to the first of
    them, the one whose centroid is nearest: a point nearest an edge or a
    vertex, or a rounding error from two triangles, takes the same triangle,
    and so the same normal, whichever of them rounds nearer.
    """
    dmin = np.sqrt(np.min(d2, axis=1))
    reach = dmin + TIE * size
    return np.argmax(d2 <= (reach * reach)[:, None], axis=1)  # the first tied
