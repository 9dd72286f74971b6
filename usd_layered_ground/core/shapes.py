"""Collider shapes in their own local frame.

Every shape is a :class:`Shape`: it answers three questions about points
given in its local frame, in float64 (thesis III.2.1: a face is in collision
when its centre is inside).

The implicit shapes (:class:`Sphere`, :class:`Cube`, :class:`Cylinder`,
:class:`Capsule`) are exact and analytic. :class:`MeshShape` answers points
of a watertight mesh by embree's rays and of an open one by its generalized
winding number (the queries live in :mod:`.mesh`); a bake asks neither, but
the column scanlines of :mod:`.scanline` and :mod:`.caps`.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple, Protocol

import numpy as np

from ..errors import BakeError
from . import fixed
from .caps import cap_boundary
from .grid import column_bounds
from .mesh import (
    Boundary,
    Topology,
    closest_on_triangles,
    embree_scene,
    fast_winding_numbers,
    mesh_boundary,
    mesh_topology,
    ray_inside,
    rewound_faces,
    require_embree,
)
from .nearest import CentroidIndex, nearest_candidate

__all__ = ["Bounds", "Capsule", "Closest", "Cube", "Cylinder", "MeshShape", "Shape", "Sphere",
           "Topology", "mesh_topology", "require_embree", "warn_mesh_quality"]


class Bounds(NamedTuple):
    """An axis-aligned bound."""

    lo: np.ndarray  #: (3,) float64 — lowest corner
    hi: np.ndarray  #: (3,) float64 — highest corner


class Closest(NamedTuple):
    """Answer of :meth:`Shape.closest` for N query points."""

    points: np.ndarray  #: (N, 3) float64 — the nearest surface point of each
    normals: np.ndarray  #: (N, 3) float64 — the outward unit normal there


class Shape(Protocol):
    """What the core asks of a collider shape, all in its local frame."""

    def contains(self, p: np.ndarray) -> np.ndarray:
        """(N,) bool — points (N, 3) inside the shape or on its surface."""

    def closest(self, p: np.ndarray) -> Closest:
        """The nearest surface point of each point (N, 3), and the outward normal there."""

    def bounds(self) -> Bounds:
        """The shape's local bound."""


_AXES = {"X": 0, "Y": 1, "Z": 2}
#: Guard against division by zero at a shape's exact centre or axis.
_TINY = 1e-300


def _safe_unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = fixed.norm(v)[..., None]
    out = np.where(n > _TINY, v / np.maximum(n, _TINY), fallback)
    return out


class Sphere:
    """A sphere of ``radius`` about the local origin."""

    def __init__(self, radius: float):
        self.radius = float(radius)

    def contains(self, p: np.ndarray) -> np.ndarray:
        return fixed.dot(p, p) <= self.radius * self.radius

    def closest(self, p: np.ndarray) -> Closest:
        n = _safe_unit(p, np.array([0.0, 0.0, 1.0]))
        return Closest(n * self.radius, n)

    def bounds(self) -> Bounds:
        r = self.radius
        return Bounds(np.full(3, -r), np.full(3, r))


class Cube:
    """An axis-aligned cube of edge ``size`` about the local origin."""

    def __init__(self, size: float):
        self.half = 0.5 * float(size)

    def contains(self, p: np.ndarray) -> np.ndarray:
        return np.all(np.abs(p) <= self.half, axis=1)

    def closest(self, p: np.ndarray) -> Closest:
        return _box_closest(p, np.full(3, self.half))

    def bounds(self) -> Bounds:
        return Bounds(np.full(3, -self.half), np.full(3, self.half))


