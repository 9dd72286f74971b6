"""Meshes skinned by UsdSkel collide with their skinned points, checked
against usd-core's own UsdSkel: ``BakeSkinning`` at integer frames,
``ComputeSkinnedPoints`` at fractional times."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.errors import ColliderFrameError, SceneError
from usd_layered_ground.shot.colliders import SkinnedGprim
from usd_layered_ground.shot.read import read_input

from ..conftest import run_bake

JOINTS = ["hip", "hip/knee", "hip/knee/foot"]
GRID = dict(cell_size=0.05, layer_count=3, layer_spacing=0.02, tile_size=8, max_substeps=1)
ZS = (0.0, 0.1, 0.25, 0.4)  # the body's rings, bottom to top


def _column(stage, path, half=0.06):
    """A closed square column of four rings (z in ZS), as a Mesh."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    mesh.GetPointsAttr().Set([Gf.Vec3f(x, y, z) for z in ZS for x, y in corners])
    faces = []
    for k in range(len(ZS) - 1):
        for i in range(4):
            j = (i + 1) % 4
            faces.append([4 * k + i, 4 * k + j, 4 * (k + 1) + j, 4 * (k + 1) + i])
    top = 4 * (len(ZS) - 1)
    faces += [[3, 2, 1, 0], [top, top + 1, top + 2, top + 3]]
    mesh.GetFaceVertexCountsAttr().Set([4] * len(faces))
    mesh.GetFaceVertexIndicesAttr().Set([i for f in faces for i in f])
    return mesh


