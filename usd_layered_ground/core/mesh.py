"""Queries on triangle meshes, for :class:`~usd_layered_ground.core.shapes.MeshShape`.

- :func:`mesh_topology`: closed, consistently wound, inward (once per topology);
- :func:`rewound_faces`: the faces wound against the rest of their surface,
  turned before any inside test (once per topology);
- :func:`embree_scene` and :func:`ray_inside`: the inside test of a watertight
  mesh by rays (concave-safe: the sign of the first hit's normal along a ray);
- :func:`mesh_boundary`: the boundary loops of an open or badly wound mesh,
  which :mod:`.caps` closes for its inside test;
- :func:`fast_winding_numbers` (libigl's hierarchical approximation),
  :func:`exact_winding_numbers` (libigl's, all pairs) and :func:`winding_numbers`
  (the same in numpy, the tests' oracle): the inside of an open mesh at any points;
- :func:`closest_on_triangles`: the exact closest point on triangles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import BakeError
from . import fixed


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
_RAY_DIRS /= fixed.norm(_RAY_DIRS)[:, None]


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
        votes += (hit & (fixed.dot(res["Ng"], d.astype(np.float32)) > 0)).astype(np.int8)
    return votes >= 2


@dataclass(frozen=True)
class Boundary:
    """The boundary of a mesh as a chain of directed edges.

    An edge whose uses in the triangles do not cancel (a hole's rim, a seam
    where two faces traverse it the same way) is in the boundary, once per
    use left over, in the direction of those uses. Every vertex starts as
    many boundary edges as end there, so the edges fall into closed loops.
    """

    edges: np.ndarray  #: (B, 2) int64 — directed edges (start, end), loop after loop
    loops: np.ndarray  #: (B,) int64 — the loop (connected component) of each edge, ascending
    count: int  #: the number of loops

    def loop_edges(self, n: int) -> slice:
        """The rows of :attr:`edges` that make loop ``n``."""
        lo, hi = np.searchsorted(self.loops, [n, n + 1])
        return slice(int(lo), int(hi))


@dataclass(frozen=True)
class Topology:
    """What a mesh's connectivity says, checked once per topology (not per frame)."""

    watertight: bool  #: closed and consistently wound
    flip: bool  #: wound inward: flip every triangle
    #: an open or badly wound mesh's :class:`Boundary` (None: not computed yet)
    boundary: Boundary | None = field(default=None, compare=False)
    #: found on every triangle the mesh has (none left out as zero-area), so
    #: true of the same connectivity at any other sample
    whole: bool = field(default=True, compare=False)
    #: (T,) bool — the input's faces that :func:`rewound_faces` turned (None: none)
    turned: np.ndarray | None = field(default=None, compare=False)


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
        return Topology(False, False, mesh_boundary(t))
    v = np.asarray(vertices, dtype=np.float64)
    v = v - v.mean(axis=0)
    p0, p1, p2 = np.take(v, t[:, 0], axis=0), np.take(v, t[:, 1], axis=0), np.take(v, t[:, 2], axis=0)
    volume = float(np.sum(fixed.dot(p0, np.cross(p1, p2)))) / 6.0
    return Topology(True, volume < 0)


def rewound_faces(triangles: np.ndarray) -> np.ndarray | None:
    """(T,) bool — the faces wound against the rest of their surface, or None
    when every edge's two faces already traverse it opposite ways.

    Production meshes come with faces turned the wrong way (a mirrored
    part, a bad export). Each one would cut the mesh's winding number to
    about zero just inside it, where a footprint is decided, and make it a
    hole of its own. So each orientable patch (faces joined across edges
    shared by exactly two faces) is wound consistently by libigl's
    ``bfs_orient``, and then takes the winding most of its faces have; on a
    tie, its first face's. Connectivity alone decides it: the same faces at
    every sample of a deforming mesh, in any pose.
    """
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(t) == 0:
        return None
    n = int(t.max()) + 1
    directed = np.concatenate([t[:, 0] * n + t[:, 1], t[:, 1] * n + t[:, 2], t[:, 2] * n + t[:, 0]])
    if len(np.unique(directed)) == len(directed):
        return None  # no edge traversed twice the same way: consistent already
    import igl

    oriented, patch = igl.bfs_orient(t)
    oriented = np.asarray(oriented, dtype=np.int64)
    # a face bfs_orient kept is its corners rotated; one it turned is not
    kept = np.zeros(len(t), dtype=bool)
    for shift in range(3):
        kept |= np.all(oriented == np.roll(t, shift, axis=1), axis=1)
    turned = ~kept
    patch = np.asarray(patch, dtype=np.int64).reshape(-1)
    count = np.bincount(patch)
    against = np.bincount(patch, weights=turned)
    first = np.full(len(count), len(t))
    np.minimum.at(first, patch, np.arange(len(t)))
    # a patch most of whose faces bfs_orient turned was seeded by a turned face: turn it back
    back = (2 * against > count) | ((2 * against == count) & turned[first])
    turned ^= back[patch]
    return turned if turned.any() else None


