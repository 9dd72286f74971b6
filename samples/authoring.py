"""Small helpers for authoring input stages: samples, tests and benchmarks.

These build the kind of shot a layout artist hands over: a static ground
mesh and animated gprims, in either up axis and any stage unit.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np
from pxr import Gf, Usd, UsdGeom, Vt


def new_stage(path: str | None, *, up: str = "Z", meters_per_unit: float = 1.0,
              start: float = 1, end: float = 48, fps: float = 24.0) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(path) if path else Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up == "Z" else UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    return stage


def to_stage(stage: Usd.Stage, x: float, y: float, h: float) -> Gf.Vec3d:
    """A point given as (horizontal x, horizontal y, height) in stage axes."""
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z:
        return Gf.Vec3d(x, y, h)
    return Gf.Vec3d(x, h, -y)


def add_ground(stage: Usd.Stage, path: str, *, size: tuple[float, float], height: float = 0.0,
               center: tuple[float, float] = (0.0, 0.0), divisions: int = 1,
               heights=None) -> UsdGeom.Mesh:
    """A ground plane of ``size`` (x, y) with ``divisions`` quads a side.

    heights : optional callable (x, y) -> height offset, for a non-flat ground.
    """
    n = divisions
    xs = center[0] + np.linspace(-size[0] / 2, size[0] / 2, n + 1)
    ys = center[1] + np.linspace(-size[1] / 2, size[1] / 2, n + 1)
    pts = []
    for y in ys:
        for x in xs:
            h = height + (heights(x, y) if heights else 0.0)
            pts.append(to_stage(stage, x, y, h))
    idx = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            idx += [a, a + 1, a + n + 2, a + n + 1]
    mesh = UsdGeom.Mesh.Define(stage, path)
    p = np.array(pts, dtype=np.float32)
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y:
        # (x, y) -> (X, -Z) flips the winding; keep faces facing up.
        idx = [v for q in np.array(idx).reshape(-1, 4) for v in q[::-1]]
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p))
    mesh.CreateFaceVertexCountsAttr([4] * (n * n))
    mesh.CreateFaceVertexIndicesAttr([int(v) for v in idx])
    mesh.CreateExtentAttr([Gf.Vec3f(*p.min(0).tolist()), Gf.Vec3f(*p.max(0).tolist())])
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    return mesh


def paint_vertex_primvar(mesh: UsdGeom.Mesh, name: str, value) -> UsdGeom.Primvar:
    """A float primvar ``primvars:NAME`` of ``mesh`` with vertex interpolation, as a DCC
    paints one: ``value(x, y)`` at each point, (x, y) its horizontal ground position.
    Indexed (its distinct values and an index a point: usd-validation-nvidia's
    IndexedPrimvarChecker), so a reader must flatten it."""
    from pxr import Sdf

    stage = mesh.GetPrim().GetStage()
    z_up = UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    pts = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
    xy = pts[:, [0, 1]] if z_up else np.stack([pts[:, 0], -pts[:, 2]], -1)
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(name, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
    values, indices = np.unique(np.array([value(x, y) for x, y in xy], dtype=np.float32), return_inverse=True)
    pv.Set(Vt.FloatArray.FromNumpy(values))
    pv.SetIndices(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
    return pv


def animate_translate(prim: Usd.Prim, keys: Iterable[tuple[float, Sequence[float]]]) -> None:
    """Author ``xformOp:translate`` samples (time, stage-space xyz)."""
    op = UsdGeom.Xformable(prim).AddTranslateOp()
    for t, v in keys:
        op.Set(Gf.Vec3d(*v), t)


def add_sphere(stage: Usd.Stage, path: str, radius: float,
               keys: Iterable[tuple[float, tuple[float, float, float]]]) -> UsdGeom.Sphere:
    """A sphere whose centre follows ``keys``: (time, (x, y, height)) in ground terms."""
    s = UsdGeom.Sphere.Define(stage, path)
    s.CreateRadiusAttr(radius)
    s.CreateExtentAttr([Gf.Vec3f(-radius), Gf.Vec3f(radius)])
    animate_translate(s.GetPrim(), [(t, to_stage(stage, *p)) for t, p in keys])
    return s


def add_mesh(stage: Usd.Stage, path: str, vertices: np.ndarray, faces: np.ndarray,
             *, points_by_time: dict[float, np.ndarray] | None = None) -> UsdGeom.Mesh:
    """A triangle mesh; ``points_by_time`` makes it deforming."""
    m = UsdGeom.Mesh.Define(stage, path)
    faces = np.asarray(faces, dtype=np.int32)
    m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), faces.shape[1], np.int32)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel()))
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    attr = m.CreatePointsAttr()
    if points_by_time:
        for t, v in points_by_time.items():
            attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(v, dtype=np.float32)), t)
    else:
        attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(vertices, dtype=np.float32)))
    return m


# -- meshes built from pieces, and UsdSkel ------------------------------------------------------

class Pieces:
    """A triangle mesh assembled from pieces (tubes, caps, ellipsoids), each
    vertex with two joint influences: ``(joint a, joint b, weight of a)``."""

    def __init__(self) -> None:
        self.points: list[np.ndarray] = []
        self.faces: list[np.ndarray] = []
        self.influences: list[np.ndarray] = []
        self.n = 0

    def add(self, points: np.ndarray, faces: np.ndarray, influences: np.ndarray) -> int:
        """Append vertices (V, 3), triangles (F, 3) indexing them, and influences
        (V, 3) as (a, b, weight of a); returns the first vertex's index."""
        first = self.n
        self.points.append(np.asarray(points, dtype=np.float64))
        self.faces.append(np.asarray(faces, dtype=np.int64) + first)
        self.influences.append(np.asarray(influences, dtype=np.float64))
        self.n += len(points)
        return first

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.concatenate(self.points), np.concatenate(self.faces), np.concatenate(self.influences)