def skinned_stage(path, *, rigid=False, blend=False, method=None, root_motion=True, mesh_xform=False,
                  frames=6, anim=True):
    """A three-joint leg (hip, knee, foot) skinned to a small column that
    swings, sinks into a flat ground at z = 0 and, with root motion, walks
    along x."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(frames)
    UsdGeom.Xform.Define(stage, "/World")
    g = UsdGeom.Mesh.Define(stage, "/World/Ground")
    g.GetPointsAttr().Set([(-0.4, -0.4, 0), (0.4, -0.4, 0), (0.4, 0.4, 0), (-0.4, 0.4, 0)])
    g.GetFaceVertexCountsAttr().Set([4])
    g.GetFaceVertexIndicesAttr().Set([0, 1, 2, 3])
    root = UsdSkel.Root.Define(stage, "/World/Char")
    op = UsdGeom.Xformable(root).AddTranslateOp()
    op.Set(Gf.Vec3d(-0.1, 0.02, 0), 1)
    if root_motion:
        op.Set(Gf.Vec3d(0.12, -0.03, 0), frames)
    skel = UsdSkel.Skeleton.Define(stage, "/World/Char/Skel")
    UsdGeom.Xformable(skel).AddRotateZOp().Set(15.0)
    skel.GetJointsAttr().Set(JOINTS)
    skel.GetBindTransformsAttr().Set(Vt.Matrix4dArray(
        [Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 0, z)) for z in (0.4, 0.25, 0.1)]))
    skel.GetRestTransformsAttr().Set(Vt.Matrix4dArray(
        [Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 0, z)) for z in (0.4, -0.15, -0.15)]))
    if anim:
        a = UsdSkel.Animation.Define(stage, "/World/Char/Skel/Anim")
        a.GetJointsAttr().Set(JOINTS)
        for f in range(1, frames + 1):
            ang = 0.5 * math.sin(f)
            a.GetRotationsAttr().Set(Vt.QuatfArray([
                Gf.Quatf(1, 0, 0, 0), Gf.Quatf(math.cos(ang / 2), math.sin(ang / 2), 0, 0),
                Gf.Quatf(math.cos(ang), 0, math.sin(ang), 0)]), f)
            a.GetTranslationsAttr().Set(Vt.Vec3fArray([
                Gf.Vec3f(0, 0.01 * f, 0.42 - 0.012 * f), Gf.Vec3f(0, 0, -0.15), Gf.Vec3f(0, 0, -0.15)]), f)
        a.GetScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * 3))
        if blend:
            a.GetBlendShapesAttr().Set(["bulge"])
            for f in range(1, frames + 1):
                a.GetBlendShapeWeightsAttr().Set(Vt.FloatArray([f / frames]), f)
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([a.GetPath()])
    mesh = _column(stage, "/World/Char/Body")
    if mesh_xform:
        UsdGeom.Xformable(mesh).AddRotateXYZOp().Set(Gf.Vec3f(5, -7, 20))
    b = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    b.CreateSkeletonRel().SetTargets([skel.GetPath()])
    if rigid:
        b.CreateJointIndicesPrimvar(True, 1).Set([2])
        b.CreateJointWeightsPrimvar(True, 1).Set([1.0])
    else:
        idx, w = [], []
        for z in ZS:
            share = min(1.0, max(0.0, (0.3 - z) / 0.25))  # the foot's share, the knee's the rest
            idx += [2, 1] * 4
            w += [share, 1 - share] * 4
        b.CreateJointIndicesPrimvar(False, 2).Set(idx)
        b.CreateJointWeightsPrimvar(False, 2).Set(w)
    b.CreateGeomBindTransformAttr().Set(Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 0, 0.005)))
    if method:
        b.CreateSkinningMethodAttr().Set(method)
    if blend:
        bs = UsdSkel.BlendShape.Define(stage, "/World/Char/Body/bulge")
        bs.CreateOffsetsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0.03, 0.01, -0.02)] * 4))
        bs.CreatePointIndicesAttr().Set(Vt.IntArray([0, 1, 2, 3]))
        b.CreateBlendShapesAttr().Set(["bulge"])
        b.CreateBlendShapeTargetsRel().SetTargets([bs.GetPath()])
    stage.Save()
    return stage


def baked_skinning_copy(src, dst):
    """``UsdSkel.BakeSkinning`` of the stage at ``src``, saved at ``dst``: plain
    meshes with time-sampled points (or transforms), the SkelRoot an Xform."""
    dst.write_bytes(src.read_bytes())
    stage = Usd.Stage.Open(str(dst))
    assert UsdSkel.BakeSkinning(stage.Traverse())
    stage.Save()
    assert stage.GetPrimAtPath("/World/Char").GetTypeName() == "Xform"
    return stage


def _source(path, **kw):
    got = read_input(str(path), **kw).colliders
    assert len(got) == 1
    return got[0]


CASES = {"linear": {}, "dual quaternion": {"method": "dualQuaternion"}, "rigid": {"rigid": True},
         "blend shape": {"blend": True}, "mesh transform": {"mesh_xform": True}}


@pytest.mark.parametrize("case", list(CASES))
def test_bake_equals_the_bake_of_its_bakeskinning_copy(tmp_path, case):
    # Same names in two folders: each bake sublayers its input by name.
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    inp, copy = tmp_path / "a" / "shot.usda", tmp_path / "b" / "shot.usda"
    skinned_stage(inp, **CASES[case])
    baked_skinning_copy(inp, copy)
    a, b = tmp_path / "a" / "out.usdc", tmp_path / "b" / "out.usdc"
    ra = run_bake(inp, a, **GRID)
    rb = run_bake(copy, b, **GRID)
    assert ra.colliders == rb.colliders == ["/World/Char/Body"]
    assert sum(f.carved_faces_new for f in ra.frames) > 0  # the oracle has something to compare
    # the skinned stage's posing time includes its skinning; the copy skins nothing
    assert 0 < ra.seconds["skinning"] <= ra.seconds["posing"]
    assert rb.seconds["skinning"] == 0
    d = diff_files(str(a), str(b), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


def _world_skinned(stage, t):
    """ComputeSkinnedPoints at t, transformed to world by the skeleton's
    local-to-world: the oracle, computed here from UsdSkel alone."""
    root = UsdSkel.Root(stage.GetPrimAtPath("/World/Char"))
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.TraverseInstanceProxies())
    skel_query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/World/Char/Skel")))
    query = cache.GetSkinningQuery(stage.GetPrimAtPath("/World/Char/Body"))
    pts = UsdGeom.Mesh(query.GetPrim()).GetPointsAttr().Get(t)
    assert query.ComputeSkinnedPoints(skel_query.ComputeSkinningTransforms(t), pts, t)
    m = np.array(UsdGeom.XformCache(t).GetLocalToWorldTransform(skel_query.GetPrim()))
    p = np.asarray(pts, dtype=np.float64)
    return p @ m[:3, :3] + m[3, :3]


@pytest.mark.parametrize("t", [1.25, 2.5, 3.999, 5.5])
@pytest.mark.parametrize("case", ["linear", "dual quaternion", "mesh transform"])
def test_points_at_fractional_times_are_usdskels_skinned_points(tmp_path, t, case):
    inp = tmp_path / "skinned.usda"
    stage = skinned_stage(inp, **CASES[case])
    src = _source(inp)
    assert isinstance(src, SkinnedGprim) and not src.rigid
    posed = src.pose(t)
    want = _world_skinned(stage, t)
    assert posed.ground_vertices.shape == want.shape
    # Skel space -> mesh frame is rounded to float32 (as BakeSkinning stores it)
    scale = float(np.abs(want).max())
    np.testing.assert_allclose(posed.ground_vertices, want, rtol=0, atol=4 * np.finfo(np.float32).eps * scale)
    # and differs from the bind pose and from the neighbouring frames
    bind = src.pose(1.0).ground_vertices
    assert np.abs(posed.ground_vertices - bind).max() > 1e-3 or t < 1.5
    assert np.abs(src.pose(math.floor(t)).ground_vertices - posed.ground_vertices).max() > 1e-4


def test_a_rigidly_bound_mesh_moves_as_a_whole(tmp_path):
    inp = tmp_path / "rigid.usda"
    stage = skinned_stage(inp, rigid=True)
    src = _source(inp)
    assert isinstance(src, SkinnedGprim) and src.rigid and not src.points_deforming()
    rest = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Char/Body")).GetPointsAttr().Get(), float)
    root = UsdSkel.Root(stage.GetPrimAtPath("/World/Char"))
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.TraverseInstanceProxies())
    skel_query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/World/Char/Skel")))
    query = cache.GetSkinningQuery(stage.GetPrimAtPath("/World/Char/Body"))
    for t in (1.0, 2.5, 4.75):
        posed = src.pose(t)
        # the points are the rest points, in one rigid transform: the skinned
        # transform (skel space) after the skeleton's local-to-world
        np.testing.assert_array_equal(posed.shape.vertices, rest)
        m = np.array(query.ComputeSkinnedTransform(skel_query.ComputeSkinningTransforms(t), t)
                     * UsdGeom.XformCache(t).GetLocalToWorldTransform(skel_query.GetPrim()))
        want = rest @ m[:3, :3] + m[3, :3]
        np.testing.assert_allclose(posed.ground_vertices, want, rtol=0, atol=1e-12)
        # a rigid motion: every distance between points kept
        d0 = np.linalg.norm(rest[:, None] - rest[None], axis=2)
        dt = np.linalg.norm(posed.ground_vertices[:, None] - posed.ground_vertices[None], axis=2)
        np.testing.assert_allclose(dt, d0, atol=1e-12)
    assert np.abs(src.pose(1.0).ground_vertices - src.pose(4.75).ground_vertices).max() > 0.01


def test_a_blend_shape_changes_the_points(tmp_path):
    with_bs, without = tmp_path / "bs.usda", tmp_path / "plain.usda"
    skinned_stage(with_bs, blend=True)
    skinned_stage(without)
    a, b = _source(with_bs), _source(without)
    t = 3.5
    pa, pb = a.pose(t).ground_vertices, b.pose(t).ground_vertices
    moved = np.flatnonzero(np.abs(pa - pb).max(axis=1) > 1e-6)
    assert list(moved) == [0, 1, 2, 3]  # the shape's points, and only they
    # offset (0.03, 0.01, -0.02) at weight t / 6, then skinned: as long as the offset
    assert np.linalg.norm(pa[0] - pb[0]) == pytest.approx(np.linalg.norm([0.03, 0.01, -0.02]) * t / 6, rel=0.35)


def test_skinned_mesh_is_detected_and_skinned_once_per_time(tmp_path, monkeypatch):
    inp = tmp_path / "skinned.usda"
    skinned_stage(inp)
    src = _source(inp)
    calls = []
    real = SkinnedGprim._skinned_points  # (the plan's reach takes joint transforms alone: no skinning)
    monkeypatch.setattr(SkinnedGprim, "_skinned_points", lambda self, t, xf: calls.append(t) or real(self, t, xf))
    out = tmp_path / "o.usdc"
    report = run_bake(inp, out, cell_size=0.05, layer_count=3, layer_spacing=0.02, tile_size=8)
    assert report.colliders == ["/World/Char/Body"]
    sampled = [ts for f in report.frames for ts in f.sample_times["/World/Char/Body"]]
    assert len(sampled) > len(report.frames)  # sub-steps at fractional times
    assert sorted(calls) == sorted(set(calls))  # no time skinned twice
    assert set(sampled) <= set(calls)
    assert src.is_animated()


@pytest.mark.parametrize("case", list(CASES))
def test_the_reach_bound_holds_the_skinned_pose(tmp_path, case):
    """The plan's cheap bound (joint boxes under their skinning transforms, or the skinned
    points where that does not hold) contains usd-core's skinned points at every frame and
    half-frame: the sparse layout's reach never misses a tile the bake changes."""
    inp = tmp_path / "skinned.usda"
    skinned_stage(inp, **CASES[case])
    src = _source(inp)
    linear = case in ("linear", "mesh transform")
    assert (src._joint_boxes() is not None) == linear, "the joint boxes serve linear skinning alone"
    for t in np.arange(1.0, 6.01, 0.5):
        lo, hi = src.reach_bounds(float(t))
        plo, phi = src.pose(float(t)).ground_bounds
        assert np.all(lo <= plo + 1e-12) and np.all(hi >= phi - 1e-12), (t, lo, plo, hi, phi)


@pytest.mark.parametrize("name", ["walk", "xing", "ball_tunnel"])
def test_the_reach_bound_of_each_sample_collider_holds_each_pose(sample, name):
    """Skinned (walk), deforming and rigid meshes and an analytic sphere (xing, ball_tunnel)."""
    from usd_layered_ground.shot.read import read_input

    for src in read_input(str(sample(name))).colliders:
        for t in np.arange(1.0, 36.01, 2.5):
            lo, hi = src.reach_bounds(float(t))
            plo, phi = src.pose(float(t)).ground_bounds
            assert np.all(lo <= plo + 1e-12) and np.all(hi >= phi - 1e-12), (src.path, t)
