"""Collider shapes in their own local frame.

Every shape answers three questions about points given in its local frame, in
float64 (thesis III.2.1: a face is in collision when its centre is inside):

- ``contains(points) -> (N,) bool``
- ``closest(points) -> (surface points (N, 3), outward unit normals (N, 3))``
- ``bounds() -> (lo (3,), hi (3,))``

The implicit shapes are exact and analytic. :class:`MeshShape` ray-casts with
embree for watertight meshes (concave-safe: the sign of the first hit's normal
along a ray) and falls back to the generalized winding number for open ones.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import BakeError
from .grid import column_bounds

_AXES = {"X": 0, "Y": 1, "Z": 2}
#: Guard against division by zero at a shape's exact centre or axis.
_TINY = 1e-300


def _safe_unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out = np.where(n > _TINY, v / np.maximum(n, _TINY), fallback)
    return out


class Sphere:
    """A sphere of ``radius`` about the local origin."""

    def __init__(self, radius: float):
        self.radius = float(radius)

    def contains(self, p: np.ndarray) -> np.ndarray:
        return np.einsum("ij,ij->i", p, p) <= self.radius * self.radius

    def closest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = _safe_unit(p, np.array([0.0, 0.0, 1.0]))
        return n * self.radius, n

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = self.radius
        return np.full(3, -r), np.full(3, r)


class Cube:
    """An axis-aligned cube of edge ``size`` about the local origin."""

    def __init__(self, size: float):
        self.half = 0.5 * float(size)

    def contains(self, p: np.ndarray) -> np.ndarray:
        return np.all(np.abs(p) <= self.half, axis=1)

    def closest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _box_closest(p, np.full(3, self.half))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.full(3, -self.half), np.full(3, self.half)


def _box_closest(p: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
    return q, n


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
        return (np.abs(a) <= 0.5 * self.height) & (np.einsum("ij,ij->i", rad, rad) <= self.radius ** 2)

    def closest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, rad = self._split(p)
        rho = np.linalg.norm(rad, axis=1)
        unit = _safe_unit(rad, np.array([1.0, 0.0]))
        # A box in (rho, a): [-R, R] x [-h/2, h/2], with rho >= 0.
        q2, n2 = _box_closest(np.stack([rho, a, np.zeros_like(a)], axis=1),
                              np.array([self.radius, 0.5 * self.height, 1.0]))
        q = self._join(q2[:, 1], unit * q2[:, :1])
        n = self._join(n2[:, 1], unit * n2[:, :1])
        return q, n

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        hi = np.full(3, self.radius)
        hi[self.axis] = 0.5 * self.height
        return -hi, hi


class Capsule(_Axial):
    """USD Capsule: ``height`` is the spine length, without the two caps."""

    def _spine(self, p: np.ndarray) -> np.ndarray:
        a = np.clip(p[:, self.axis], -0.5 * self.height, 0.5 * self.height)
        s = np.zeros_like(p)
        s[:, self.axis] = a
        return s

    def contains(self, p: np.ndarray) -> np.ndarray:
        d = p - self._spine(p)
        return np.einsum("ij,ij->i", d, d) <= self.radius ** 2

    def closest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self._spine(p)
        fallback = np.zeros(3)
        fallback[self._others[0]] = 1.0
        n = _safe_unit(p - s, fallback)
        return s + n * self.radius, n

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        hi = np.full(3, self.radius)
        hi[self.axis] = 0.5 * self.height + self.radius
        return -hi, hi


def require_embree() -> None:
    """Fail loudly when embree is missing: trimesh's fallback is pure Python
    and takes gigabytes and seconds."""
    try:
        import embreex  # noqa: F401
        from embreex import rtcore_scene  # noqa: F401
    except Exception as exc:  # pragma: no cover - depends on the machine
        raise BakeError(
            f"mesh colliders need embree through the 'embreex' package, which failed to "
            f"import ({exc}); reinstall it with: pip install embreex") from None


#: Ray directions for the inside test: skewed so that rays from a regular grid
#: rarely graze mesh edges; three rays vote, which also survives one edge hit.
_RAY_DIRS = np.array([[0.2113, 0.3469, 0.9138], [-0.6081, 0.7433, -0.2786],
                      [0.8124, -0.3279, -0.4821]])
_RAY_DIRS /= np.linalg.norm(_RAY_DIRS, axis=1, keepdims=True)


@dataclass(frozen=True)
class Topology:
    """What a mesh's connectivity says, checked once per topology (not per frame)."""

    watertight: bool  #: closed and consistently wound
    flip: bool  #: wound inward: flip every triangle