def tube_faces(rings: int, around: int, *, skip=None) -> np.ndarray:
    """Triangles between ``rings`` rings of ``around`` points (ring-major), each
    ring counterclockwise about the direction from the first ring to the last,
    so the faces point outward. ``skip(ring, j)``, given arrays of ring and
    point numbers, is true for the quads to leave out (a hole)."""
    i, j = (a.ravel() for a in np.meshgrid(np.arange(rings - 1), np.arange(around), indexing="ij"))
    if skip is not None:
        keep = ~np.asarray(skip(i, j), dtype=bool)
        i, j = i[keep], j[keep]
    a, b = i * around + j, i * around + (j + 1) % around
    c, d = b + around, a + around
    return np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], 1).reshape(-1, 3).astype(np.int64)


def cap_faces(ring: int, around: int, centre: int, *, outward_is_forward: bool) -> np.ndarray:
    """A fan closing ring ``ring`` (of a :func:`tube_faces` layout) around vertex ``centre``."""
    base = ring * around
    tri = [(centre, base + j, base + (j + 1) % around) if outward_is_forward
           else (centre, base + (j + 1) % around, base + j) for j in range(around)]
    return np.array(tri, dtype=np.int64)


def ellipsoid(centre, radii, around: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed ellipsoid with outward faces: (points, triangles)."""
    theta = np.linspace(-np.pi / 2, np.pi / 2, rows + 1)[1:-1]
    phi = 2 * np.pi * np.arange(around) / around
    ring = np.stack([np.cos(theta)[:, None] * np.cos(phi), np.cos(theta)[:, None] * np.sin(phi),
                     np.repeat(np.sin(theta)[:, None], around, 1)], -1).reshape(-1, 3)
    pts = np.concatenate([ring, [[0, 0, -1], [0, 0, 1]]]) * np.asarray(radii) + np.asarray(centre)
    n = len(ring)
    faces = np.concatenate([tube_faces(rows - 1, around),
                            cap_faces(0, around, n, outward_is_forward=False),
                            cap_faces(rows - 2, around, n + 1, outward_is_forward=True)])
    return pts, faces


def add_skeleton(stage: Usd.Stage, path: str, joints: Sequence[str], bind_world: np.ndarray):
    """A UsdSkel.Skeleton whose joints (paths like ``Hips/LeftUpLeg``) are bound
    at translations ``bind_world`` (J, 3), skeleton space, without rotation; its
    rest pose is the bind pose."""
    from pxr import UsdSkel

    skel = UsdSkel.Skeleton.Define(stage, path)
    skel.CreateJointsAttr(list(joints))
    index = {j: k for k, j in enumerate(joints)}
    bind, rest = [], []
    for j, p in zip(joints, np.asarray(bind_world, dtype=np.float64)):
        parent = j.rpartition("/")[0]
        local = p - (bind_world[index[parent]] if parent else 0.0)
        bind.append(Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(*p.tolist())))
        rest.append(Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(*local.tolist())))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray(bind))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(rest))
    return skel


def add_skel_animation(stage: Usd.Stage, path: str, joints: Sequence[str],
                       samples: Iterable[tuple[float, np.ndarray, np.ndarray]]):
    """A UsdSkel.Animation with, per time, joint-local translations (J, 3) and
    rotations (J, 4) as (real, i, j, k) quaternions; scales are 1."""
    from pxr import UsdSkel

    anim = UsdSkel.Animation.Define(stage, path)
    anim.CreateJointsAttr(list(joints))
    tr, rot = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr()
    for t, translations, quats in samples:
        tr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(translations, dtype=np.float32)), t)
        rot.Set(Vt.QuatfArray([Gf.Quatf(float(q[0]), float(q[1]), float(q[2]), float(q[3])) for q in quats]), t)
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * len(joints)))
    return anim


def bind_skinned_mesh(mesh: UsdGeom.Mesh, skeleton, indices: np.ndarray, weights: np.ndarray,
                      geom_bind: Gf.Matrix4d) -> None:
    """Bind ``mesh`` to ``skeleton`` with UsdSkel.BindingAPI: vertex-interpolated
    jointIndices and jointWeights (V, k), k influences a point (elementSize k)."""
    from pxr import UsdSkel

    api = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    api.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    k = int(np.asarray(indices).shape[1])
    api.CreateJointIndicesPrimvar(False, k).Set(Vt.IntArray.FromNumpy(np.asarray(indices, np.int32).ravel()))
    api.CreateJointWeightsPrimvar(False, k).Set(Vt.FloatArray.FromNumpy(np.asarray(weights, np.float32).ravel()))
    api.CreateGeomBindTransformAttr(geom_bind)


# -- an artist's edits over a bake ----------------------------------------------------------

def fill_edits(bake: str, edits: str, frame: float, centre: tuple[float, float], radius: float, *,
               sublayer: str | None = None, flatten: bool = True) -> int:
    """Write ``edits``, a layer over the bake ``bake`` as a DCC would: at ``frame``, every face
    of every layer whose centre lies within ``radius`` of ``centre`` (ground x, y) made opaque
    (``primvars:displayOpacity`` 1), and with ``flatten`` the top layer's points there put back
    on the rest surface (the rest class's points), so the footprint is filled. Only tiles
    whose values change get samples. ``sublayer``: the path the layer names the bake by
    (default: ``bake`` relative to the edits layer's folder). An existing ``edits`` is
    replaced: it holds only what this call writes. Returns the samples written."""
    import os

    from pxr import Sdf

    stage = Usd.Stage.Open(bake)
    z_up = UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    rel = sublayer or os.path.relpath(os.path.abspath(bake), os.path.dirname(os.path.abspath(edits)))
    if os.path.exists(edits):  # written anew (CreateNew refuses a layer this process holds)
        layer = Sdf.Layer.FindOrOpen(edits)
        layer.Clear()
    else:
        layer = Sdf.Layer.CreateNew(edits)
    layer.subLayerPaths.append(rel)
    written = 0
    ground = stage.GetPrimAtPath("/LayeredGround")
    for prim in ground.GetChildren():
        if not prim.GetName().startswith("Layer_"):
            continue
        top = prim.GetName() == "Layer_000"
        for tile in prim.GetChildren():
            if not tile.GetName().startswith("Tile_"):
                continue  # a v7 bake's rest cover: no collider reaches it, and a re-bake edits none of it
            mesh = UsdGeom.Mesh(tile)
            pts = np.asarray(mesh.GetPointsAttr().Get(frame), dtype=np.float32)
            # tile-local points (contract v4): place them with the tile's own transform
            m = np.asarray(UsdGeom.Xformable(tile).ComputeLocalToWorldTransform(frame))
            wpts = pts.astype(np.float64) @ m[:3, :3] + m[3, :3]
            xy = wpts[:, [0, 1]] if z_up else np.stack([wpts[:, 0], -wpts[:, 2]], -1)
            ring = np.hypot(xy[:, 0] - centre[0], xy[:, 1] - centre[1]) <= radius
            face_vertices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(Usd.TimeCode.EarliestTime()))
            quads = face_vertices.reshape(-1, 4)
            inside = np.hypot(xy[quads, 0].mean(1) - centre[0], xy[quads, 1].mean(1) - centre[1]) <= radius
            path = tile.GetPath()
            op_attr = UsdGeom.PrimvarsAPI(tile).GetPrimvar("displayOpacity")
            op = np.asarray(op_attr.Get(frame), dtype=np.float32)
            if len(op) == len(inside) and (op[inside] < 1).any():
                spec = Sdf.CreatePrimInLayer(layer, path)
                a = Sdf.AttributeSpec(spec, "primvars:displayOpacity", Sdf.ValueTypeNames.FloatArray)
                new = op.copy()
                new[inside] = 1.0
                layer.SetTimeSample(a.path, frame, Vt.FloatArray.FromNumpy(new))
                written += 1
            if top and flatten:
                rest = np.asarray(stage.GetPrimAtPath(f"/LayeredGround/Rest/{tile.GetName()}")
                                  .GetAttribute("points").Get(), dtype=np.float32)
                new = pts.copy()
                new[ring] = rest[ring]
                if (new != pts).any():
                    spec = Sdf.CreatePrimInLayer(layer, path)
                    a = Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
                    layer.SetTimeSample(a.path, frame, Vt.Vec3fArray.FromNumpy(new))
                    written += 1
    layer.Save()
    return written
