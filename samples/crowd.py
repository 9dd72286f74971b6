"""A crowd of instanced walkers, and a walker's body as production bodies come.

:func:`make_crowd` writes a shot of ``walkers`` instanceable SkelRoots that
share one prototype (one referenced walker asset: its Skeleton and Body, no
animation), each binding on its instance root (``skel:animationSource``) a
SkelAnimation of its own, and each of those a reference to ONE in-place walk
cycle (the walk of :func:`samples.make_samples.make_walk` with its root motion
taken out) with its own time offset (a layer offset on the reference). The
instance roots carry the root motion: each walks its own straight line,
``xformOp:translate`` sampled at every frame, ``xformOp:rotateZ`` its heading.
No two instances share a pose: their offsets are distinct phases of the gait.

:func:`production_body` rewrites a walker's Body as production bodies come: a
tenth of its faces wound the other way, and a few non-manifold vertices (fins
joined along an edge, and a small shell pinched onto the body at one vertex).
"""

from __future__ import annotations

import math
import os

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from samples import authoring as A
from samples import make_samples as M


def _walker_asset(path: str, height: float, triangles: int, closed: bool) -> dict:
    """The walker asset: /Walker, a SkelRoot holding its Skeleton and Body (W6's), no animation."""
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdSkel.Root.Define(stage, "/Walker")
    stage.SetDefaultPrim(root.GetPrim())
    skel = A.add_skeleton(stage, "/Walker/Skeleton", M.JOINTS, M._bind(height))
    pts, faces, infl = M._body(height, triangles, closed)
    used = np.zeros(len(pts), dtype=bool)
    used[faces.ravel()] = True
    pts, infl, faces = pts[used], infl[used], (np.cumsum(used) - 1)[faces]
    offset = np.array([0.0, 0.0, M.HIP * height])
    body = A.add_mesh(stage, "/Walker/Body", pts - offset, faces)
    body.CreateExtentAttr([Gf.Vec3f(*(pts - offset).min(0).tolist()), Gf.Vec3f(*(pts - offset).max(0).tolist())])
    body.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(M._vertex_normals(pts, faces).astype(np.float32)))
    body.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    A.bind_skinned_mesh(body, skel, infl[:, :2].astype(np.int32), np.stack([infl[:, 2], 1 - infl[:, 2]], -1),
                        Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(*offset.tolist())))
    stage.GetRootLayer().Save()
    return {"triangles": len(faces), "points": len(pts)}


def _walk_cycle(path: str, height: float, speed: float, period: float, sink: float, fps: float,
                first: int, last: int) -> None:
    """The walk cycle: /Walk, a SkelAnimation of the walk in place (the hips stay over
    x = 0), sampled at every frame from ``first`` to ``last``."""
    stage = Usd.Stage.CreateNew(path)
    stage.SetTimeCodesPerSecond(fps)
    samples = []
    for f in range(first, last + 1):
        local, quats = M._walk_pose((f - 1) / fps, height, speed, period, sink)
        local[M.HIPS, 0] -= speed * (f - 1) / fps  # the root motion goes to the instance root
        samples.append((f, local, quats))
    anim = A.add_skel_animation(stage, "/Walk", M.JOINTS, samples)
    stage.SetDefaultPrim(anim.GetPrim())
    stage.GetRootLayer().Save()


