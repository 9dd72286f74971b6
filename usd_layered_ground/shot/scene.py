"""Reading the input stage: units, time range and the ground (colliders: :mod:`.colliders`).

Everything leaves this module in the canonical ground frame (x, y
horizontal, h up, stage units) so the core never sees the up axis.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

from ..core import fixed, shapes
from ..core.scanline import column_tops
from ..errors import InputError, SceneError, UsageError
from ..usd import contract, tokens
from ..usd.parameters import has_api
from .static import first_change

#: A mesh counts as lying flat when its thickness along the up axis is at most
#: this fraction of its smaller horizontal side.
FLAT_RATIO = 0.25
#: Below this fraction of its size, a ground's thickness is taken as exactly flat.
FLAT_EPS = 1e-6

_Y_UP_TO_GROUND = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])


def usd_matrix(m: Gf.Matrix4d) -> np.ndarray:
    """A USD (row-vector) matrix as a (4, 4) float64 column-vector matrix."""
    return np.array(m, dtype=np.float64).T


#: Most frames one bake takes: far past any shot, short of a frame list that
#: would not fit in memory.
MAX_FRAMES = 10_000_000
#: a ground mesh's sample columns sit off the grid by these fractions of its extent
_NUDGE = (1.4142135623e-9, 1.7320508075e-9)


def timecodes(stage: Usd.Stage, frames: tuple[float, float] | None, *,
              outside: bool = False) -> list[float]:
    """Integer timecodes to bake, inclusive of both ends.

    A range wholly outside the stage's time range is a usage error unless
    ``outside`` (``--frames-outside``): every collider would only hold its
    first or last pose there. One partly outside gives a warning.
    """
    if frames is None:
        if not stage.HasAuthoredTimeCodeRange():
            raise InputError(
                f"@{stage.GetRootLayer().identifier}@ has no time range (startTimeCode / "
                f"endTimeCode); give one with --frames A:B")
        a, b = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    else:
        a, b = frames
        if not (math.isfinite(a) and math.isfinite(b)):
            raise UsageError(f"--frames {a:g}:{b:g}: both ends must be finite numbers")
        if a > b:
            raise UsageError(f"--frames {a:g}:{b:g}: A must not be greater than B")
        if b - a > MAX_FRAMES:
            raise UsageError(f"--frames {a:g}:{b:g} holds {b - a + 1:.0f} frames, more than "
                             f"{MAX_FRAMES:,}; bake it in parts")
        if stage.HasAuthoredTimeCodeRange():
            s0, s1 = stage.GetStartTimeCode(), stage.GetEndTimeCode()
            if (b < s0 or a > s1) and not outside:
                raise UsageError(f"--frames {a:g}:{b:g} lies wholly outside the stage's {s0:g}:{s1:g}, "
                                 f"where the colliders only hold their first or last pose; give "
                                 f"frames inside it, or pass --frames-outside to bake them anyway")
            if a < s0 or b > s1:
                warnings.warn(f"--frames {a:g}:{b:g} reaches outside the stage's {s0:g}:{s1:g}; "
                              f"there the colliders hold their first or last pose", stacklevel=2)
    first, last = math.ceil(a), math.floor(b)
    if last < first:
        raise UsageError(f"frame range {a:g}:{b:g} holds no whole timecode")
    if frames is not None and (first != a or last != b):
        warnings.warn(f"--frames {a:g}:{b:g} bakes whole timecodes only: {first}:{last}", stacklevel=2)
    return [float(t) for t in range(first, last + 1)]


@dataclass
class GroundSpec:
    path: str
    rect: tuple[float, float, float, float]  #: x0, y0, x1, y1 in the ground frame
    top: float  #: highest point, ground frame h
    bottom: float  #: lowest point, ground frame h
    triangles: np.ndarray | None = None  #: (T, 3, 3) ground-frame triangles, for ray sampling
    rest_mesh: str | None = None  #: the mesh sampled for the rest surface, when not the ground
    #: (field, scale, offset, base): the image the rest surface is sampled from
    height_field: tuple | None = None

    @property
    def flat(self) -> bool:
        size = max(self.rect[2] - self.rect[0], self.rect[3] - self.rect[1])
        return (self.top - self.bottom) <= FLAT_EPS * max(size, 1e-300)


@dataclass
class Scene:
    stage: Usd.Stage
    path: str
    up_axis: str
    meters_per_unit: float
    to_ground: np.ndarray  #: (4, 4) stage world -> ground frame
    ground: GroundSpec

    @property
    def from_ground(self) -> np.ndarray:
        return self.to_ground.T.copy()  # a rotation: its inverse is its transpose


def to_ground_rotation(up: str) -> np.ndarray:
    """(3, 3) — the rotation from a stage of up axis ``up`` ("Y" or "Z") to the ground frame."""
    return (np.eye(4) if up == "Z" else _Y_UP_TO_GROUND)[:3, :3].copy()


def up_to_ground(stage: Usd.Stage) -> tuple[str, np.ndarray]:
    up = UsdGeom.GetStageUpAxis(stage)
    if up == UsdGeom.Tokens.z:
        return "Z", np.eye(4)
    return "Y", _Y_UP_TO_GROUND.copy()


def _up_axis_hint(scene: Scene) -> str:
    """Why the up axis may be wrong: the root layer authors none (USD then reads Y) while a
    layer it uses does; "" otherwise."""
    root = scene.stage.GetRootLayer()
    if root.pseudoRoot.HasInfo("upAxis"):
        return ""
    for layer in scene.stage.GetUsedLayers():
        axis = layer.pseudoRoot.GetInfo("upAxis") if layer.pseudoRoot.HasInfo("upAxis") else None
        if layer != root and axis and axis != scene.up_axis:
            return (f" (@{Path(root.identifier).name}@ authors no upAxis, so USD reads {scene.up_axis}, "
                    f"while its layer @{Path(layer.identifier).name}@ says {axis}: copy the shot's stage "
                    f"metadata into it)")
    return ""


def read_scene(stage: Usd.Stage, path: str, *, ground: str | None) -> Scene:
    if not any(True for _ in stage.Traverse()):
        raise InputError(f"@{path}@ holds no prims")
    up, to_g = up_to_ground(stage)
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    scene = Scene(stage=stage, path=path, up_axis=up, meters_per_unit=mpu,
                  to_ground=to_g,
                  ground=None)  # type: ignore[arg-type]
    scene.ground = find_ground(scene, ground)
    return scene


def _ancestors_static(prim: Usd.Prim) -> bool:
    p = prim
    while p and not p.IsPseudoRoot():
        xf = UsdGeom.Xformable(p)
        if xf and xf.TransformMightBeTimeVarying():
            return False
        p = p.GetParent()
    return True


def _mesh_static(prim: Usd.Prim) -> bool:
    """Whether a mesh stands still (time samples that all hold one value do: :mod:`.static`)."""
    return first_change(prim) is None


def _moves(prim: Usd.Prim) -> str:
    """Where a mesh that does not stand still first moves: '<...points> changes after time 3'."""
    attr, (before, t) = first_change(prim)
    return f"<{attr.GetPath()}> changes after time {before:g} (its sample at {t:g} differs)"


def world_triangles(scene: Scene, prim: Usd.Prim, t: float) -> np.ndarray:
    """(T, 3, 3) float64 ground-frame triangles of a mesh prim at time t."""
    mesh = UsdGeom.Mesh(prim)
    pts = mesh.GetPointsAttr().Get(t)
    if pts is None or len(pts) == 0:
        raise SceneError(f"mesh <{prim.GetPath()}> has no points at time {t:g}")
    v = np.asarray(pts, dtype=np.float64)
    tri = triangulate(prim, t)
    m = fixed.matmul(scene.to_ground, usd_matrix(UsdGeom.XformCache(t).GetLocalToWorldTransform(prim)))
    vg = fixed.affine(v, m)
    return vg[tri]


def triangulate(prim: Usd.Prim, t: float) -> np.ndarray:
    """(T, 3) int64 fan triangulation of a mesh's faces, wound counter-clockwise."""
    corners, _, idx = fan(prim, t)
    return idx[corners]