def _box_closest(p: np.ndarray, half: np.ndarray) -> Closest:
    """Closest surface point and outward normal of an axis-aligned box."""
    q = np.clip(p, -half, half)
    outside = np.any(np.abs(p) > half, axis=1)
    n = np.zeros_like(p)
    d = p - q
    n[outside] = _safe_unit(d[outside], np.array([0.0, 0.0, 1.0]))
    ins = ~outside
    if np.any(ins):
        pi = p[ins]
        gap = half - np.abs(pi)  # distance to each pair of faces
        ax = np.argmin(gap, axis=1)
        rows = np.arange(len(pi))
        sign = np.where(pi[rows, ax] >= 0, 1.0, -1.0)
        qi = pi.copy()
        qi[rows, ax] = sign * half[ax]
        ni = np.zeros_like(pi)
        ni[rows, ax] = sign
        q[ins] = qi
        n[ins] = ni
    return Closest(q, n)


class _Axial:
    """Shared frame handling for shapes built around one axis."""

    def __init__(self, radius: float, height: float, axis: str):
        if axis not in _AXES:
            raise BakeError(f"axis {axis!r} is not one of X, Y, Z")
        self.radius = float(radius)
        self.height = float(height)
        self.axis = _AXES[axis]
        self._others = [a for a in range(3) if a != self.axis]

    def _split(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return p[:, self.axis], p[:, self._others]

    def _join(self, a: np.ndarray, rad: np.ndarray) -> np.ndarray:
        out = np.empty((len(a), 3))
        out[:, self.axis] = a
        out[:, self._others] = rad
        return out


class Cylinder(_Axial):
    """USD Cylinder: ``height`` along ``axis``, about the local origin."""

    def contains(self, p: np.ndarray) -> np.ndarray:
        a, rad = self._split(p)
        return (np.abs(a) <= 0.5 * self.height) & (fixed.dot2(rad, rad) <= self.radius ** 2)

    def closest(self, p: np.ndarray) -> Closest:
        a, rad = self._split(p)
        rho = fixed.norm(rad)
        unit = _safe_unit(rad, np.array([1.0, 0.0]))
        # A box in (rho, a): [-R, R] x [-h/2, h/2], with rho >= 0.
        q2, n2 = _box_closest(np.stack([rho, a, np.zeros_like(a)], axis=1),
                              np.array([self.radius, 0.5 * self.height, 1.0]))
        q = self._join(q2[:, 1], unit * q2[:, :1])
        n = self._join(n2[:, 1], unit * n2[:, :1])
        return Closest(q, n)

    def bounds(self) -> Bounds:
        hi = np.full(3, self.radius)
        hi[self.axis] = 0.5 * self.height
        return Bounds(-hi, hi)


class Capsule(_Axial):
    """USD Capsule: ``height`` is the spine length, without the two caps."""

    def _spine(self, p: np.ndarray) -> np.ndarray:
        a = np.clip(p[:, self.axis], -0.5 * self.height, 0.5 * self.height)
        s = np.zeros_like(p)
        s[:, self.axis] = a
        return s

    def contains(self, p: np.ndarray) -> np.ndarray:
        d = p - self._spine(p)
        return fixed.dot(d, d) <= self.radius ** 2

    def closest(self, p: np.ndarray) -> Closest:
        s = self._spine(p)
        fallback = np.zeros(3)
        fallback[self._others[0]] = 1.0
        n = _safe_unit(p - s, fallback)
        return Closest(s + n * self.radius, n)

    def bounds(self) -> Bounds:
        hi = np.full(3, self.radius)
        hi[self.axis] = 0.5 * self.height + self.radius
        return Bounds(-hi, hi)


#: Triangles, nearest by centroid, examined exactly for each closest-point query.
CLOSEST_CANDIDATES = 16


class MeshShape:
    """A triangle mesh collider, in its local frame.

    vertices : (V, 3) float64 — local-frame points
    triangles : (T, 3) int — vertex indices, counter-clockwise seen from outside
    topology : the :class:`Topology` of these triangles, when already known
    deforming : true when the points change over time; such a mesh is tested
        by vertical scanlines (:func:`~usd_layered_ground.core.collision.columns_inside`)
        instead of an embree scene rebuilt at every sample

    An open or badly wound mesh (``watertight`` false), rigid or deforming, is
    tested by the same scanlines in :func:`~usd_layered_ground.core.collision.collide`,
    closed by caps over its :attr:`boundary`
    (:func:`~usd_layered_ground.core.collision.open_columns_inside`);
    :meth:`contains` answers it at any points by the fast winding number.
    """


    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, *, name: str = "mesh",
                 topology: Topology | None = None, deforming: bool = False):
        self.deforming = deforming
        v = np.asarray(vertices, dtype=np.float64)
        t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        # faces wound against their surface, turned first: the same at every sample
        turned = topology.turned if topology is not None else rewound_faces(t)
        if turned is not None:
            t = np.where(turned[:, None], t[:, ::-1], t)
        #: faces wound against the rest of their surface, turned (:func:`~.mesh.rewound_faces`)
        self.rewound_faces = 0 if turned is None else int(np.count_nonzero(turned))
        self._turned = turned
        lo, hi = column_bounds(v) if len(v) else (np.zeros(3), np.zeros(3))
        size = hi - lo
        tris = None
        if deforming and topology is not None:
            # A deforming mesh at a later sample: its faces were checked at its
            # first. A face folded to zero area adds nothing to the scanline or
            # winding tests, and closest() takes its normal from the query
            # direction; skipping the check saves a pass over every triangle.
            # A mesh collapsed flat (onto a point, or a line along an axis) is
            # still refused, from its bound alone.
            self.degenerate_faces = 0
            if np.count_nonzero(size > 1e-12 * max(float(size.max()), _TINY)) < 2 or not size.any():
                t = t[:0]
        elif len(t):
            tris = np.take(v, t, axis=0)  # (T, 3, 3): gathered once, kept for closest()
            a = tris[:, 0]
            e1, e2 = tris[:, 1] - a, tris[:, 2] - a
            # squared doubled area, by components (np.cross is slow on long arrays)
            cx = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
            cy = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
            cz = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
            scale = max(float(size.max()), _TINY)
            keep = cx * cx + cy * cy + cz * cz > (1e-12 * scale * scale) ** 2
            self.degenerate_faces = int(len(t) - np.count_nonzero(keep))
            if self.degenerate_faces:
                t, tris = t[keep], tris[keep]
        else:
            self.degenerate_faces = 0
        if len(t) == 0:
            raise BakeError(f"collider {name} has no triangles of non-zero area")
        self.vertices = v
        topo = topology if topology is not None else mesh_topology(v, t)
        self.watertight = topo.watertight
        #: closed, consistently wound, and known so of these very triangles:
        #: every edge's uses cancel (not so of a topology found on fewer)
        self.sealed = topo.watertight and topo.whole
        self._whole = topo.whole and self.degenerate_faces == 0
        self.flipped = topo.flip
        if topo.flip:
            # Inward-facing winding inverts the normal-sign test: flip it.
            t = t[:, ::-1].copy()
            tris = None if tris is None else tris[:, ::-1]
        self.triangles = t
        self._boundary = topo.boundary
        self._lo, self._hi = lo, hi
        self._size = fixed.vector_norm(size)  # the bound's diagonal
        self._scene = None
        self._centroids = None  # a CentroidIndex, for closest()
        self._tris = tris

    @property
    def tris(self) -> np.ndarray:
        """(T, 3, 3) float64 — the triangles' corners, gathered once."""
        if self._tris is None:
            self._tris = np.take(self.vertices, self.triangles, axis=0)
        return self._tris

    @property
    def boundary(self) -> Boundary:
        """The :class:`~usd_layered_ground.core.mesh.Boundary` of the triangles
        (empty for a watertight mesh), found once per shape, or passed in its
        :class:`Topology`."""
        if self._boundary is None:
            self._boundary = mesh_boundary(self.triangles)
        return self._boundary

    @property
    def topology(self) -> Topology:
        """What the connectivity says, to pass to the next sample of a deforming
        mesh: its boundary is then not looked for again. Not when zero-area
        faces were dropped here: the next sample keeps them, so its boundary
        differs."""
        whole = not self.watertight and self.degenerate_faces == 0
        return Topology(self.watertight, self.flipped, self.boundary if whole else None, self._whole,
                        self._turned)

    def bounds(self) -> Bounds:
        return Bounds(self._lo.copy(), self._hi.copy())

    @property
    def sheet(self) -> bool:
        """An open mesh that encloses no volume with its holes capped (a card,
        a plane, two crossed cards): its winding number reaches one half
        nowhere, so no point is inside it. No volume: less than a millionth of
        its area times its size, the rounding of flat faces in float32."""
        if self.watertight:
            return False
        tris = np.concatenate([self.tris, cap_boundary(self.vertices, self.boundary).tris])
        c = tris - self.vertices.mean(axis=0)
        volume = abs(float(np.sum(fixed.dot(c[:, 0], np.cross(c[:, 1], c[:, 2]))))) / 6.0
        area = 0.5 * float(fixed.norm(np.cross(self.tris[:, 1] - self.tris[:, 0],
                                               self.tris[:, 2] - self.tris[:, 0])).sum())
        return volume <= 1e-6 * area * float(np.max(self._hi - self._lo))

    def _embree(self):
        if self._scene is None:
            self._scene = embree_scene(self.vertices, self.triangles)
        return self._scene

    def contains(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        out = np.zeros(len(p), dtype=bool)
        cand = np.all((p >= self._lo) & (p <= self._hi), axis=1)
        if not np.any(cand):
            return out
        pc = p[cand]
        if self.watertight:
            out[cand] = ray_inside(self._embree(), pc)
        else:
            out[cand] = fast_winding_numbers(pc, self.vertices, self.triangles) > 0.5
        return out

    def closest(self, p: np.ndarray) -> Closest:
        """Nearest surface point and the unit normal of the nearest triangle.

        The candidates are the ``CLOSEST_CANDIDATES`` triangles whose centroids
        are nearest the point (:class:`~.nearest.CentroidIndex`), and the exact closest
        point on each picks the winner. On meshes whose triangles are small
        against the query distance this is the true nearest triangle; on long
        slivers the chosen triangle can be a neighbour of it. Rim vertices only
        need its normal, which then agrees with the exact one (tested).
        """
        p = np.asarray(p, dtype=np.float64)
        if len(p) == 0:
            return Closest(np.zeros((0, 3)), np.zeros((0, 3)))
        tris = self.tris
        k = min(CLOSEST_CANDIDATES, len(tris))
        if self._centroids is None:
            self._centroids = CentroidIndex(self.vertices, self.triangles, local=self.deforming)
        cand = self._centroids.nearest(p, k)  # (N, k)
        ct = np.take(tris, cand, axis=0)  # (N, k, 3, 3)
        q, d2 = closest_on_triangles(np.repeat(p[:, None, :], k, axis=1), ct[:, :, 0], ct[:, :, 1], ct[:, :, 2])
        best = nearest_candidate(d2, cand, self._size)
        rows = np.arange(len(p))
        tri = cand[rows, best]
        n = np.cross(tris[tri, 1] - tris[tri, 0], tris[tri, 2] - tris[tri, 0])
        length = fixed.norm(n)
        q = q[rows, best]
        flat = length < _TINY
        if flat.any():
            # A zero-area face (a deforming mesh can fold one): the outward normal at
            # the closest point is the direction from it to the query point.
            d = p[flat] - q[flat]
            n[flat] = d
            length[flat] = fixed.norm(d)
        n /= np.maximum(length, _TINY)[:, None]
        return Closest(q, n)


def warn_mesh_quality(shape: MeshShape, prim: str) -> None:
    if shape.rewound_faces:
        warnings.warn(f"collider {prim} has {shape.rewound_faces} face(s) wound against the rest of their "
                      f"surface; they are turned to match it before its inside is taken", stacklevel=2)
    if not shape.watertight:
        what = "is open" if shape.rewound_faces else "is not a closed, consistently wound mesh"
        warnings.warn(f"collider {prim} {what}; its inside is its exact winding number's, taken with its "
                      f"holes capped (robust to holes)", stacklevel=2)
    if shape.degenerate_faces:
        warnings.warn(f"collider {prim} has {shape.degenerate_faces} zero-area face(s); they are ignored",
                      stacklevel=2)
