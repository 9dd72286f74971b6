"""Where a collider's inside ends along short horizontal segments: the contour an outline follows.

:func:`last_inside` answers, for a pose and N segments ``p0 + s e`` (s from 0 to 1, ground frame,
``e`` horizontal), the largest s whose point is inside the collider, or -inf where none is
(:mod:`.outline` asks it for each edge vertex of a hole, the segment running from the hole's
side to the uncarved side). The analytic shapes are sampled at :data:`SAMPLES` + 1 points and
the last inside one's interval halved :data:`HALVINGS` times (their inside tests are float64
elementwise, in a fixed order); a mesh by the exact crossings of each segment with its
triangles (:mod:`.segments`), the inside test :func:`.collision.collide` uses.
"""

from __future__ import annotations

import numpy as np

from . import fixed, segments
from .collision import Posed, _mirrors
from .scanline import reaching
from .shapes import MeshShape

#: an analytic shape is first tested at s = 0, 1/SAMPLES, ..., 1 ...
SAMPLES = 8
#: ... then the interval after the last inside sample is halved this many times: its end is
#: within 1 / (SAMPLES * 2**HALVINGS) of the segment (a 1.3-cell segment: 1.6e-4 cell)
HALVINGS = 10


def last_inside(posed: Posed, p0: np.ndarray, e: np.ndarray, cell: tuple[float, float] | None = None) -> np.ndarray:
    """(N,) float64 — the largest s in [0, 1] with ``p0 + s e`` inside ``posed``, or -inf.

    p0, e : (N, 3) float64, ground frame; e[:, 2] is 0
    cell : the grid's (du, dv): a mesh's segments are nudged and binned on it (:mod:`.segments`)
    """
    if len(p0) == 0:
        return np.zeros(0)
    shape = posed.shape
    if isinstance(shape, MeshShape):
        return _mesh_last_inside(posed, p0, e, cell)
    return _sampled_last_inside(lambda p: shape.contains(posed.to_local_points(p)), p0, e)


def _sampled_last_inside(inside, p0: np.ndarray, e: np.ndarray) -> np.ndarray:
    """:func:`last_inside` by samples and halvings of ``inside`` ((M, 3) points -> (M,) bool):
    exact where the inside along a segment is one interval per sample step (a convex shape)."""
    n = len(p0)
    s = np.arange(SAMPLES + 1) / SAMPLES
    pts = p0[:, None, :] + s[None, :, None] * e[:, None, :]
    got = inside(pts.reshape(-1, 3)).reshape(n, SAMPLES + 1)
    out = np.full(n, -np.inf)
    any_in = got.any(axis=1)
    last = SAMPLES - np.argmax(got[:, ::-1], axis=1)  # the last inside sample
    out[any_in & (last == SAMPLES)] = 1.0
    todo = np.flatnonzero(any_in & (last < SAMPLES))
    if len(todo):
        lo = s[last[todo]]
        hi = lo + 1.0 / SAMPLES
        a, d = p0[todo], e[todo]
        for _ in range(HALVINGS):
            mid = 0.5 * (lo + hi)
            m = inside(a + mid[:, None] * d)
            lo, hi = np.where(m, mid, lo), np.where(m, hi, mid)
        out[todo] = lo
    return out


def _mesh_last_inside(posed: Posed, p0: np.ndarray, e: np.ndarray, cell) -> np.ndarray:
    """A mesh collider's :func:`last_inside`, by the crossings of each segment with its
    triangles as posed in the ground frame (:mod:`.segments`)."""
    shape = posed.shape
    gv = posed.ground_vertices
    if gv is None:
        gv = fixed.affine(shape.vertices, posed.to_ground)
    if not shape.watertight:
        return segments.open_last_inside(shape, gv, posed.to_local, p0, e, cell=cell)
    t = shape.triangles
    if shape.sealed:
        t = t[reaching(gv, t, float(p0[:, 2].max()))]
    tris = np.take(gv, t, axis=0)
    return segments.last_inside(tris, p0, e, sealed=shape.sealed, sign=-1 if _mirrors(posed) else 1, cell=cell)
