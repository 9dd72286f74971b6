"""Meshes skinned by UsdSkel, as deforming colliders.

A mesh under a SkelRoot, bound to a Skeleton (``skel:skeleton``, joint
influences or blend shapes), collides with its skinned points at each time,
fractional times included, computed by usd-core's own UsdSkel: blend shapes
first (``UsdSkel.BlendShapeQuery``), then ``SkinningQuery.ComputeSkinnedPoints``
with the binding's skinning method and ``geomBindTransform``. Skinned points
are in skeleton space; they are taken into the mesh's own frame exactly as
``UsdSkel.BakeSkinning`` writes them (``skelLocalToWorld *
inv(meshLocalToWorld)``, float32 points), so that a bake of a skinned stage
and a bake of its BakeSkinning copy agree bit for bit at the frames the copy
holds. A rigidly bound mesh (constant joint influences) keeps its points and
moves as a whole by ``ComputeSkinnedTransform``.
"""

from __future__ import annotations

import time

import numpy as np
from pxr import Gf, Tf, Usd, UsdGeom, UsdSkel

from ..core import fixed
from ..errors import ColliderFrameError, SceneError
from .gprims import ColliderGprim, _corners
from .scene import Scene, _ancestors_static

_PROXIES = Usd.TraverseInstanceProxies()
_IDENTITY = np.eye(4)


class SkelBindings:
    """The UsdSkel bindings of the SkelRoots met while finding colliders: one
    ``UsdSkel.Cache``, each SkelRoot populated once."""

    def __init__(self):
        self.cache = UsdSkel.Cache()
        self._roots: dict[str, dict[str, tuple]] = {}

    def binding(self, prim: Usd.Prim) -> tuple | None:
        """(skeleton query, skinning query, skeleton prim) of a mesh that
        UsdSkel deforms, or None. Raises SceneError for a binding that can never be computed."""
        root = UsdSkel.Root.Find(prim)
        if not root:
            return None
        key = str(root.GetPrim().GetPath())
        if key not in self._roots:
            self._roots[key] = self._populate(root)
        return self._roots[key].get(str(prim.GetPath()))

    def _populate(self, root: UsdSkel.Root) -> dict:
        where = f"SkelRoot <{root.GetPrim().GetPath()}>"
        for p in Usd.PrimRange(root.GetPrim(), _PROXIES):
            if p.IsA(UsdSkel.Skeleton):
                check_skeleton(UsdSkel.Skeleton(p))
            elif p.IsA(UsdGeom.Imageable) and p.HasAPI(UsdSkel.BindingAPI):
                rel = UsdSkel.BindingAPI(p).GetSkeletonRel()
                for target in rel.GetForwardedTargets() if rel else []:
                    skel = p.GetStage().GetPrimAtPath(target)
                    if not skel or not skel.IsA(UsdSkel.Skeleton):
                        raise SceneError(f"<{p.GetPath()}> is bound (skel:skeleton) to <{target}>, "
                                         f"which is not a Skeleton in {where}")
        with Tf.DiagnosticTrap() as trap:
            self.cache.Populate(root, _PROXIES)
            found = self.cache.ComputeSkelBindings(root, _PROXIES)
            _raise_trapped(trap, SceneError, f"{where}: UsdSkel cannot read its bindings")
        out = {}
        for b in found:
            skel_query = self.cache.GetSkelQuery(b.GetSkeleton())
            for q in b.GetSkinningTargets():
                if q.HasJointInfluences() or q.HasBlendShapes():
                    # The skeleton's own prim (an instance proxy inside an
                    # instance), for its world transform: the query's prim
                    # is the prototype's, shared by every instance.
                    out[str(q.GetPrim().GetPath())] = (skel_query, q, b.GetSkeleton().GetPrim())
        return out