def make_crowd(path: str, *, walkers: int = 16, frames: int = 96, triangles: int = 20_000,
               height: float = 1.7, speed: float = 1.2, fps: float = 24.0, ground=(20.48, 20.48),
               sink: float = 0.03, closed: bool = False, headings=None) -> dict:
    """Write the crowd shot at ``path`` (and its two assets beside it: ``<stem>_walker.usdc``,
    ``<stem>_walk.usdc``): ``walkers`` walkers on a grid of cells across a ``ground`` (x, y)
    metres, each walking straight through its cell's centre at ``speed`` on a heading of its
    own (``headings``, radians, or spread round the compass), its gait ``k / walkers`` of a
    period on (walker k). Returns what was built."""
    stem = os.path.splitext(os.path.abspath(path))[0]
    asset, cycle = stem + "_walker.usdc", stem + "_walk.usdc"
    stride = 0.7 * height
    period = stride / speed
    offsets = [k * period * fps / walkers for k in range(walkers)]  # frames: distinct phases
    info = _walker_asset(asset, height, triangles, closed)
    _walk_cycle(cycle, height, speed, period, sink, fps, 1, frames + math.ceil(max(offsets)) + 1)
    stage = M._stage("crowd", frames, path=path, size=tuple(ground), fps=fps)
    UsdGeom.Scope.Define(stage, "/World/Anims")
    UsdGeom.Scope.Define(stage, "/World/Crowd")
    side = math.ceil(math.sqrt(walkers))
    cell = (ground[0] / side, ground[1] / side)
    span = speed * (frames - 1) / fps
    for k in range(walkers):
        anim = stage.DefinePrim(f"/World/Anims/Walk_{k:02d}")
        # the animation at time t is the cycle's at t + offset
        anim.GetReferences().AddReference(os.path.basename(cycle), Sdf.Path.emptyPath,
                                          Sdf.LayerOffset(-offsets[k]))
        inst = stage.DefinePrim(f"/World/Crowd/Walker_{k:02d}")  # typed by the reference: a SkelRoot
        inst.GetReferences().AddReference(os.path.basename(asset))
        inst.SetInstanceable(True)
        UsdSkel.BindingAPI.Apply(inst).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        heading = 2 * math.pi * ((k * 7) % walkers) / walkers + 0.3 if headings is None else headings[k]
        d = np.array([math.cos(heading), math.sin(heading)])
        centre = np.array([(k % side + 0.5) * cell[0] - ground[0] / 2, (k // side + 0.5) * cell[1] - ground[1] / 2])
        xf = UsdGeom.Xformable(inst)
        move = xf.AddTranslateOp()
        for f in range(1, frames + 1):
            p = centre + d * (speed * (f - 1) / fps - span / 2)
            move.Set(Gf.Vec3d(float(p[0]), float(p[1]), 0.0), f)
        xf.AddRotateZOp().Set(math.degrees(heading))
    stage.GetRootLayer().Save()
    return {**info, "walkers": walkers, "period_s": period, "stride": stride, "offsets": offsets}


def production_body(path: str, prim: str = "/World/Walker/Body", *, flipped: int = 10, fins: int = 4) -> dict:
    """Rewrite the Body at ``prim`` of the stage at ``path`` (in its root layer): every
    ``flipped``-th face wound the other way, ``fins`` fins (a triangle joined to an edge of
    the body, so three faces meet there) and one small closed shell (a tetrahedron) pinched
    onto the body at one vertex: non-manifold vertices. The fins and the shell's points take
    the skin weights of the vertex they join. Returns the counts."""
    stage = Usd.Stage.Open(path)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(prim))
    pts = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(), dtype=np.int64)
    idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64)
    assert (counts == 3).all(), "the walker's body is triangles"
    tri = idx.reshape(-1, 3).copy()
    n_flip = len(tri[::flipped])
    tri[::flipped] = tri[::flipped, ::-1]
    api = UsdSkel.BindingAPI(mesh.GetPrim())
    ji, jw = api.GetJointIndicesPrimvar(), api.GetJointWeightsPrimvar()
    k = ji.GetElementSize()
    jidx = np.asarray(ji.Get(), dtype=np.int32).reshape(-1, k)
    jwt = np.asarray(jw.Get(), dtype=np.float32).reshape(-1, k)
    normals = np.asarray(mesh.GetNormalsAttr().Get(), dtype=np.float32)
    rng = np.random.default_rng(7)
    new_pts, new_tri, src = [], [], []
    # fins: on faces spread over the body, a triangle standing on one of its edges
    for f in rng.choice(len(tri), fins, replace=False):
        a, b, c = tri[f]
        n = np.cross(pts[b] - pts[a], pts[c] - pts[a])
        tip = (pts[a] + pts[b]) / 2 + 0.01 * n / np.linalg.norm(n)
        new_tri.append([a, b, len(pts) + len(new_pts)])
        new_pts.append(tip)
        src.append(a)
    # a tetrahedron pinched onto the body at vertex v: its one point shared with the body
    v = int(tri[len(tri) // 3, 0])
    base = len(pts) + len(new_pts)
    e = np.eye(3) * 0.012
    new_pts += [pts[v] + e[0], pts[v] + e[1], pts[v] + e[2]]
    src += [v, v, v]
    new_tri += [[v, base + 1, base], [v, base, base + 2], [v, base + 2, base + 1], [base, base + 1, base + 2]]
    pts = np.concatenate([pts, np.array(new_pts)])
    tri = np.concatenate([tri, np.array(new_tri)])
    src = np.array(src)
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(tri), 3, dtype=np.int32)))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(tri.astype(np.int32).ravel()))
    mesh.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(np.concatenate([normals, normals[src]])))
    ji.Set(Vt.IntArray.FromNumpy(np.concatenate([jidx, jidx[src]]).ravel()))
    jw.Set(Vt.FloatArray.FromNumpy(np.concatenate([jwt, jwt[src]]).ravel()))
    mesh.GetExtentAttr().Set([Gf.Vec3f(*pts.min(0).tolist()), Gf.Vec3f(*pts.max(0).tolist())])
    stage.GetRootLayer().Save()
    return {"flipped": n_flip, "fins": fins, "pinched": 1, "triangles": len(tri), "points": len(pts)}
