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
