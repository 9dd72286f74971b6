"""Which gprims under a prim collide: groups, purpose, instance proxies,
skinned meshes and PointInstancer instances.

A group (a SkelRoot, an Xform, a referenced asset's root, an instanceable
prim, a PointInstancer, ...) stands for every collidable gprim under it,
instance proxies included. Purpose decides between a model's render and
proxy geometry, per *model*: the nearest ancestor that is a model (kind),
a SkelRoot, an instance, a referenced or payloaded prim, a top-level prim,
or the group named. ``guide`` geometry never collides. The rules
(:data:`PURPOSE_RULES`):

``proxy-if-present`` (the default)
    ``proxy`` gprims collide; ``render`` gprims collide only in a model that
    has no ``proxy`` gprim.
``render``
    ``render`` gprims collide, ``proxy`` gprims do not.

Gprims of the default purpose always collide.
"""

from __future__ import annotations

import warnings

from pxr import Usd, UsdGeom, UsdSkel

from ..errors import ParameterError, SceneError
from ..usd.parameters import collider_enabled
from .gprims import SUPPORTED, ColliderGprim
from .instancing import Instancer, InstanceGprim
from .scene import Scene, _ancestors_static
from .purpose import PURPOSE_RULES
from .skinning import SkelBindings, SkinnedGprim

_PROXIES = Usd.TraverseInstanceProxies()


def _model_root(prim: Usd.Prim, boundary: Usd.Prim | None) -> Usd.Prim:
    """The model a gprim belongs to, for the purpose rule."""
    p = prim.GetParent()
    while p and not p.IsPseudoRoot():
        if (p == boundary or p.GetParent().IsPseudoRoot() or p.IsModel() or p.IsA(UsdSkel.Root)
                or p.IsInstance() or p.HasAuthoredReferences() or p.HasAuthoredPayloads()):
            return p
        p = p.GetParent()
    return prim


class Collector:
    """Builds collider gprims, sharing the UsdSkel cache, the PointInstancers'
    transforms and the purpose answers of one find."""

    def __init__(self, scene: Scene, t0: float, purpose: str = "proxy-if-present"):
        if purpose not in PURPOSE_RULES:
            raise ParameterError(f"collider purpose {purpose!r}: must be one of {', '.join(PURPOSE_RULES)}")
        self.scene, self.t0, self.purpose = scene, t0, purpose
        self.skel = SkelBindings()
        self._has_proxy: dict[str, bool] = {}
        self._protos: dict[str, ColliderGprim] = {}

    # -- purpose ----------------------------------------------------------
    def purpose_collides(self, prim: Usd.Prim, boundary: Usd.Prim | None = None) -> bool:
        purpose = UsdGeom.Imageable(prim).ComputePurpose()
        if purpose == UsdGeom.Tokens.default_:
            return True
        if purpose == UsdGeom.Tokens.guide:
            return False
        if self.purpose == "render":
            return purpose == UsdGeom.Tokens.render
        if purpose == UsdGeom.Tokens.proxy:
            return True
        return not self._model_has_proxy(_model_root(prim, boundary))

    def _model_has_proxy(self, root: Usd.Prim) -> bool:
        key = str(root.GetPath())
        if key not in self._has_proxy:
            self._has_proxy[key] = any(
                p.IsA(UsdGeom.Gprim) and UsdGeom.Imageable(p).ComputePurpose() == UsdGeom.Tokens.proxy
                for p in Usd.PrimRange(root, _PROXIES))
        return self._has_proxy[key]

    # -- gprims -----------------------------------------------------------
    def gprim(self, prim: Usd.Prim) -> ColliderGprim:
        """A supported gprim as a collider: skinned when UsdSkel deforms it."""
        if prim.IsA(UsdGeom.Mesh):
            bound = self.skel.binding(prim)
            if bound is not None:
                return SkinnedGprim(self.scene, prim, *bound)
        return ColliderGprim(self.scene, prim)

    def instances(self, prim: Usd.Prim) -> list[InstanceGprim]:
        """Every collidable gprim of every instance of a PointInstancer that is
        not masked at the first frame."""
        inst = Instancer(prim)
        t0 = self.t0
        _, protos = inst.at(t0)
        visible = inst.visible(t0)
        per_proto = []
        for root in inst.prototypes():
            gprims = [self._proto(p) for p in self._collidable(root, root, warn=False)] if root else []
            per_proto.append((root, gprims))
        out = []
        for i, k in enumerate(protos):
            if 0 <= k < len(per_proto) and visible[i]:
                root, gprims = per_proto[k]
                out += [InstanceGprim(self.scene, inst, i, int(k), root, g) for g in gprims]
        return out

    def _proto(self, prim: Usd.Prim) -> ColliderGprim:
        key = str(prim.GetPath())
        if key not in self._protos:
            self._protos[key] = ColliderGprim(self.scene, prim)
        return self._protos[key]

    def group(self, prim: Usd.Prim, *, skip: set[str] = frozenset()) -> list[ColliderGprim]:
        """Every collidable gprim under ``prim`` (itself included), as colliders."""
        if prim.IsA(UsdGeom.PointInstancer):
            return self.instances(prim)
        out = []
        for p in self._collidable(prim, prim, skip=skip):
            out += self.instances(p) if p.IsA(UsdGeom.PointInstancer) else [self.gprim(p)]
        return out

    def _collidable(self, top: Usd.Prim, boundary: Usd.Prim, *, skip=frozenset(), warn=True):
        """The supported gprims (and PointInstancers) under ``top`` that collide
        by purpose and are not disabled; prototypes under an instancer are
        its own."""
        it = iter(Usd.PrimRange(top, _PROXIES))
        for p in it:
            if str(p.GetPath()) in skip:
                it.PruneChildren()
                continue
            if p.IsA(UsdGeom.PointInstancer):
                it.PruneChildren()
                if collider_enabled(p) is not False:
                    yield p
                continue
            if not p.IsA(UsdGeom.Gprim) or collider_enabled(p) is False:
                continue
            if not self.purpose_collides(p, boundary):
                continue
            if p.GetTypeName() not in SUPPORTED:
                if warn and not _ancestors_static(p):
                    unsupported(p)
                continue
            yield p


def unsupported(prim: Usd.Prim) -> None:
    warnings.warn(f"<{prim.GetPath()}> is a {prim.GetTypeName()}, which cannot collide "
                  f"(supported: {', '.join(SUPPORTED)}); it is ignored", stacklevel=3)


def describe(prim: Usd.Prim) -> str:
    return prim.GetTypeName() or "typeless prim"


def empty_group(what: str, prim: Usd.Prim) -> SceneError:
    return SceneError(f"{what} is a {describe(prim)} with no collidable gprim under it "
                      f"(supported: {', '.join(SUPPORTED)}, and PointInstancers of them; "
                      f"purpose guide never collides)")
