"""PointInstancer instances as colliders: one gprim per instance (and per
collidable gprim of its prototype), each at its own transform.

One gprim per instance, not one per prototype with many transforms: the
bake keys a collider's previous pose, velocity, sub-steps, motion case and
``--skip-bad-frames`` record by its name, and the instances of a herd move
each on its own. The instancer's transforms are computed once per time for
all its instances, and the instances of one prototype gprim share its shape
(one mesh, one inside-test structure).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
from pxr import Gf, Usd, UsdGeom

from ..errors import ColliderFrameError
from .gprims import ColliderGprim
from .scene import Scene, _ancestors_static

#: Times whose instance transforms an instancer keeps (a frame and its sub-steps).
_KEEP = 16

_INSTANCER_ATTRS = ("positions", "orientations", "scales", "protoIndices", "velocities",
                    "angularVelocities", "accelerations")


class Instancer:
    """A PointInstancer's instance transforms, computed once per time."""

    def __init__(self, prim: Usd.Prim):
        self.prim = prim
        self.pi = UsdGeom.PointInstancer(prim)
        self.path = str(prim.GetPath())
        self._at: OrderedDict[float, tuple] = OrderedDict()

    def is_animated(self) -> bool:
        return not _ancestors_static(self.prim) or any(
            a.ValueMightBeTimeVarying() for n in _INSTANCER_ATTRS if (a := self.prim.GetAttribute(n)))

    def prototypes(self) -> list[Usd.Prim]:
        stage = self.prim.GetStage()
        return [stage.GetPrimAtPath(p) for p in self.pi.GetPrototypesRel().GetForwardedTargets()]

    def at(self, t: float) -> tuple:
        """(instance transforms (VtMatrix4dArray, prototype root to instancer,
        mask ignored), prototype indices (N,) int) at time t."""
        got = self._at.get(t)
        if got is None:
            xf = self.pi.ComputeInstanceTransformsAtTime(t, t, UsdGeom.PointInstancer.IncludeProtoXform,
                                                         UsdGeom.PointInstancer.IgnoreMask)
            idx = np.asarray(self.pi.GetProtoIndicesAttr().Get(t) or [], dtype=np.int64)
            got = (xf if xf is not None else [], idx)
            self._at[t] = got
            if len(self._at) > _KEEP:
                self._at.popitem(last=False)
        return got

    def visible(self, t: float) -> np.ndarray:
        """(N,) bool — the instances not masked (invisibleIds, inactiveIds) at t."""
        n = len(self.at(t)[1])
        mask = self.pi.ComputeMaskAtTime(t)
        return np.ones(n, dtype=bool) if not mask else np.asarray(mask, dtype=bool)[:n]


class InstanceGprim(ColliderGprim):
    """One gprim of one PointInstancer instance: the prototype gprim's shape
    (shared by every instance, ``proto``) at the instance's transform."""

    def __init__(self, scene: Scene, instancer: Instancer, index: int, proto_index: int,
                 proto_root: Usd.Prim, proto: ColliderGprim):
        rel = proto.prim.GetPath().MakeRelativePath(proto_root.GetPath())
        name = f"{instancer.path}.instance[{index}]" + ("" if str(rel) == "." else f"/{rel}")
        super().__init__(scene, proto.prim, name)
        self.instancer, self.index, self.proto_index = instancer, index, proto_index
        self.proto_root, self.proto = proto_root, proto

    def is_animated(self) -> bool:
        return self.instancer.is_animated() or self.proto.is_animated()

    def points_deforming(self) -> bool:
        return self.proto.points_deforming()

    def _shape(self, t: float, xf: UsdGeom.XformCache):
        return self.proto._shape(t, xf)

    def _reach_points(self, t: float, xf: UsdGeom.XformCache):
        return self.proto._reach_points(t, xf)

    def world(self, t: float, xf: UsdGeom.XformCache) -> Gf.Matrix4d:
        xforms, protos = self.instancer.at(t)
        if self.index >= len(xforms) or self.index >= len(protos):
            raise ColliderFrameError(f"collider <{self.path}>: the PointInstancer <{self.instancer.path}> "
                                     f"has {len(protos)} instances at time {t:g}, no instance "
                                     f"[{self.index}]", path=self.path, time=t)
        if protos[self.index] != self.proto_index:
            raise ColliderFrameError(f"collider <{self.path}>: instance [{self.index}] of "
                                     f"<{self.instancer.path}> is of prototype {protos[self.index]} at "
                                     f"time {t:g}, not {self.proto_index} as at the first frame",
                                     path=self.path, time=t)
        inner = (Gf.Matrix4d(1) if self.proto.prim == self.proto_root
                 else xf.ComputeRelativeTransform(self.proto.prim, self.proto_root)[0])
        return inner * xforms[self.index] * xf.GetLocalToWorldTransform(self.instancer.prim)
