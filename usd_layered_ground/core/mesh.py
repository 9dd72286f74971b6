"""Queries on triangle meshes, for :class:`~usd_layered_ground.core.shapes.MeshShape`.

- :func:`mesh_topology`: closed, consistently wound, inward (once per topology);
- :func:`embree_scene` and :func:`ray_inside`: the inside test of a watertight
  mesh by rays (concave-safe: the sign of the first hit's normal along a ray);
- :func:`winding_numbers`: the inside test of an open mesh;
- :func:`closest_on_triangles`: the exact closest point on triangles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import BakeError


def require_embree() -> None:
    """Fail loudly when embree is missing: mesh colliders and non-flat grounds
    are ray-tested with it, and nothing slower stands in for it."""
    try:
        import embreex  # noqa: F401
        from embreex import rtcore_scene  # noqa: F401
    except Exception as exc:  # pragma: no cover - depends on the machine
        raise BakeError(
            f"mesh colliders need embree through the 'embreex' package, which failed to "
            f"import ({exc}); reinstall it with: pip install embreex") from None


def embree_scene(vertices: np.ndarray, triangles: np.ndarray):
    """An embree scene of a mesh (``embreex.rtcore_scene.EmbreeScene``)."""
    require_embree()
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    scene = rtcore_scene.EmbreeScene()
    # Float32 is safe here: these are local-frame coordinates.
    TriangleMesh(scene, vertices.astype(np.float32), triangles.astype(np.int32))
    return scene


#: Ray directions for the inside test: skewed so that rays from a regular grid
#: rarely graze mesh edges; three rays vote, which also survives one edge hit.
_RAY_DIRS = np.array([[0.2113, 0.3469, 0.9138], [-0.6081, 0.7433, -0.2786],
                      [0.8124, -0.3279, -0.4821]])
_RAY_DIRS /= np.linalg.norm(_RAY_DIRS, axis=1, keepdims=True)


def ray_inside(scene, p: np.ndarray) -> np.ndarray:
    """(N,) bool — points inside the watertight mesh of an embree scene: at
    least two of three rays leave it through a face seen from behind."""
    origins = p.astype(np.float32)
    votes = np.zeros(len(p), dtype=np.int8)
    for d in _RAY_DIRS:
        dirs = np.broadcast_to(d.astype(np.float32), origins.shape).copy()
        res = scene.run(origins, dirs, output=1)
        hit = res["geomID"] >= 0
        # Hitting a face from behind means the ray started inside.
        votes += (hit & (res["Ng"] @ d.astype(np.float32) > 0)).astype(np.int8)
    return votes >= 2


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