def mesh_boundary(triangles: np.ndarray) -> Boundary:
    """The :class:`Boundary` of triangles (T, 3): per undirected edge, its
    uses one way minus its uses the other way; each loop is a connected
    component of the edges left over."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    n = int(t.max()) + 1 if len(t) else 1
    a, b = np.concatenate([t[:, 0], t[:, 1], t[:, 2]]), np.concatenate([t[:, 1], t[:, 2], t[:, 0]])
    # undirected edge key, and its direction in the lowest bit: one plain sort
    # groups the uses of each edge (np.unique with its inverse is four times slower)
    uses = np.sort((np.minimum(a, b) * n + np.maximum(a, b)) * 2 + (a < b))
    edge = uses >> 1
    first = np.flatnonzero(np.concatenate([[True], edge[1:] != edge[:-1]]))
    keys, net = edge[first], np.add.reduceat((uses & 1) * 2 - 1, first)
    left = np.flatnonzero(net)
    lo, hi, m = keys[left] // n, keys[left] % n, net[left]
    edges = np.repeat(np.stack([np.where(m > 0, lo, hi), np.where(m > 0, hi, lo)], axis=1),
                      np.abs(m), axis=0)
    if len(edges) == 0:
        return Boundary(np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64), 0)
    verts, ends = np.unique(edges, return_inverse=True)
    ends = ends.reshape(-1, 2)
    graph = coo_matrix((np.ones(len(ends)), (ends[:, 0], ends[:, 1])), shape=(len(verts), len(verts)))
    count, label = connected_components(graph, directed=False)
    loops = label[ends[:, 0]].astype(np.int64)
    order = np.argsort(loops, kind="stable")
    return Boundary(edges[order], loops[order], int(count))


def closest_on_triangles(p, a, b, c):
    """Closest point on triangles (a, b, c) to points p, and its squared distance.

    All arrays (..., 3) float64; Ericson's region test, vectorized.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = fixed.dot(ab, ap), fixed.dot(ac, ap)
    bp = p - b
    d3, d4 = fixed.dot(ab, bp), fixed.dot(ac, bp)
    cp = p - c
    d5, d6 = fixed.dot(ab, cp), fixed.dot(ac, cp)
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
    return q, fixed.dot(d, d)


def fast_winding_numbers(p: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N,) float64 — the generalized winding number of each point, by libigl's
    hierarchical approximation (Barill et al. 2018): near triangles exactly,
    far clusters by their expansion. Within a few thousandths of
    :func:`winding_numbers`, so it answers ``> 0.5`` the same but next to a
    hole's rim."""
    import igl

    return igl.fast_winding_number(np.ascontiguousarray(vertices, dtype=np.float64),
                                   np.ascontiguousarray(triangles, dtype=np.int64),
                                   np.ascontiguousarray(p, dtype=np.float64))


def exact_winding_numbers(p: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N,) float64 — :func:`winding_numbers`, by libigl (``igl.winding_number``):
    the same sum over every triangle for every point, a hundred times faster."""
    import igl

    return igl.winding_number(np.ascontiguousarray(vertices, dtype=np.float64),
                              np.ascontiguousarray(triangles, dtype=np.int64),
                              np.ascontiguousarray(p, dtype=np.float64))


def soup_winding_numbers(p: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """:func:`exact_winding_numbers` of triangles given by their corners (T, 3, 3)."""
    flat = tris.reshape(-1, 3)
    return exact_winding_numbers(p, flat, np.arange(len(flat)).reshape(-1, 3))


def winding_numbers(p: np.ndarray, vertices: np.ndarray, triangles: np.ndarray,
                    *, chunk: int = 1 << 22) -> np.ndarray:
    """(N,) float64 — generalized winding number of each point (van Oosterom and
    Strackee's solid angle), exact, over every triangle for every point. About
    1 inside a closed mesh, 0 outside, and a smooth, robust in-between near
    holes of an open one.
    """
    out = np.zeros(len(p))
    tris = vertices[triangles]  # (T, 3, 3)
    step = max(1, chunk // max(1, len(tris)))
    for s in range(0, len(p), step):
        a = tris[None, :, 0, :] - p[s:s + step, None, :]
        b = tris[None, :, 1, :] - p[s:s + step, None, :]
        c = tris[None, :, 2, :] - p[s:s + step, None, :]
        la, lb, lc = (fixed.norm(x) for x in (a, b, c))
        det = fixed.dot(a, np.cross(b, c))
        den = la * lb * lc + fixed.dot(a, b) * lc + fixed.dot(b, c) * la + fixed.dot(c, a) * lb
        out[s:s + step] = np.arctan2(det, den).sum(axis=1) / (2 * math.pi)
    return out