def check_skeleton(skel: UsdSkel.Skeleton) -> None:
    """SceneError for a skeleton that can never pose its joints: no joints,
    transforms of the wrong count, an animation source that is no
    SkelAnimation or lacks translations, rotations or scales."""
    name = f"skeleton <{skel.GetPrim().GetPath()}>"
    joints = skel.GetJointsAttr().Get() or []
    if len(joints) == 0:
        raise SceneError(f"{name} has no joints (skel:joints / joints is empty); "
                         f"a skinned mesh needs the joints it is bound to")
    for attr in (skel.GetBindTransformsAttr(), skel.GetRestTransformsAttr()):
        if attr.HasAuthoredValue():
            n = len(attr.Get() or [])
            if n != len(joints):
                raise SceneError(f"{name} has {n} {attr.GetName()} for {len(joints)} joints; "
                                 f"it needs one per joint")
    rel = UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSourceRel()
    targets = rel.GetForwardedTargets() if rel else []
    if not targets:
        if not skel.GetRestTransformsAttr().HasAuthoredValue():
            raise SceneError(f"{name} has no animation (skel:animationSource) and no "
                             f"restTransforms: its joints have no pose")
        return
    anim = skel.GetPrim().GetStage().GetPrimAtPath(targets[0])
    if not anim or not anim.IsA(UsdSkel.Animation):
        raise SceneError(f"{name}: skel:animationSource targets <{targets[0]}>, which is not "
                         f"a SkelAnimation")
    a = UsdSkel.Animation(anim)
    for attr in (a.GetTranslationsAttr(), a.GetRotationsAttr(), a.GetScalesAttr()):
        if not attr.HasValue():
            raise SceneError(f"animation <{anim.GetPath()}> of {name} has no {attr.GetName()}; "
                             f"UsdSkel needs translations, rotations and scales to pose joints")


def _raise_trapped(trap: Tf.DiagnosticTrap, error, what: str, **kw) -> None:
    """Turn USD's own warnings and errors, trapped, into one line of ours."""
    found = list(trap.GetErrors()) + list(trap.GetWarnings())
    trap.Clear()
    if found:
        reason = " ".join(str(found[0].commentary).split())
        raise error(f"{what}: {reason}", **kw)


