"""The mesh of a refined top-layer tile (contract v6; :mod:`.refine` computes its heights).

A tile of fh x fw carving-grid faces refined by f has the vertices of the f-times-finer
lattice over it, row by row, less those on a *coarse* side that are not carving-grid
vertices. A side is *fine* when the neighbour across it is refined too (both then hold
every fine vertex of the seam), else coarse (the neighbour holds the carving grid's
vertices only). ``sides`` is a bit mask of the fine sides: :data:`BOTTOM` (ground -y, the
lattice's row 0), :data:`RIGHT`, :data:`TOP`, :data:`LEFT`.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

#: The factors ``refine`` allows (1: off). Powers of two, so a fine vertex on the carving
#: grid has exactly the carving grid's coordinate (m * f / f == m in floating point).
FACTORS = (1, 2, 4)
#: The sides of a tile, as bits of ``sides``.
BOTTOM, RIGHT, TOP, LEFT = 1, 2, 4, 8


class Topology(NamedTuple):
    """A refined tile's mesh (:func:`refined_topology`)."""

    index: np.ndarray  #: (f fh + 1, f fw + 1) int64 — each lattice vertex's point index, -1 left out
    counts: np.ndarray  #: (faces,) int32 — faceVertexCounts
    indices: np.ndarray  #: (sum(counts),) int32 — faceVertexIndices, counter-clockwise from above
    parents: np.ndarray  #: (faces,) int64 — the carving-grid face (j * fw + i) each face lies in
    coarse: np.ndarray  #: (fh + 1, fw + 1) int64 — the point index of each carving-grid vertex
    first_child: np.ndarray  #: (fh * fw,) int64 — one face of each carving-grid face
    f: int
    sides: int

    @property
    def points(self) -> int:
        return int(self.index.max()) + 1


def _ranges(fh: int, fw: int, f: int, sides: int) -> tuple[int, int, int, int]:
    """(jlo, jhi, ilo, ihi): the lattice rows and columns the fine quads span (half-open)."""
    Fv, Fu = f * fh, f * fw
    return (0 if sides & BOTTOM else 1, Fv if sides & TOP else Fv - 1,
            0 if sides & LEFT else 1, Fu if sides & RIGHT else Fu - 1)