def mesh_topology(vertices: np.ndarray, triangles: np.ndarray) -> Topology:
    """Whether a mesh is closed and consistently wound, and whether inward.

    Closed: every edge is shared by exactly two faces. Consistently wound:
    those two faces traverse it in opposite directions, so no directed edge
    appears twice. Inward: the signed volume (the divergence theorem, about
    the centroid) is negative. The same answers as trimesh's is_watertight,
    is_winding_consistent and volume (tested), without its half-second import.
    """
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(t) == 0:
        return Topology(False, False)
    n = int(t.max()) + 1
    a, b = np.concatenate([t[:, 0], t[:, 1], t[:, 2]]), np.concatenate([t[:, 1], t[:, 2], t[:, 0]])
    _, uses = np.unique(np.minimum(a, b) * n + np.maximum(a, b), return_counts=True)
    directed = a * n + b
    watertight = bool(np.all(uses == 2)) and len(np.unique(directed)) == len(directed)
    if not watertight:
        return Topology(False, False)
    v = np.asarray(vertices, dtype=np.float64)
    v = v - v.mean(axis=0)
    p0, p1, p2 = np.take(v, t[:, 0], axis=0), np.take(v, t[:, 1], axis=0), np.take(v, t[:, 2], axis=0)
    volume = float(np.einsum("ij,ij->", p0, np.cross(p1, p2))) / 6.0
    return Topology(True, volume < 0)