def fan(prim: Usd.Prim, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fan triangulation of :func:`triangulate` by face-vertices: (corners (T, 3)
    int64, each triangle's corners as positions in faceVertexIndices; face (T,) int64,
    the face each triangle is of; faceVertexIndices), so faceVarying and uniform values
    follow the triangles too."""
    mesh = UsdGeom.Mesh(prim)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(t) or [], dtype=np.int64)
    idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(t) or [], dtype=np.int64)
    if counts.sum() != len(idx) or np.any(counts < 0):
        raise SceneError(f"mesh <{prim.GetPath()}> has faceVertexCounts that do not match "
                         f"faceVertexIndices ({counts.sum()} vs {len(idx)}) at time {t:g}")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    faces = np.flatnonzero(counts >= 3)
    starts, counts = starts[faces], counts[faces]
    ntri = counts - 2
    face = np.repeat(np.arange(len(counts)), ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = starts[face]
    corners = np.stack([base, base + k + 1, base + k + 2], axis=1)
    orient = mesh.GetOrientationAttr().Get(t)
    if orient == UsdGeom.Tokens.leftHanded:
        corners = corners[:, ::-1]
    return corners, faces[face], idx


#: Purposes a ground's extent is computed with: a bake makes the input's ground
#: a guide (out of every client's way), and a bake of a stage holding it still finds it.
_GROUND_PURPOSES = [UsdGeom.Tokens.default_, UsdGeom.Tokens.render, UsdGeom.Tokens.guide]


def _ground_candidates(scene: Scene, t: float, *, guides: bool = False) -> list[tuple[Usd.Prim, tuple]]:
    """Static meshes lying flat across the up axis; guide meshes only with ``guides``."""
    out = []
    cache = UsdGeom.BBoxCache(t, _GROUND_PURPOSES if guides else _GROUND_PURPOSES[:2])
    for prim in scene.stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh) or str(prim.GetPath()).startswith(contract.GROUND_PATH + "/"):
            continue
        if not _mesh_static(prim):
            continue
        rng = cache.ComputeWorldBound(prim).ComputeAlignedRange()
        if rng.IsEmpty():
            continue
        lo, hi = _range_to_ground(scene, rng)
        w, d, h = hi - lo
        if min(w, d) > 0 and h <= FLAT_RATIO * min(w, d):
            out.append((prim, (lo, hi)))
    return out


def _range_to_ground(scene: Scene, rng: Gf.Range3d) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.array(rng.GetMin()), np.array(rng.GetMax())
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    g = fixed.transform(corners, scene.to_ground[:3, :3])
    return g.min(axis=0), g.max(axis=0)


def _api_grounds(scene: Scene) -> list[Usd.Prim]:
    """Prims that carry LayeredGroundAPI, outside a bake's own /LayeredGround."""
    return [p for p in scene.stage.Traverse()
            if has_api(p, tokens.GROUND_API) and not _in_output(str(p.GetPath()))]


def _in_output(path: str) -> bool:
    return path == contract.GROUND_PATH or path.startswith(contract.GROUND_PATH + "/")


def find_ground(scene: Scene, ground: str | None) -> GroundSpec:
    """The ground: ``--ground``, else the one prim carrying LayeredGroundAPI, else
    the one static mesh lying flat across the up axis."""
    t = scene.stage.GetStartTimeCode()
    marked = _api_grounds(scene) if ground is None else []
    if len(marked) > 1:
        names = ", ".join(f"<{p.GetPath()}>" for p in marked)
        raise SceneError(f"several prims in @{scene.path}@ carry {tokens.GROUND_API}: {names}; "
                         f"choose one with --ground PRIM")
    if marked:
        ground = str(marked[0].GetPath())
        what = f"ground <{ground}> (it carries {tokens.GROUND_API})"
    else:
        what = f"--ground <{ground}>"
    if ground is not None:
        prim = scene.stage.GetPrimAtPath(ground) if Sdf.Path.IsValidPathString(ground) else None
        if not prim:
            raise SceneError(f"{what}: no such prim in @{scene.path}@")
        if not prim.IsA(UsdGeom.Mesh):
            raise SceneError(f"{what} is a {prim.GetTypeName() or 'typeless prim'}, not a Mesh")
        if not _mesh_static(prim):
            raise SceneError(f"{what} is animated ({_moves(prim)}); the ground must be static")
        cache = UsdGeom.BBoxCache(t, _GROUND_PURPOSES)
        rng = cache.ComputeWorldBound(prim).ComputeAlignedRange()
        if rng.IsEmpty():
            raise SceneError(f"{what} has an empty extent")
        lo, hi = _range_to_ground(scene, rng)
        if min(hi[0] - lo[0], hi[1] - lo[1]) <= 0:
            raise SceneError(f"{what} has no area across the {scene.up_axis} up axis{_up_axis_hint(scene)}")
    else:
        cands = _ground_candidates(scene, t) or _ground_candidates(scene, t, guides=True)
        if not cands:
            raise SceneError(
                f"no ground found in @{scene.path}@: no static Mesh lies flat across the "
                f"{scene.up_axis} up axis{_up_axis_hint(scene)}; name one with --ground PRIM"
                + ("; a ground inside an instance (an instanceable prim) is not searched: it needs "
                   "--ground PATH" if scene.stage.GetPrototypes() else ""))
        if len(cands) > 1:
            names = ", ".join(f"<{p.GetPath()}>" for p, _ in cands)
            raise SceneError(f"several ground candidates in @{scene.path}@: {names}; "
                             f"choose one with --ground PRIM")
        prim, (lo, hi) = cands[0]
    spec = GroundSpec(str(prim.GetPath()), (lo[0], lo[1], hi[0], hi[1]), float(hi[2]), float(lo[2]))
    if not spec.flat:
        spec.triangles = world_triangles(scene, prim, t)
    return spec


def rect_to_ground(scene: Scene, rect: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """A ``layeredGround:rectangle`` (x min, y min, x max, y max along the stage's
    horizontal axes: x, z on a Y-up stage) as the ground frame's x0, y0, x1, y1."""
    a, b, c, d = rect
    if scene.up_axis == "Y":  # ground y is -z
        return a, -d, c, -b
    return a, b, c, d


def rect_from_ground(scene: Scene, rect: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """The inverse of :func:`rect_to_ground`."""
    x0, y0, x1, y1 = rect
    if scene.up_axis == "Y":
        return x0, -y1, x1, -y0
    return x0, y0, x1, y1


def set_rest_surface(scene: Scene, kind: str, mesh: str, *, origin: str, params=None) -> None:
    """Choose the ground's rest surface (``layeredGround:restSurface``).

    kind : "ground" (the ground mesh as read), "flat" (a plane at its highest
        point), "mesh" (the static mesh at path ``mesh``, sampled by rays) or
        "heightField" (the image ``params.rest_height_field``, sampled over the
        rectangle, :mod:`usd_layered_ground.shot.heightfield`).
    origin : where ``mesh`` came from, for error messages.
    """
    from ..errors import ParameterError

    spec = scene.ground
    if kind == "heightField":
        from .heightfield import height_range, read_height_field

        field = read_height_field(params.rest_height_field, int(params.rest_height_channel),
                                  origin=str(params.origin.get("rest_height_field", "restHeightField")))
        base = spec.top  # the ground's own height: a flat ground's plane
        spec.height_field = (field, float(params.rest_height_scale), float(params.rest_height_offset), base)
        spec.triangles = None
        spec.bottom, spec.top = height_range(field, *spec.height_field[1:])
    elif kind == "flat":
        spec.triangles = None
        spec.bottom = spec.top
    elif kind == "mesh":
        prim = scene.stage.GetPrimAtPath(mesh) if Sdf.Path.IsValidPathString(mesh) else None
        if not prim:
            raise ParameterError(f"{origin} = <{mesh}>: no such prim in @{scene.path}@")
        if not prim.IsA(UsdGeom.Mesh):
            raise ParameterError(f"{origin} = <{mesh}> is a {prim.GetTypeName() or 'typeless prim'}, "
                                 f"not a Mesh")
        if not _mesh_static(prim):
            raise ParameterError(f"{origin} = <{mesh}> is animated ({_moves(prim)}); the rest surface "
                                 f"must be static")
        tris = world_triangles(scene, prim, scene.stage.GetStartTimeCode())
        spec.triangles = tris
        spec.top, spec.bottom = float(tris[..., 2].max()), float(tris[..., 2].min())
        spec.rest_mesh = mesh
    elif kind != "ground":
        raise ParameterError(f"{origin}: rest surface {kind!r} is not supported")


def sample_rest_surface(spec: GroundSpec, xs: np.ndarray, ys: np.ndarray, *, fill: bool = True):
    """(len(ys), len(xs)) float64 — rest height of the top layer at each vertex.

    Flat grounds give their top height everywhere. Others take the highest
    point of the ground mesh above each vertex (:func:`~..core.scanline.column_tops`);
    vertices that the mesh does not cover take the height of the nearest
    vertex that it does. With
    ``fill=False`` a mesh's heights come back as ``(heights, complete)``,
    unfilled: ``complete`` says whether the mesh covers every vertex.
    """
    if spec.height_field is not None:
        field, scale, offset, base = spec.height_field
        return base + offset + scale * field.sample(spec.rect, np.asarray(xs), np.asarray(ys))
    if spec.triangles is None:
        return np.full((len(ys), len(xs)), spec.top)
    # The highest crossing of each vertex's column, in float64 (the same bits
    # on every machine). Columns exactly on the mesh's outer edge may slip
    # past it: they are moved inside; every column is nudged off the lattice a
    # grid-aligned ground mesh shares, so it crosses no edge nor vertex exactly.
    extent = max(spec.rect[2] - spec.rect[0], spec.rect[3] - spec.rect[1])
    eps = 1e-6 * extent
    cx = np.clip(xs, spec.rect[0] + eps, spec.rect[2] - eps) + _NUDGE[0] * extent
    cy = np.clip(ys, spec.rect[1] + eps, spec.rect[3] - eps) + _NUDGE[1] * extent
    h, hit = column_tops(np.asarray(spec.triangles, dtype=np.float64), cx, cy)
    if not fill:
        return h, bool(hit.all())
    if not hit.any():
        raise SceneError(f"ground <{spec.path}>: its mesh covers none of the grid's vertices")
    if not hit.all():
        from scipy import ndimage

        idx = ndimage.distance_transform_edt(~hit, return_distances=False, return_indices=True)
        h = h[idx[0], idx[1]]
    return h
