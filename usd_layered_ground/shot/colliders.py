"""The colliders of the input stage, posed on demand in the ground frame.

:func:`find_colliders` picks them (``--collider``, LayeredGroundColliderAPI,
or every gprim that moves or reaches into the layer volume), looking through
instance proxies and into PointInstancers, and taking meshes skinned by
UsdSkel as deforming colliders; a group (an Xform, a SkelRoot, an asset's
root, an instance) stands for the collidable gprims under it, purpose
honoured (:mod:`.groups`). Each :class:`ColliderGprim` poses one collider at
any, also fractional, timecode.
"""

from __future__ import annotations

import re

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from ..errors import SceneError
from ..usd import tokens
from ..usd.parameters import collider_enabled
from .gprims import IMPLICIT, SUPPORTED, ColliderGprim
from .groups import Collector, describe, empty_group, unsupported
from .instancing import InstanceGprim
from .purpose import PURPOSE_RULES
from .scene import Scene, _ancestors_static, _in_output, _range_to_ground
from .skinning import SkinnedGprim
from .units import warn_of_foreign_units
from .visibility import Visibility

__all__ = ["ColliderGprim", "SkinnedGprim", "InstanceGprim", "find_colliders", "PURPOSE_RULES",
           "IMPLICIT", "SUPPORTED"]


def find_colliders(scene: Scene, names: list[str] | None, times: list[float],
                   volume: tuple[np.ndarray, np.ndarray], *,
                   purpose: str = "proxy-if-present") -> list[ColliderGprim]:
    """The colliders to bake: the named prims, used as named (a group: every
    collidable gprim under it); or else every prim whose
    ``layeredGround:enabled`` is true (LayeredGroundColliderAPI), and every
    other gprim that moves or reaches into the layer volume ``(lo, hi)``
    (ground frame) at the first frame, unless its ``layeredGround:enabled``
    is false. ``purpose`` picks between render and proxy geometry
    (:data:`PURPOSE_RULES`, :mod:`.groups`). A collider invisible at every
    frame is left out, and each one told the frames it is invisible at
    (:mod:`.visibility`), with a warning."""
    col, vis = Collector(scene, times[0], purpose), Visibility(times)
    out = _named(scene, col, names) if names else _detected(scene, col, times, volume, vis)
    seen, unique = set(), []
    for src in out:
        if src.path not in seen:
            seen.add(src.path)
            unique.append(src)
    kept = vis.apply(unique)
    if unique and not kept:
        some = ", ".join(f"<{s.path}>" for s in unique[:3]) + (", ..." if len(unique) > 3 else "")
        raise SceneError(f"no collider to bake in @{scene.path}@: every one found ({some}) is invisible "
                         f"at every frame baked; make one visible, or bake other frames")
    warn_of_foreign_units(kept, scene.meters_per_unit, scene.up_axis)
    return kept


def _named(scene: Scene, col: Collector, names: list[str]) -> list[ColliderGprim]:
    stage, out = scene.stage, []
    ground = [p for p in (scene.ground.path, scene.ground.rest_mesh) if p]
    for n in names:
        instance = _INSTANCE.fullmatch(n)
        if instance:  # </World/Herd.instance[3]>, as logs name a PointInstancer's instances
            out += _named_instance(scene, col, n, *instance.groups())
            continue
        prim = stage.GetPrimAtPath(n) if Sdf.Path.IsValidPathString(n) else None
        if not prim:
            raise SceneError(f"--collider <{n}>: no such prim in @{scene.path}@{_did_you_mean(stage, n)}")
        if prim.IsA(UsdGeom.Gprim):
            if prim.GetTypeName() not in SUPPORTED:
                raise SceneError(f"--collider <{n}> is a {describe(prim)}; supported: "
                                 f"{', '.join(SUPPORTED)}, or a group of them")
            if n == scene.ground.path:
                raise SceneError(f"--collider <{n}> is the ground itself")
            out.append(col.gprim(prim))
            continue
        inside = [g for g in ground if Sdf.Path(g).HasPrefix(prim.GetPath())]
        if inside:
            raise SceneError(f"--collider <{n}> is a {describe(prim)} that holds the ground "
                             f"<{inside[0]}>; name the character's or the props' own group")
        got = col.group(prim)
        if not got:
            raise empty_group(f"--collider <{n}>", prim)
        out += got
    return out


#: A PointInstancer's instance as a collider is named: <instancer>.instance[i], then the path of
#: the gprim in its prototype when the prototype holds several (InstanceGprim)
_INSTANCE = re.compile(r"(/[^\[\]]*?)\.instance\[(\d+)\](/.*)?")


