"""One collider gprim, posed on demand in the ground frame at any, also
fractional, timecode (:class:`ColliderGprim`).

Skinned meshes (:mod:`.skinning`) and PointInstancer instances
(:mod:`.instancing`) are gprims of their own kinds; :mod:`.colliders` finds
them all.
"""

from __future__ import annotations

import math
from typing import Iterable, Iterator

import numpy as np
from pxr import Gf, Usd, UsdGeom

from ..core import fixed, shapes
from ..core.collision import Posed
from ..errors import BakeError, ColliderFrameError
from ..usd.parameters import enabled_keys
from .scene import Scene, _ancestors_static, triangulate, usd_matrix

IMPLICIT = ("Sphere", "Cube", "Capsule", "Cylinder")
SUPPORTED = IMPLICIT + ("Mesh",)
_EYE3 = np.eye(3)



class ColliderGprim:
    """One collider prim, posed on demand at any (fractional) timecode."""

    #: its own rule parameters (a :class:`.collider_rules.OwnRules`), or None: the ground's
    #: (set by :func:`.collider_rules.read_own_rules`)
    rules = None

    def __init__(self, scene: Scene, prim: Usd.Prim, name: str | None = None):
        self.scene = scene
        self.prim = prim
        #: the collider's name in messages and reports: its prim path (an
        #: instance proxy's path for a gprim inside an instance)
        self.path = name or str(prim.GetPath())
        self.kind = prim.GetTypeName()
        self._mesh_cache: tuple[float, object] | None = None
        self._static_shape = None
        self._topology = None
        self._topology_info = None
        #: what the stage says once, asked at the first sample: whether the
        #: points and whether the faces are time-varying, and the vertex count
        #: the topology's indices were checked against
        self._varying: tuple[bool, bool] | None = None
        self._checked = -1
        self._still: Posed | None = None
        #: an analytic collider's poses by time (a mesh's hold its points: not kept). A split
        #: bake's plan poses every collider at every frame before the bake does (regions.plan)
        self._poses: dict[float, Posed] | None = {} if self.kind != "Mesh" else None
        #: a keyed layeredGround:enabled that switches this collider on and off, or None
        self._enabled = enabled_keys(prim) if name is None else None
        #: the frames at which it is invisible (:mod:`.visibility`): it takes no part there
        self.hidden: frozenset[float] = frozenset()
        self._animated: bool | None = None
        #: seconds spent skinning this collider's points (a UsdSkel mesh's)
        self.skinning_seconds = 0.0

    def enabled_at(self, t: float) -> bool:
        """Whether the collider takes part at frame t (a keyed layeredGround:enabled, visibility)."""
        return t not in self.hidden and (self._enabled is None or bool(self._enabled.Get(t)))

    def __repr__(self) -> str:
        return f"<{self.path}>"

    def shape_attrs(self) -> list[Usd.Attribute]:
        names = {"Sphere": ["radius"], "Cube": ["size"], "Capsule": ["radius", "height", "axis"],
                 "Cylinder": ["radius", "height", "axis"],
                 "Mesh": ["points", "faceVertexIndices", "faceVertexCounts"]}[self.kind]
        return [self.prim.GetAttribute(n) for n in names]

    def is_animated(self) -> bool:
        return (not _ancestors_static(self.prim)
                or any(a.ValueMightBeTimeVarying() for a in self.shape_attrs()))

    def points_deforming(self) -> bool:
        """Whether a mesh collider's points (in its local frame) change over time."""
        return UsdGeom.Mesh(self.prim).GetPointsAttr().ValueMightBeTimeVarying()

    def points(self, t: float, xf: UsdGeom.XformCache) -> np.ndarray:
        """(V, 3) float64 — a mesh collider's points at t, in its local frame."""
        pts = UsdGeom.Mesh(self.prim).GetPointsAttr().Get(t)
        if pts is None or len(pts) == 0:
            raise ColliderFrameError(f"collider <{self.path}> has no points at time {t:g}",
                                     path=self.path, time=t)
        return np.asarray(pts, dtype=np.float64)

    def world(self, t: float, xf: UsdGeom.XformCache) -> Gf.Matrix4d:
        """The collider's local-to-world transform at t (USD's row-vector matrix)."""
        return xf.GetLocalToWorldTransform(self.prim)

    def _shape(self, t: float, xf: UsdGeom.XformCache):
        p = self.prim
        if self.kind == "Sphere":
            return shapes.Sphere(self._num(UsdGeom.Sphere(p).GetRadiusAttr(), t))
        if self.kind == "Cube":
            return shapes.Cube(self._num(UsdGeom.Cube(p).GetSizeAttr(), t))
        if self.kind in ("Capsule", "Cylinder"):
            g = UsdGeom.Capsule(p) if self.kind == "Capsule" else UsdGeom.Cylinder(p)
            cls = shapes.Capsule if self.kind == "Capsule" else shapes.Cylinder
            return cls(self._num(g.GetRadiusAttr(), t), self._num(g.GetHeightAttr(), t),
                       str(g.GetAxisAttr().Get(t)))
        return self._mesh_shape(t, xf)

    def _num(self, attr: Usd.Attribute, t: float) -> float:
        v = attr.Get(t)
        if v is None or not math.isfinite(v) or v < 0:
            raise ColliderFrameError(f"collider <{self.path}> has {attr.GetName()} = {v} at time {t:g}; "
                                     f"it must be a finite number >= 0", path=self.path, time=t)
        return float(v)

    def _mesh_shape(self, t: float, xf: UsdGeom.XformCache):
        if self._varying is None:
            mesh = UsdGeom.Mesh(self.prim)
            faces_vary = (mesh.GetFaceVertexIndicesAttr().ValueMightBeTimeVarying()
                          or mesh.GetFaceVertexCountsAttr().ValueMightBeTimeVarying())
            # a mesh whose faces change is a new shape at each sample, its points still or not
            self._varying = (self.points_deforming() or faces_vary, faces_vary)
        deforming, faces_vary = self._varying
        if not deforming and self._static_shape is not None:
            return self._static_shape
        if deforming and self._mesh_cache is not None and self._mesh_cache[0] == t:
            return self._mesh_cache[1]
        v = self.points(t, xf)
        if not np.all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(v), axis=1))[0])
            raise ColliderFrameError(f"collider <{self.path}> has a non-finite point (index {bad}: "
                                     f"{_vec(v[bad])}) at time {t:g}", path=self.path, time=t)
        if self._topology is None or faces_vary:
            self._topology = triangulate(self.prim, t)
            self._topology_info = None
            self._checked = -1
        tri = self._topology
        if self._checked != len(v) and len(tri) and (tri.max() >= len(v) or tri.min() < 0):
            raise ColliderFrameError(f"collider <{self.path}> has a face vertex index out of range "
                                     f"(0..{len(v) - 1}) at time {t:g}", path=self.path, time=t)
        self._checked = len(v)
        try:
            shape = shapes.MeshShape(v, tri, name=f"<{self.path}>", topology=self._topology_info,
                                     deforming=deforming)
        except BakeError:
            # Every face has zero area (all points coincide, or lie on a line):
            # the mesh has no inside at this time.
            raise ColliderFrameError(f"collider <{self.path}> has no face of non-zero area at time "
                                     f"{t:g} (do all its points coincide?)", path=self.path,
                                     time=t) from None
        # Closedness and winding follow the connectivity: check them once per topology.
        if self._topology_info is None:
            self._topology_info = shape.topology  # with its boundary, for the next sample
        if self._static_shape is None and self._mesh_cache is None:
            shapes.warn_mesh_quality(shape, f"<{self.path}>")  # under the caller's filters
        if deforming:
            self._mesh_cache = (t, shape)
        else:
            self._static_shape = shape
        return shape

    def pose(self, t: float) -> Posed:
        """The collider at time t, in the ground frame.

        Raises :class:`ColliderFrameError` when its data at t is unusable: a
        non-finite or singular transform, non-finite points or sizes.
        """
        if self._still is not None:
            return self._still
        known = getattr(self, "_poses", None)
        if known is not None and t in known:
            return known[t]
        xf = UsdGeom.XformCache(t)
        posed = self.posed(t, usd_matrix(self.world(t, xf)), lambda: self._shape(t, xf))
        if self._animated is None:
            self._animated = self.is_animated()
        if not self._animated:
            # nothing about it is time-varying: the same pose at every time
            self._still = posed
        elif known is not None and len(known) < POSES_KEPT:
            known[t] = posed
        return posed

    def reach_bounds(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) — a ground-frame box holding the collider at time t, as
        ``pose(t).ground_bounds`` does or larger, found without posing a mesh:
        the corners of a box around its points (:meth:`_reach_points`) under its
        transform. A split bake's plan and the sparse layout's reach take these at
        every frame and half-frame before the bake poses anything.

        Raises :class:`ColliderFrameError` where :meth:`pose` would, for what it reads.
        """
        if self.kind != "Mesh":
            return self.pose(t).ground_bounds  # an analytic pose: a few numbers, kept for the bake
        xf = UsdGeom.XformCache(t)
        m = usd_matrix(self.world(t, xf))
        if not np.all(np.isfinite(m)):
            raise ColliderFrameError(f"collider <{self.path}> has a non-finite transform at time "
                                     f"{t:g}{self._bad_op(t)}", path=self.path, time=t)
        g = fixed.affine(self._reach_points(t, xf), fixed.matmul(self.scene.to_ground, m))
        lo, hi = g.min(axis=0), g.max(axis=0)
        pad = 1e-6 * (np.abs(lo) + np.abs(hi) + (hi - lo))  # the pose's float32 points, rounded either way
        lo, hi = lo - pad, hi + pad
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ColliderFrameError(f"collider <{self.path}> is too large or too far away to pose "
                                     f"at time {t:g} (its bound overflows)", path=self.path, time=t)
        return lo, hi

    def _reach_points(self, t: float, xf: UsdGeom.XformCache) -> np.ndarray:
        """(8, 3) float64 — the corners of the box of a mesh collider's points at t, local frame."""
        if not self.points_deforming():
            if self._reach_box is None:
                self._reach_box = _corners(self._shape(t, xf).vertices)  # the static shape, made once
            return self._reach_box
        v = self.points(t, xf)
        if not np.all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(v), axis=1))[0])
            raise ColliderFrameError(f"collider <{self.path}> has a non-finite point (index {bad}: "
                                     f"{_vec(v[bad])}) at time {t:g}", path=self.path, time=t)
        return _corners(v)

    _reach_box: np.ndarray | None = None

    def poses(self, times: Iterable[float]) -> Iterator[tuple[float, Posed]]:
        """``(t, pose)`` at each of ``times`` where the collider is enabled and its
        data usable, posed as they are asked for."""
        for t in times:
            if self.enabled_at(t):
                try:
                    yield t, self.pose(t)
                except ColliderFrameError:
                    continue

    def posed(self, t: float, m: np.ndarray, shape_at) -> Posed:
        """The collider with local-to-world ``m`` ((4, 4), column vectors) and
        the shape ``shape_at()``, checked: a finite, invertible transform and a
        finite bound."""
        if not np.all(np.isfinite(m)):
            raise ColliderFrameError(f"collider <{self.path}> has a non-finite transform at time "
                                     f"{t:g}{self._bad_op(t)}", path=self.path, time=t)
        to_g = fixed.matmul(self.scene.to_ground, m)
        det = fixed.det3(to_g[:3, :3])
        if not math.isfinite(det) or abs(det) < 1e-300:
            raise ColliderFrameError(f"collider <{self.path}> has a singular (zero-scale) transform "
                                     f"at time {t:g}", path=self.path, time=t)
        shape = shape_at()
        posed = Posed(self.path, shape, to_g)
        lo, hi = posed.ground_bounds
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ColliderFrameError(f"collider <{self.path}> is too large or too far away to pose "
                                     f"at time {t:g} (its bound overflows)", path=self.path, time=t)
        if isinstance(shape, shapes.MeshShape):
            v, r = shape.vertices, to_g[:3, :3]
            # v I is v, exactly: a collider that is only moved (the usual
            # character under its SkelRoot) skips the product
            rv = v if np.array_equal(r, _EYE3) else fixed.transform(v, r)
            gv = np.empty_like(rv)
            for d in range(3):  # by column: numpy adds a (3,) row to (N, 3) slowly
                np.add(rv[:, d], to_g[d, 3], out=gv[:, d])
            posed.ground_vertices = gv
        return posed

    def _bad_op(self, t: float) -> str:
        """``": </World/Ball.xformOp:translate> = (nan, 0, 1)"``: the first
        transform op, on the collider or an ancestor, with a non-finite value at t."""
        p = self.prim
        while p and not p.IsPseudoRoot():
            xf = UsdGeom.Xformable(p)
            if xf:
                for op in xf.GetOrderedXformOps():
                    v = op.Get(t)
                    if v is None:
                        continue
                    try:
                        arr = np.asarray(v, dtype=np.float64)
                    except (TypeError, ValueError):
                        continue
                    if not np.all(np.isfinite(arr)):
                        return f": <{op.GetAttr().GetPath()}> = {_vec(arr)}"
            p = p.GetParent()
        return ""


#: An analytic collider keeps at most this many poses (a few hundred bytes each).
POSES_KEPT = 1 << 16


def _corners(v: np.ndarray) -> np.ndarray:
    """(8, 3) float64 — the corners of the box of points ``v`` (N, 3)."""
    cols = np.ascontiguousarray(np.asarray(v, dtype=np.float64).T)  # (3, N): 50 times faster than axis 0 of (N, 3)
    lo, hi = cols.min(axis=1), cols.max(axis=1)
    pick = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=bool)
    return np.where(pick, hi, lo)


def _vec(v) -> str:
    """A value for a message: ``(nan, 0, 1.5)``, or one number."""
    arr = np.asarray(v, dtype=np.float64)
    if arr.ndim == 0:
        return f"{float(arr):g}"
    return "(" + ", ".join(_vec(x) for x in arr) + ")"