class SkinnedGprim(ColliderGprim):
    """A mesh deformed by UsdSkel: its skinned points at each (fractional) time,
    or, bound rigidly, its own points moved as a whole."""

    def __init__(self, scene: Scene, prim: Usd.Prim, skel_query: UsdSkel.SkeletonQuery,
                 skinning: UsdSkel.SkinningQuery, skel_prim: Usd.Prim):
        super().__init__(scene, prim)
        self.skel_query, self.skinning = skel_query, skinning
        self.skel_prim = skel_prim
        self.rigid = skinning.IsRigidlyDeformed() and skinning.HasJointInfluences()
        self.anim = skel_query.GetAnimQuery()
        self._blend = None
        if skinning.HasBlendShapes() and self.anim:
            q = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
            self._blend = (q, q.ComputeBlendShapePointIndices(), q.ComputeSubShapePointOffsets())
        n = len(skinning.GetJointOrder() or []) or len(skel_query.GetJointOrder())
        self._joints = n
        self._influences_vary = (skinning.GetJointIndicesPrimvar().ValueMightBeTimeVarying()
                                 or skinning.GetJointWeightsPrimvar().ValueMightBeTimeVarying())
        if skinning.HasJointInfluences() and not self._influences_vary:
            self._check_influences(None)

    def is_animated(self) -> bool:
        anim = self.anim
        return (super().is_animated() or not _ancestors_static(self.skel_prim)
                or bool(anim) and (anim.JointTransformsMightBeTimeVarying()
                                   or self._blend is not None and anim.BlendShapeWeightsMightBeTimeVarying())
                or self._influences_vary)

    def points_deforming(self) -> bool:
        if self.rigid:
            return (super().points_deforming() or self._blend is not None
                    and self.anim.BlendShapeWeightsMightBeTimeVarying())
        return self.is_animated()

    def _check_influences(self, t: float | None) -> None:
        """Joint indices in range of the binding's joints: SceneError when
        they never change, ColliderFrameError at time t when they do."""
        tc = Usd.TimeCode.Default() if t is None else t
        idx = self.skinning.GetJointIndicesPrimvar().ComputeFlattened(tc)
        idx = np.asarray(idx if idx is not None else [], dtype=np.int64)
        bad = np.flatnonzero((idx < 0) | (idx >= self._joints))
        if len(bad):
            at = "" if t is None else f" at time {t:g}"
            msg = (f"skinned mesh <{self.path}> has joint index {idx[bad[0]]} (primvars:skel:jointIndices"
                   f"[{bad[0]}]){at}, out of range of its {self._joints} joints (0..{self._joints - 1})")
            if t is None:
                raise SceneError(msg)
            raise ColliderFrameError(msg, path=self.path, time=t)

    def _transforms(self, t: float) -> Gf.Matrix4d:
        """The skinning transforms at t: finite, one per joint."""
        with Tf.DiagnosticTrap() as trap:
            xforms = self.skel_query.ComputeSkinningTransforms(t)
            _raise_trapped(trap, ColliderFrameError, f"skeleton <{self.skel_prim.GetPath()}> of "
                           f"<{self.path}> cannot pose its joints at time {t:g}", path=self.path, time=t)
        m = np.asarray(xforms if xforms is not None else [], dtype=np.float64).reshape(-1, 16)
        if len(m) == 0:
            raise ColliderFrameError(f"skeleton <{self.skel_prim.GetPath()}> of <{self.path}> has no "
                                     f"joint transforms at time {t:g}", path=self.path, time=t)
        bad = np.flatnonzero(~np.all(np.isfinite(m), axis=1))
        if len(bad):
            joint = self.skel_query.GetJointOrder()[int(bad[0])]
            src = f" (animation <{self.anim.GetPrim().GetPath()}>)" if self.anim else ""
            raise ColliderFrameError(f"skeleton <{self.skel_prim.GetPath()}> of <{self.path}> has a "
                                     f"non-finite transform for joint {joint!r} at time {t:g}{src}",
                                     path=self.path, time=t)
        if self._influences_vary:
            self._check_influences(t)
        return xforms

    def _blended(self, t: float, pts) -> None:
        """Apply the blend shapes' weights at t to ``pts`` (in place), as UsdSkel does."""
        if self._blend is None:
            return
        query, point_indices, offsets = self._blend
        weights = self.anim.ComputeBlendShapeWeights(t)
        mapped = self.skinning.GetBlendShapeMapper().Remap(weights) if weights else None
        if mapped is None:
            return
        sub = query.ComputeSubShapeWeights(mapped)
        if sub and not query.ComputeDeformedPoints(*sub, point_indices, offsets, pts):
            raise ColliderFrameError(f"skinned mesh <{self.path}>: its blend shapes do not fit its "
                                     f"points at time {t:g}", path=self.path, time=t)

    def _reach_points(self, t: float, xf: UsdGeom.XformCache) -> np.ndarray:
        """Points whose box holds the skinned points at t, without skinning them: each joint's
        box of the bind-space points it influences, under that joint's skinning transform.
        Linear blend skinning with weights summing to 1 puts every point in the hull of its
        joints' images of it, so the boxes' corners hold it. A mesh skinned otherwise (dual
        quaternions, blend shapes, weights not summing to 1, time-varying rest points or
        influences) has its points skinned instead."""
        boxes = self._joint_boxes()
        if boxes is None:
            return super()._reach_points(t, xf)
        joints, corners = boxes
        m = np.asarray(self._transforms(t), dtype=np.float64).reshape(-1, 4, 4)[joints]  # row vectors
        # each corner times its joint's matrix, term by term in a fixed order (no BLAS: docs/numerics.md)
        skel = (corners[..., 0, None] * m[:, None, 0, :3] + corners[..., 1, None] * m[:, None, 1, :3]
                + corners[..., 2, None] * m[:, None, 2, :3] + m[:, None, 3, :3]).reshape(-1, 3)
        to_mesh = np.array(xf.GetLocalToWorldTransform(self.skel_prim)
                           * xf.GetLocalToWorldTransform(self.prim).GetInverse(), dtype=np.float64)
        return _corners(fixed.affine(skel, to_mesh.T))  # (USD's row-vector matrix, transposed)

    _boxes: tuple | None = None

    def _joint_boxes(self):
        """(skeleton joint index (J,), bind-space box corners (J, 8, 3)) of the joints with
        influence, made once; None where :meth:`_reach_points` skins the points instead."""
        if self._boxes is None:
            self._boxes = (False,)
            sk = self.skinning
            if (self.rigid or not sk.HasJointInfluences() or self._blend is not None or self._influences_vary
                    or str(sk.GetSkinningMethod()) != "classicLinear"
                    or UsdGeom.Mesh(self.prim).GetPointsAttr().ValueMightBeTimeVarying()):
                return None
            pts = UsdGeom.Mesh(self.prim).GetPointsAttr().Get()
            idx = sk.GetJointIndicesPrimvar().ComputeFlattened()
            wts = sk.GetJointWeightsPrimvar().ComputeFlattened()
            k = sk.GetNumInfluencesPerComponent()
            if pts is None or idx is None or wts is None or not len(pts) or len(idx) != len(pts) * k \
                    or len(wts) != len(idx):
                return None
            w = np.asarray(wts, dtype=np.float64).reshape(-1, k)
            if not np.allclose(w.sum(axis=1), 1.0, rtol=0, atol=1e-6) or (w < 0).any():
                return None
            bind = np.array(sk.GetGeomBindTransform(), dtype=np.float64)
            p = fixed.affine(np.asarray(pts, dtype=np.float64), bind.T)
            order = sk.GetJointOrder()
            names = list(self.skel_query.GetJointOrder())
            to_skel = (np.array([names.index(n) for n in order]) if order else np.arange(len(names)))
            j = np.asarray(idx, dtype=np.int64).reshape(-1, k)
            on = w > 0
            point = np.broadcast_to(np.arange(len(p))[:, None], j.shape)[on]
            joint = to_skel[j[on]]
            sort = np.argsort(joint, kind="stable")
            joint, point = joint[sort], point[sort]
            starts = np.flatnonzero(np.r_[True, joint[1:] != joint[:-1]])
            lo = np.minimum.reduceat(p[point], starts, axis=0)
            hi = np.maximum.reduceat(p[point], starts, axis=0)
            pick = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=bool)
            self._boxes = (joint[starts], np.where(pick[None], hi[:, None], lo[:, None]))
        return None if len(self._boxes) == 1 else self._boxes

    def points(self, t: float, xf: UsdGeom.XformCache) -> np.ndarray:
        t0 = time.perf_counter()
        try:
            return self._skinned_points(t, xf)
        finally:
            self.skinning_seconds += time.perf_counter() - t0

    def _skinned_points(self, t: float, xf: UsdGeom.XformCache) -> np.ndarray:
        pts = UsdGeom.Mesh(self.prim).GetPointsAttr().Get(t)
        if pts is None or len(pts) == 0:
            raise ColliderFrameError(f"collider <{self.path}> has no points at time {t:g}",
                                     path=self.path, time=t)
        self._blended(t, pts)
        if self.rigid or not self.skinning.HasJointInfluences():
            return np.asarray(pts, dtype=np.float64)
        xforms = self._transforms(t)
        with Tf.DiagnosticTrap() as trap:
            ok = self.skinning.ComputeSkinnedPoints(xforms, pts, t)
            _raise_trapped(trap, ColliderFrameError, f"skinned mesh <{self.path}> cannot be skinned "
                           f"at time {t:g}", path=self.path, time=t)
        if not ok:
            raise ColliderFrameError(f"skinned mesh <{self.path}> cannot be skinned at time {t:g}",
                                     path=self.path, time=t)
        # Skel space to the mesh's frame, as BakeSkinning computes it: each
        # component in double in GfMatrix4d::Transform's order, then float.
        # The usual rig (skeleton and mesh under one SkelRoot, neither with a
        # transform of its own) has the identity here, and x*1 + y*0 + z*0 + 0
        # is x: the float points are the answer.
        p = np.asarray(pts, dtype=np.float32)
        m = np.array(xf.GetLocalToWorldTransform(self.skel_prim)
                     * xf.GetLocalToWorldTransform(self.prim).GetInverse(), dtype=np.float64)
        if np.array_equal(m, _IDENTITY):
            return p.astype(np.float64)
        p = p.astype(np.float64)
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        out = np.empty_like(p)
        for i in range(3):
            out[:, i] = x * m[0, i] + y * m[1, i] + z * m[2, i] + m[3, i]
        return out.astype(np.float32).astype(np.float64)

    def world(self, t: float, xf: UsdGeom.XformCache) -> Gf.Matrix4d:
        if not self.rigid:
            return super().world(t, xf)
        skinned = self.skinning.ComputeSkinnedTransform(self._transforms(t), t)
        if skinned is None:
            raise ColliderFrameError(f"rigidly skinned mesh <{self.path}> cannot be posed at time "
                                     f"{t:g}", path=self.path, time=t)
        # As BakeSkinning authors it (a local xformOp:transform under the
        # parent), then composed with the parent as the XformCache would.
        parent = xf.GetParentToWorldTransform(self.prim)
        return (skinned * xf.GetLocalToWorldTransform(self.skel_prim) * parent.GetInverse()) * parent