def _named_instance(scene: Scene, col: Collector, name: str, base: str, index: str,
                    rest: str | None) -> list[ColliderGprim]:
    prim = scene.stage.GetPrimAtPath(base) if Sdf.Path.IsValidPathString(base) else None
    if not prim or not prim.IsA(UsdGeom.PointInstancer):
        what = f"a {describe(prim)}, not a PointInstancer" if prim else "no such prim"
        raise SceneError(f"--collider <{name}>: <{base}> is {what} in @{scene.path}@")
    every = col.instances(prim)
    head = f"{base}.instance[{int(index)}]"
    got = [s for s in every if s.path == name or rest is None and (s.path == head or s.path.startswith(head + "/"))]
    if not got:
        some = ", ".join(f"<{s.path}>" for s in every[:3]) + (", ..." if len(every) > 3 else "")
        raise SceneError(f"--collider <{name}>: the PointInstancer <{base}> has no such collider at the "
                         f"first frame; its {len(every)} are {some or 'none'}")
    return got


def _did_you_mean(stage: Usd.Stage, name: str) -> str:
    """A hint for a prim path given without its leading /: "; did you mean </World/Ball>?"."""
    fixed = "/" + name.lstrip("/") if not name.startswith("/") else None
    if fixed and Sdf.Path.IsValidPathString(fixed) and stage.GetPrimAtPath(fixed):
        return f"; did you mean <{fixed}>? (a prim path starts with /)"
    return ""


def _detected(scene: Scene, col: Collector, times: list[float],
              volume: tuple[np.ndarray, np.ndarray], vis: Visibility) -> list[ColliderGprim]:
    out = []
    skip = {p for p in (scene.ground.path, scene.ground.rest_mesh) if p}
    it = iter(Usd.PrimRange.Stage(scene.stage, Usd.TraverseInstanceProxies()))
    for prim in it:
        path = str(prim.GetPath())
        if path in skip or _in_output(path):
            if _in_output(path):
                it.PruneChildren()
            continue
        enabled = collider_enabled(prim)
        if enabled is False:  # layeredGround:enabled = false: left out
            continue
        if prim.IsA(UsdGeom.PointInstancer):
            it.PruneChildren()
            got = col.instances(prim)
            out += got if enabled else [s for s in got if _moves_or_reaches(scene, s, times, volume, vis)]
            continue
        if enabled:  # included, whether or not detection would find it
            if prim.IsA(UsdGeom.Gprim):
                if prim.GetTypeName() not in SUPPORTED:
                    raise SceneError(f"<{path}> has {tokens.COLLIDER_API} enabled but is a "
                                     f"{describe(prim)}; supported: {', '.join(SUPPORTED)}")
                out.append(col.gprim(prim))
                continue
            it.PruneChildren()
            got = col.group(prim, skip=skip)
            if not got:
                raise empty_group(f"<{path}> has {tokens.COLLIDER_API} enabled but", prim)
            out += got
            continue
        if not prim.IsA(UsdGeom.Gprim) or not col.purpose_collides(prim):
            continue
        if prim.GetTypeName() not in SUPPORTED:
            if not _ancestors_static(prim):
                unsupported(prim)
            continue
        src = col.gprim(prim)
        if _moves_or_reaches(scene, src, times, volume, vis):
            out.append(src)
    if not out:
        raise SceneError(f"no collider found in @{scene.path}@: no gprim moves or reaches into "
                         f"the ground <{scene.ground.path}>; name one with --collider PRIM or "
                         f"apply {tokens.COLLIDER_API}")
    return out


def _moves_or_reaches(scene: Scene, src: ColliderGprim, times: list[float],
                      volume: tuple[np.ndarray, np.ndarray], vis: Visibility) -> bool:
    if src.is_animated():
        return True
    lo, hi = volume
    if type(src) is ColliderGprim:  # (a prim's own bound, its visibility aside)
        return _reaches(scene, src.prim, times[0], lo, hi)
    t = vis.first_visible(src)  # a still one's pose is the same at any frame
    if t is None:  # never visible: not posed, it shapes nothing
        return False
    a, b = src.pose(t).ground_bounds  # skinned or instanced: its own pose
    return bool(np.all(a <= hi) and np.all(b >= lo))


def _reaches(scene: Scene, prim: Usd.Prim, t: float, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether the prim's world bound at time t overlaps the box (lo, hi), ground frame."""
    cache = UsdGeom.BBoxCache(t, [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
    rng = cache.ComputeWorldBound(prim).ComputeAlignedRange()
    if rng.IsEmpty():
        return False
    a, b = _range_to_ground(scene, rng)
    return bool(np.all(a <= hi) and np.all(b >= lo))