class MeshShape:
    """A triangle mesh collider, in its local frame.

    vertices : (V, 3) float64 — local-frame points
    triangles : (T, 3) int — vertex indices, counter-clockwise seen from outside
    topology : the :class:`Topology` of these triangles, when already known
    deforming : true when the points change over time; such a mesh is tested
        by vertical scanlines (:func:`~usd_layered_ground.core.collision.columns_inside`)
        instead of an embree scene rebuilt at every sample
    """


    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, *, name: str = "mesh",
                 topology: Topology | None = None, deforming: bool = False):
        self.deforming = deforming
        v = np.asarray(vertices, dtype=np.float64)
        t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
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
        self.flipped = topo.flip
        if topo.flip:
            # Inward-facing winding inverts the normal-sign test: flip it.
            t = t[:, ::-1].copy()
            tris = None if tris is None else tris[:, ::-1]
        self.triangles = t
        self._lo, self._hi = lo, hi
        self._scene = None
        self._centroids = None
        self._tris = tris

    @property
    def tris(self) -> np.ndarray:
        """(T, 3, 3) float64 — the triangles' corners, gathered once."""
        if self._tris is None:
            self._tris = np.take(self.vertices, self.triangles, axis=0)
        return self._tris

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._lo.copy(), self._hi.copy()

    def _embree(self):
        if self._scene is None:
            require_embree()
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            scene = rtcore_scene.EmbreeScene()
            # Float32 is safe here: these are local-frame coordinates.
            TriangleMesh(scene, self.vertices.astype(np.float32), self.triangles.astype(np.int32))
            self._scene = scene
        return self._scene

    def contains(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        out = np.zeros(len(p), dtype=bool)
        cand = np.all((p >= self._lo) & (p <= self._hi), axis=1)
        if not np.any(cand):
            return out
        pc = p[cand]
        if self.watertight:
            out[cand] = self._contains_rays(pc)
        else:
            out[cand] = winding_numbers(pc, self.vertices, self.triangles) > 0.5
        return out

    def _contains_rays(self, p: np.ndarray) -> np.ndarray:
        scene = self._embree()
        origins = p.astype(np.float32)
        votes = np.zeros(len(p), dtype=np.int8)
        for d in _RAY_DIRS:
            dirs = np.broadcast_to(d.astype(np.float32), origins.shape).copy()
            res = scene.run(origins, dirs, output=1)
            hit = res["geomID"] >= 0
            # Hitting a face from behind means the ray started inside.
            votes += (hit & (res["Ng"] @ d.astype(np.float32) > 0)).astype(np.int8)
        return votes >= 2

    def closest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest surface point and the unit normal of the nearest triangle.

        The candidates are the ``CLOSEST_CANDIDATES`` triangles whose centroids
        are nearest the point (one k-d tree per shape), and the exact closest
        point on each picks the winner. On meshes whose triangles are small
        against the query distance this is the true nearest triangle; on long
        slivers the chosen triangle can be a neighbour of it. Rim vertices only
        need its normal, which then agrees with the exact one (tested).
        """
        from scipy.spatial import cKDTree

        p = np.asarray(p, dtype=np.float64)
        if len(p) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        tris = self.tris
        if self._centroids is None:
            # an unbalanced tree builds twice as fast and queries as fast
            self._centroids = cKDTree((tris[:, 0] + tris[:, 1] + tris[:, 2]) / 3.0, leafsize=32,
                                      balanced_tree=False, compact_nodes=False)
        k = min(CLOSEST_CANDIDATES, len(tris))
        _, idx = self._centroids.query(p, k=k, workers=-1)  # both cores
        cand = np.asarray(idx).reshape(len(p), k)  # (N, k)
        ct = np.take(tris, cand, axis=0)  # (N, k, 3, 3)
        q, d2 = closest_on_triangles(np.repeat(p[:, None, :], k, axis=1), ct[:, :, 0], ct[:, :, 1], ct[:, :, 2])
        best = np.argmin(d2, axis=1)
        rows = np.arange(len(p))
        tri = cand[rows, best]
        n = np.cross(tris[tri, 1] - tris[tri, 0], tris[tri, 2] - tris[tri, 0])
        length = np.linalg.norm(n, axis=1)
        q = q[rows, best]
        flat = length < _TINY
        if flat.any():
            # A zero-area face (a deforming mesh can fold one): the outward normal at
            # the closest point is the direction from it to the query point.
            d = p[flat] - q[flat]
            n[flat] = d
            length[flat] = np.linalg.norm(d, axis=1)
        n /= np.maximum(length, _TINY)[:, None]
        return q, n


#: Triangles, nearest by centroid, examined exactly for each closest-point query.
CLOSEST_CANDIDATES = 16


def closest_on_triangles(p, a, b, c):
    """Closest point on triangles (a, b, c) to points p, and its squared distance.

    All arrays (..., 3) float64; Ericson's region test, vectorized.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("...k,...k", ab, ap), np.einsum("...k,...k", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("...k,...k", ab, bp), np.einsum("...k,...k", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("...k,...k", ab, cp), np.einsum("...k,...k", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        q = a + ab * v[..., None] + ac * w[..., None]  # inside the face
        # edges
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        t_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    on_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    q = np.where(on_bc[..., None], b + (c - b) * t_bc[..., None], q)
    q = np.where(on_ac[..., None], a + ac * t_ac[..., None], q)
    q = np.where(on_ab[..., None], a + ab * t_ab[..., None], q)
    # vertices
    q = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, q)
    q = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, q)
    q = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, q)
    d = p - q
    return q, np.einsum("...k,...k", d, d)


def winding_numbers(p: np.ndarray, vertices: np.ndarray, triangles: np.ndarray,
                    *, chunk: int = 1 << 22) -> np.ndarray:
    """(N,) float64 — generalized winding number of each point (van Oosterom and
    Strackee's solid angle). About 1 inside a closed mesh, 0 outside, and a
    smooth, robust in-between near holes of an open one.
    """
    out = np.zeros(len(p))
    tris = vertices[triangles]  # (T, 3, 3)
    step = max(1, chunk // max(1, len(tris)))
    for s in range(0, len(p), step):
        a = tris[None, :, 0, :] - p[s:s + step, None, :]
        b = tris[None, :, 1, :] - p[s:s + step, None, :]
        c = tris[None, :, 2, :] - p[s:s + step, None, :]
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("ptk,ptk->pt", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ptk,ptk->pt", a, b) * lc
               + np.einsum("ptk,ptk->pt", b, c) * la + np.einsum("ptk,ptk->pt", c, a) * lb)
        out[s:s + step] = np.arctan2(det, den).sum(axis=1) / (2 * math.pi)
    return out


def warn_mesh_quality(shape: MeshShape, prim: str) -> None:
    if not shape.watertight:
        warnings.warn(
            f"collider {prim} is not a closed, consistently wound mesh; its inside is taken "
            f"from the generalized winding number (slower, robust to holes)", stacklevel=2)
    if shape.degenerate_faces:
        warnings.warn(f"collider {prim} has {shape.degenerate_faces} zero-area face(s); they are ignored",
                      stacklevel=2)