@lru_cache(maxsize=256)
def refined_topology(fh: int, fw: int, f: int, sides: int = 0) -> Topology:
    """The contract's refined tile of fh x fw carving-grid faces at factor f (fh, fw >= 2),
    with the fine ``sides`` (bits).

    Faces: first the fine quads, row by row, that touch no coarse side; then one polygon
    per carving-grid edge of each coarse side, bottom edges by x, right by y, top by x,
    left by y: the edge's two vertices and the fine vertices of the first inner row or
    column along it (f + 3 vertices at most; where two coarse sides meet, their corner
    polygons share the diagonal to the inner corner). No vertex lies on a coarse side
    but the carving grid's, so an unrefined neighbour's edge meets exactly its vertices.
    """
    Fv, Fu = f * fh, f * fw
    J, I = np.meshgrid(np.arange(Fv + 1), np.arange(Fu + 1), indexing="ij")
    keep = ~((J == 0) | (J == Fv) | (I == 0) | (I == Fu)) | ((J % f == 0) & (I % f == 0))
    keep |= ((J == 0) & bool(sides & BOTTOM)) | ((I == Fu) & bool(sides & RIGHT)) | \
        ((J == Fv) & bool(sides & TOP)) | ((I == 0) & bool(sides & LEFT))
    index = np.full(J.shape, -1, dtype=np.int64)
    index[keep] = np.arange(int(keep.sum()))
    jlo, jhi, ilo, ihi = _ranges(fh, fw, f, sides)
    jj, ii = np.meshgrid(np.arange(jlo, jhi), np.arange(ilo, ihi), indexing="ij")
    quads = np.stack([index[jj, ii], index[jj, ii + 1], index[jj + 1, ii + 1], index[jj + 1, ii]], -1)
    polys, parents = [], []
    if not sides & BOTTOM:  # +x along the border, back along the inner row
        for a in range(fw):
            lo, hi = max(a * f, ilo), min((a + 1) * f, ihi)
            polys.append([index[0, a * f], index[0, (a + 1) * f]] + [index[1, i] for i in range(hi, lo - 1, -1)])
            parents.append(a)
    if not sides & RIGHT:
        for b in range(fh):
            lo, hi = max(b * f, jlo), min((b + 1) * f, jhi)
            polys.append([index[b * f, Fu], index[(b + 1) * f, Fu]] + [index[j, Fu - 1] for j in range(hi, lo - 1, -1)])
            parents.append(b * fw + fw - 1)
    if not sides & TOP:
        for a in range(fw):
            lo, hi = max(a * f, ilo), min((a + 1) * f, ihi)
            polys.append([index[Fv, (a + 1) * f], index[Fv, a * f]] + [index[Fv - 1, i] for i in range(lo, hi + 1)])
            parents.append((fh - 1) * fw + a)
    if not sides & LEFT:
        for b in range(fh):
            lo, hi = max(b * f, jlo), min((b + 1) * f, jhi)
            polys.append([index[(b + 1) * f, 0], index[b * f, 0]] + [index[j, 1] for j in range(lo, hi + 1)])
            parents.append(b * fw)
    counts = np.concatenate([np.full(len(jj.ravel()), 4), [len(p) for p in polys]]).astype(np.int32)
    indices = np.concatenate([quads.ravel()] + [np.asarray(p) for p in polys]).astype(np.int32)
    parents = np.concatenate([((jj // f) * fw + ii // f).ravel(), parents]).astype(np.int64)
    _, first = np.unique(parents, return_index=True)
    return Topology(index, counts, indices, parents, index[::f, ::f].copy(), first.astype(np.int64), f, sides)


@lru_cache(maxsize=1024)
def _sizes(fh: int, fw: int, f: int, sides: int) -> tuple[int, int, int]:
    """(points, faces, indices) of :func:`refined_topology`, without building it."""
    Fv, Fu = f * fh, f * fw
    jlo, jhi, ilo, ihi = _ranges(fh, fw, f, sides)
    points = (Fv + 1) * (Fu + 1) - sum((f - 1) * n for bit, n in ((BOTTOM, fw), (RIGHT, fh), (TOP, fw), (LEFT, fh))
                                       if not sides & bit)
    faces, indices = (jhi - jlo) * (ihi - ilo), 4 * (jhi - jlo) * (ihi - ilo)
    for bit, n, lo_, hi_ in ((BOTTOM, fw, ilo, ihi), (RIGHT, fh, jlo, jhi), (TOP, fw, ilo, ihi), (LEFT, fh, jlo, jhi)):
        if not sides & bit:
            faces += n
            indices += sum(3 + min((a + 1) * f, hi_) - max(a * f, lo_) for a in range(n))
    return points, faces, indices


def candidates(fh: int, fw: int):
    """Every (f, sides) a refined tile of fh x fw faces may have (none below 2 x 2 faces)."""
    return [(f, s) for f in FACTORS[1:] for s in range(16)] if fh >= 2 and fw >= 2 else []


def is_refined_count(count: int, fh: int, fw: int, *, faces: bool) -> bool:
    """Whether ``count`` points (or faces) is some refined tile's of fh x fw faces."""
    return any(_sizes(fh, fw, f, s)[1 if faces else 0] == count for f, s in candidates(fh, fw))


def identify(fh: int, fw: int, indices) -> Topology | None:
    """The refined tile of fh x fw faces whose faceVertexIndices are ``indices``, or None."""
    if indices is None:
        return None
    idx = np.asarray(indices)
    for f, s in candidates(fh, fw):
        if _sizes(fh, fw, f, s)[2] == len(idx):
            topo = refined_topology(fh, fw, f, s)
            if np.array_equal(topo.indices, idx):
                return topo
    return None


def coarse_of(values: np.ndarray, fh: int, fw: int, *, faces: bool, indices) -> np.ndarray:
    """The carving grid's values of a refined tile's per-point (or per-face) ``values``,
    (N, ...) in the contract's order, its mesh told by its faceVertexIndices ``indices``:
    each carving-grid vertex's own (a face's: one of its faces', which all hold its
    value). ``values`` themselves when they are no refined tile's."""
    topo = identify(fh, fw, indices)
    if topo is None or len(values) != (len(topo.counts) if faces else topo.points):
        return values
    return values[topo.first_child] if faces else values[topo.coarse.ravel()]


def lattice_heights(heights: np.ndarray, topo: Topology) -> np.ndarray:
    """(f fh + 1, f fw + 1) float64 — a refined tile's surface on its whole fine lattice,
    from its points' heights (N,): a coarse side's left-out vertices on the straight edge
    between the carving-grid vertices beside them."""
    f, keep = topo.f, topo.index >= 0
    out = np.zeros(topo.index.shape)
    out[keep] = np.asarray(heights, dtype=np.float64)[topo.index[keep]]
    u = np.arange(f) / f
    for bit, line in ((BOTTOM, out[0]), (TOP, out[-1]), (LEFT, out[:, 0]), (RIGHT, out[:, -1])):
        if not topo.sides & bit:
            a, b = line[:-1:f], line[f::f]
            line[:-1] = (a[:, None] + u * (b - a)[:, None]).ravel()
    return out
