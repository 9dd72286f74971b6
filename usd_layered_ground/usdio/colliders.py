"""The colliders of the input stage, posed on demand in the ground frame.

:func:`find_colliders` picks them (``--collider``, LayeredGroundColliderAPI,
or every gprim that moves or reaches into the layer volume);
:class:`ColliderSource` poses one at any, also fractional, timecode.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from ..core import shapes
from ..core.collision import Posed
from ..errors import BakeError, ColliderFrameError, SceneError
from . import tokens
from .parameters import collider_enabled
from .scene import Scene, _ancestors_static, _in_output, _range_to_ground, triangulate, usd_matrix

IMPLICIT = ("Sphere", "Cube", "Capsule", "Cylinder")
SUPPORTED = IMPLICIT + ("Mesh",)



class ColliderSource:
    """One collider prim, posed on demand at any (fractional) timecode."""

    def __init__(self, scene: Scene, prim: Usd.Prim):
        self.scene = scene
        self.prim = prim
        self.path = str(prim.GetPath())
        self.kind = prim.GetTypeName()
        self._mesh_cache: tuple[float, object] | None = None
        self._static_shape = None
        self._topology = None
        self._topology_info = None

    def __repr__(self) -> str:
        return f"<{self.path}>"

    def shape_attrs(self) -> list[Usd.Attribute]:
        names = {"Sphere": ["radius"], "Cube": ["size"], "Capsule": ["radius", "height", "axis"],
                 "Cylinder": ["radius", "height", "axis"], "Mesh": ["points"]}[self.kind]
        return [self.prim.GetAttribute(n) for n in names]

    def is_animated(self) -> bool:
        return (not _ancestors_static(self.prim)
                or any(a.ValueMightBeTimeVarying() for a in self.shape_attrs()))

    def _shape(self, t: float):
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
        return self._mesh_shape(t)

    def _num(self, attr: Usd.Attribute, t: float) -> float:
        v = attr.Get(t)
        if v is None or not math.isfinite(v) or v < 0:
            raise ColliderFrameError(f"collider <{self.path}> has {attr.GetName()} = {v} at time {t:g}; "
                                     f"it must be a finite number >= 0", path=self.path, time=t)
        return float(v)

    def _mesh_shape(self, t: float):
        attr = UsdGeom.Mesh(self.prim).GetPointsAttr()
        deforming = attr.ValueMightBeTimeVarying()
        if not deforming and self._static_shape is not None:
            return self._static_shape
        if deforming and self._mesh_cache is not None and self._mesh_cache[0] == t:
            return self._mesh_cache[1]
        pts = attr.Get(t)
        if pts is None or len(pts) == 0:
            raise ColliderFrameError(f"collider <{self.path}> has no points at time {t:g}",
                                     path=self.path, time=t)
        v = np.asarray(pts, dtype=np.float64)
        if not np.all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(v), axis=1))[0])
            raise ColliderFrameError(f"collider <{self.path}> has a non-finite point (index {bad}: "
                                     f"{_vec(v[bad])}) at time {t:g}", path=self.path, time=t)
        if self._topology is None or UsdGeom.Mesh(self.prim).GetFaceVertexIndicesAttr().ValueMightBeTimeVarying():
            self._topology = triangulate(self.prim, t)
            self._topology_info = None
        tri = self._topology
        if len(tri) and (tri.max() >= len(v) or tri.min() < 0):
            raise ColliderFrameError(f"collider <{self.path}> has a face vertex index out of range "
                                     f"(0..{len(v) - 1}) at time {t:g}", path=self.path, time=t)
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
            self._topology_info = shapes.Topology(shape.watertight, shape.flipped)
        if self._static_shape is None and self._mesh_cache is None:
            with warnings.catch_warnings():
                warnings.simplefilter("default")
                shapes.warn_mesh_quality(shape, f"<{self.path}>")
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
        m = usd_matrix(UsdGeom.XformCache(t).GetLocalToWorldTransform(self.prim))
        if not np.all(np.isfinite(m)):
            raise ColliderFrameError(f"collider <{self.path}> has a non-finite transform at time "
                                     f"{t:g}{self._bad_op(t)}", path=self.path, time=t)
        to_g = self.scene.to_ground @ m
        det = np.linalg.det(to_g[:3, :3])
        if not math.isfinite(det) or abs(det) < 1e-300:
            raise ColliderFrameError(f"collider <{self.path}> has a singular (zero-scale) transform "
                                     f"at time {t:g}", path=self.path, time=t)
        shape = self._shape(t)
        posed = Posed(self.path, shape, to_g)
        lo, hi = posed.ground_bounds
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ColliderFrameError(f"collider <{self.path}> is too large or too far away to pose "
                                     f"at time {t:g} (its bound overflows)", path=self.path, time=t)
        if self.kind == "Mesh":
            v = shape.vertices
            posed.ground_vertices = v @ to_g[:3, :3].T + to_g[:3, 3]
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


def _vec(v) -> str:
    """A value for a message: ``(nan, 0, 1.5)``, or one number."""
    arr = np.asarray(v, dtype=np.float64)
    if arr.ndim == 0:
        return f"{float(arr):g}"
    return "(" + ", ".join(_vec(x) for x in arr) + ")"


def find_colliders(scene: Scene, names: list[str] | None, times: list[float],
                   volume: tuple[np.ndarray, np.ndarray]) -> list[ColliderSource]:
    """The colliders to bake: the named prims, used as named; or else every prim
    whose ``layeredGround:enabled`` is true (LayeredGroundColliderAPI), and every
    other gprim that moves or reaches into the layer volume ``(lo, hi)`` (ground
    frame) at some frame, unless its ``layeredGround:enabled`` is false."""
    stage = scene.stage
    if names:
        out = []
        for n in names:
            prim = stage.GetPrimAtPath(n) if Sdf.Path.IsValidPathString(n) else None
            if not prim:
                raise SceneError(f"--collider <{n}>: no such prim in @{scene.path}@")
            if prim.GetTypeName() not in SUPPORTED:
                raise SceneError(f"--collider <{n}> is a {prim.GetTypeName() or 'typeless prim'}; "
                                 f"supported: {', '.join(SUPPORTED)}")
            if n == scene.ground.path:
                raise SceneError(f"--collider <{n}> is the ground itself")
            out.append(ColliderSource(scene, prim))
        return out
    out = []
    lo, hi = volume
    for prim in stage.Traverse():
        path = str(prim.GetPath())
        if path in (scene.ground.path, scene.ground.rest_mesh) or _in_output(path):
            continue
        enabled = collider_enabled(prim)
        if enabled is False:  # layeredGround:enabled = false: left out
            continue
        if enabled:  # included, whether or not detection would find it
            if prim.GetTypeName() not in SUPPORTED:
                raise SceneError(f"<{path}> has {tokens.COLLIDER_API} enabled but is a "
                                 f"{prim.GetTypeName() or 'typeless prim'}; supported: "
                                 f"{', '.join(SUPPORTED)}")
            out.append(ColliderSource(scene, prim))
            continue
        if not prim.IsA(UsdGeom.Gprim):
            continue
        if UsdGeom.Imageable(prim).ComputePurpose() == UsdGeom.Tokens.guide:
            continue
        if prim.GetTypeName() not in SUPPORTED:
            src_animated = not _ancestors_static(prim)
            if src_animated:
                warnings.warn(f"<{path}> is a {prim.GetTypeName()}, which cannot collide "
                              f"(supported: {', '.join(SUPPORTED)}); it is ignored", stacklevel=2)
            continue
        src = ColliderSource(scene, prim)
        if src.is_animated() or _reaches(scene, prim, times[0], lo, hi):
            out.append(src)
    if not out:
        raise SceneError(f"no collider found in @{scene.path}@: no gprim moves or reaches into "
                         f"the ground <{scene.ground.path}>; name one with --collider PRIM or "
                         f"apply {tokens.COLLIDER_API}")
    return out


def _reaches(scene: Scene, prim: Usd.Prim, t: float, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether the prim's world bound at time t overlaps the box (lo, hi), ground frame."""
    cache = UsdGeom.BBoxCache(t, [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
    rng = cache.ComputeWorldBound(prim).ComputeAlignedRange()
    if rng.IsEmpty():
        return False
    a, b = _range_to_ground(scene, rng)
    return bool(np.all(a <= hi) and np.all(b >= lo))
