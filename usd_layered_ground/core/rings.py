"""Rings around a contact region, and the adaptive box filter (thesis III.2.4,
III.2.5, IV.5.3).

All arrays are vertex windows ``(nj, ni)`` of the top layer. Names: ``heights``
is one value per vertex; ``ring_heights`` and ``filter_sizes`` are one value
per ring, 1..R.
"""

from __future__ import annotations

import numpy as np


def grid_rings(contact: np.ndarray, count: int) -> np.ndarray:
    """(nj, ni) int16 — ring index of each vertex, grown as Maya's grow selection.

    contact : (nj, ni) bool — the collision vertex set

    Ring r holds the vertices first reached by the r-th growth: on a quad grid
    a vertex's neighbours are the vertices sharing a face with it, so ring r is
    the set at chessboard distance r. 0 marks the contact set itself, -1 the
    vertices beyond ring ``count``.
    """
    from scipy import ndimage  # (on first use: importing SciPy is 0.3 s of a start-up)
    if count < 0:
        raise ValueError(f"ring count must be >= 0, got {count}")
    if not contact.any():
        return np.full(contact.shape, -1, dtype=np.int16)
    d = ndimage.distance_transform_cdt(~contact, metric="chessboard")
    out = d.astype(np.int16)
    out[d > count] = -1
    return out


def euclidean_distance(contact: np.ndarray, du: float, dv: float, cell: float) -> np.ndarray:
    """(nj, ni) float64 — exact distance to the contact set, in cells."""
    from scipy import ndimage  # (on first use: importing SciPy is 0.3 s of a start-up)
    if not contact.any():
        return np.full(contact.shape, np.inf)
    return ndimage.distance_transform_edt(~contact, sampling=(dv, du)) / cell


def ring_lift(rings_or_distance: np.ndarray, ring_heights: np.ndarray, *, euclidean: bool) -> np.ndarray:
    """(nj, ni) float64 — translation height of each vertex from its ring.

    rings_or_distance : (nj, ni) — ring index per vertex (:func:`grid_rings`),
        or distance to the contact set in cells (:func:`euclidean_distance`)
    ring_heights : (R,) — the translation height of rings 1..R

    Grid rings take their ring's height. Euclidean distances interpolate the
    ring heights linearly between ring centres (ring r sits at distance r) and fall
    to 0 at distance R + 1; the contact set itself gets 0.
    """
    ring_heights = np.asarray(ring_heights, dtype=np.float64)
    R = len(ring_heights)
    if R == 0:
        return np.zeros(rings_or_distance.shape)
    if not euclidean:
        r = rings_or_distance
        lut = np.concatenate([[0.0], ring_heights, [0.0]])  # index 0: contact; R + 1: beyond
        idx = np.where(r < 0, R + 1, r)
        return lut[idx]
    d = rings_or_distance
    xs = np.arange(0, R + 2, dtype=np.float64)
    ys = np.concatenate([[ring_heights[0]], ring_heights, [0.0]])
    out = np.interp(np.minimum(d, R + 1), xs, ys)
    out[d <= 0] = 0.0
    out[~np.isfinite(d)] = 0.0
    return out


def box_means(heights: np.ndarray, half_widths: np.ndarray) -> np.ndarray:
    """(nj, ni) float64 — mean of the (2 s + 1)^2 box around each vertex.

    heights : (nj, ni) float — height per vertex
    half_widths : (nj, ni) int — box half-width s per vertex; 0 leaves the vertex as it is

    One summed-area table in float64 answers every box in O(1), whatever its
    size (float32 tables lose precision on large heights). Boxes are clipped at
    the window's border and averaged over the vertices they hold.
    """
    v = np.asarray(heights, dtype=np.float64)
    nj, ni = v.shape
    sat = np.zeros((nj + 1, ni + 1))
    sat[1:, 1:] = v.cumsum(0).cumsum(1)
    s = np.asarray(half_widths)
    jj, ii = np.nonzero(s > 0)
    out = v.copy()
    if len(jj) == 0:
        return out
    ss = s[jj, ii]
    j0, j1 = np.maximum(jj - ss, 0), np.minimum(jj + ss + 1, nj)
    i0, i1 = np.maximum(ii - ss, 0), np.minimum(ii + ss + 1, ni)
    total = sat[j1, i1] - sat[j0, i1] - sat[j1, i0] + sat[j0, i0]
    out[jj, ii] = total / ((j1 - j0) * (i1 - i0))
    return out


def adaptive_filter(heights: np.ndarray, rings: np.ndarray, *, filter_sizes) -> np.ndarray:
    """Adaptive filtering (thesis III.2.5): each vertex of ring r becomes the
    mean of the (2 s_r + 1)^2 vertices around it; vertices outside the rings
    (and the contact set, ring 0) keep their height.

    heights : (nj, ni) float — height per vertex, blocky after ring translation
    rings : (nj, ni) int — ring index per vertex (see :func:`grid_rings`)
    filter_sizes : (R,) int — box half-width of rings 1..R, each >= 1
    """
    filter_sizes = np.asarray(filter_sizes, dtype=np.int64)
    if np.any(filter_sizes < 1):
        raise ValueError(f"filter sizes must be >= 1, got {filter_sizes.tolist()}")
    lut = np.concatenate([[0], filter_sizes, [0]])
    R = len(filter_sizes)
    idx = np.where((rings < 0) | (rings > R), R + 1, rings)
    return box_means(heights, lut[idx])
