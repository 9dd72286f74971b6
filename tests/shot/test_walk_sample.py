"""samples/walk.usda, the walking biped, checked with usd-core's own UsdSkel.

The oracle is usd-core: the points are skinned by ``UsdSkel.SkinningQuery``
and placed in the world by the skeleton's own transform, and the figures
they are held to are the sample's stated walk (0.5 m/s along +x at 24 fps,
feet planting 3 cm under the ground at z = 0), not numbers read back from
the generator.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

from samples.make_samples import make_walk

from ..conftest import SAMPLES

SPEED, FPS, SINK = 0.5, 24.0, 0.03
FEET = {"Left": ("LeftFoot", "LeftToe"), "Right": ("RightFoot", "RightToe")}


def _skinned(path):
    """The stage, the body mesh, its joint per point (the one weighted most),
    the joint names, and the body's world points (frames, V, 3) at every frame."""
    stage = Usd.Stage.Open(str(path))
    root = UsdSkel.Root(stage.GetPrimAtPath("/World/Walker"))
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    (binding,) = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    skel = binding.GetSkeleton()
    query = cache.GetSkelQuery(skel)
    (target,) = binding.GetSkinningTargets()
    mesh = UsdGeom.Mesh(target.GetPrim())
    rest = mesh.GetPointsAttr().Get()
    k = target.GetNumInfluencesPerComponent()
    idx = np.asarray(target.GetJointIndicesPrimvar().Get()).reshape(-1, k)
    w = np.asarray(target.GetJointWeightsPrimvar().Get()).reshape(-1, k)
    dominant = idx[np.arange(len(idx)), w.argmax(1)]
    names = [j.rpartition("/")[2] for j in query.GetJointOrder()]

    def at(t):
        p = Vt.Vec3fArray(rest)
        assert target.ComputeSkinnedPoints(query.ComputeSkinningTransforms(t), p, t)
        m = np.asarray(skel.ComputeLocalToWorldTransform(t))
        return np.asarray(p, dtype=np.float64) @ m[:3, :3] + m[3, :3]

    frames = np.arange(stage.GetStartTimeCode(), stage.GetEndTimeCode() + 1)
    return {"stage": stage, "mesh": mesh, "dominant": dominant, "names": names, "at": at,
            "query": query, "skel": skel, "frames": frames, "points": np.stack([at(t) for t in frames])}


@pytest.fixture(scope="module")
def walk():
    return _skinned(SAMPLES / "walk.usda")


def _foot(walk, side):
    ids = [walk["names"].index(n) for n in FEET[side]]
    return np.isin(walk["dominant"], ids)


def _runs(mask):
    """(first, last) index of each run of True."""
    out, start = [], None
    for i, m in enumerate(list(mask) + [False]):
        if m and start is None:
            start = i
        elif not m and start is not None:
            out.append((start, i - 1))
            start = None
    return out


def test_the_committed_sample_is_what_make_samples_writes(tmp_path):
    make_walk(str(tmp_path / "walk.usda"))
    assert (tmp_path / "walk.usda").read_bytes() == (SAMPLES / "walk.usda").read_bytes()
    # and its crate cache (the body's arrays, the animation), compared as what it holds
    cache = "caches/walk.usdc"
    assert Sdf.Layer.FindOrOpen(str(tmp_path / cache)).ExportToString() == \
        Sdf.Layer.FindOrOpen(str(SAMPLES / cache)).ExportToString()


def test_a_skel_root_skeleton_animation_and_binding(walk):
    stage = walk["stage"]
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1
    assert stage.GetTimeCodesPerSecond() == FPS
    assert stage.GetPrimAtPath("/World/Walker").IsA(UsdSkel.Root)
    skel = walk["skel"]
    for joint in ("Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe", "RightUpLeg", "RightLeg", "RightFoot"):
        assert joint in walk["names"]
    assert len(skel.GetRestTransformsAttr().Get()) == len(skel.GetBindTransformsAttr().Get()) == len(walk["names"])
    anim = UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSourceRel().GetTargets()
    assert stage.GetPrimAtPath(anim[0]).IsA(UsdSkel.Animation)
    body = UsdSkel.BindingAPI(walk["mesh"].GetPrim())
    assert body.GetSkeletonRel().GetTargets() == [skel.GetPath()]
    idx, wts = body.GetJointIndicesPrimvar(), body.GetJointWeightsPrimvar()
    assert idx.GetInterpolation() == wts.GetInterpolation() == UsdGeom.Tokens.vertex
    assert idx.GetElementSize() == wts.GetElementSize() == 2
    i = np.asarray(idx.Get()).reshape(-1, 2)
    w = np.asarray(wts.Get()).reshape(-1, 2)
    assert len(i) == len(walk["mesh"].GetPointsAttr().Get())
    assert i.min() >= 0 and i.max() < len(walk["names"])
    assert (w >= 0).all() and np.allclose(w.sum(1), 1, atol=1e-6)
    assert body.GetGeomBindTransformAttr().HasAuthoredValue()
    assert "LayeredGroundColliderAPI" in walk["mesh"].GetPrim().GetAppliedSchemas()
    assert "LayeredGroundAPI" in stage.GetPrimAtPath("/World/Ground").GetAppliedSchemas()


def test_feet_sink_when_planted_and_clear_the_ground_in_swing(walk):
    lows = {side: walk["points"][:, _foot(walk, side), 2].min(1) for side in FEET}
    for side, low in lows.items():
        assert low.min() == pytest.approx(-SINK, abs=0.003), side  # planted: the stated depth, no deeper
        assert low.max() > 0.03, side  # mid-swing: well clear of the ground
        assert len(_runs(low < 0)) >= 2, side  # at least two plants
    # a walk has no flight: some foot is always in the ground
    assert (np.minimum(lows["Left"], lows["Right"]) < 0).all()
    # the feet take turns: in every frame where one is clear of the ground, the other is down
    for a, b in (("Left", "Right"), ("Right", "Left")):
        assert (lows[b][lows[a] > 0.01] < -SINK + 0.005).all()


def _flat_frames(walk, side):
    """Frames where the whole sole of the foot lies at the planted depth."""
    sole_rest = walk["mesh"].GetPointsAttr().Get()
    z_rest = np.asarray(sole_rest)[:, 2]
    foot = _foot(walk, side)
    sole = foot & (z_rest <= z_rest[foot].min() + 1e-6)
    z = walk["points"][:, sole, 2]
    return (np.abs(z + SINK) < 1e-3).all(1), foot


def test_a_planted_foot_stays_still(walk):
    plants = 0
    for side in FEET:
        flat, foot = _flat_frames(walk, side)
        for a, b in _runs(flat):
            plants += 1
            assert b - a >= 5, (side, a, b)  # flat for a while, not a touch
            pts = walk["points"][a:b + 1][:, foot]
            # still to float precision inside the run; at its ends the roll
            # about heel or ball is starting, by under a millimetre
            assert np.abs(pts[1:-1] - pts[1]).max() < 1e-5, (side, a, b)
            assert np.abs(pts - pts[1]).max() < 1e-3, (side, a, b)
            # and between frames, as a sub-step sees it (joint rotations interpolate)
            t = walk["frames"][a + 1] + 0.5
            assert np.abs(walk["at"](t)[foot] - pts[1]).max() < 1e-3
    assert plants >= 4


def test_heel_strikes_first_and_the_toe_leaves_last(walk):
    """In each contact that starts and ends inside the shot, the foot's lowest
    point is behind its middle (the heel) at the first frame in the ground and
    ahead of it (the toe) at the last."""
    checked = 0
    for side in FEET:
        foot = _foot(walk, side)
        pts = walk["points"][:, foot]
        for a, b in _runs(pts[:, :, 2].min(1) < 0):
            if a == 0 or b == len(pts) - 1:
                continue
            for frame, sign in ((a, -1), (b, +1)):
                p = pts[frame]
                middle = 0.5 * (p[:, 0].min() + p[:, 0].max())
                assert sign * (p[p[:, 2].argmin(), 0] - middle) > 0, (side, frame)
            checked += 1
    assert checked >= 2


def test_the_root_moves_forward_at_the_walk_speed(walk):
    hips = walk["names"].index("Hips")
    x = np.array([np.asarray(walk["query"].ComputeJointWorldTransforms(UsdGeom.XformCache(t))[hips])[3, :3]
                  for t in walk["frames"]])
    x = np.array(x)
    assert (np.diff(x[:, 0]) > 0).all()
    assert x[-1, 0] - x[0, 0] == pytest.approx(SPEED * (len(x) - 1) / FPS, rel=1e-3)
    assert np.abs(x[:, 1]).max() < 1e-6  # straight along +x
    # and the feet keep up: successive plants of a foot are as far apart as the
    # hips went between their middles (no sliding on average)
    for side in FEET:
        flat, foot = _flat_frames(walk, side)
        runs = [(a, b) for a, b in _runs(flat) if a > 0 and b < len(flat) - 1]  # whole plants
        assert len(runs) >= 1
        for (a0, b0), (a1, b1) in zip(runs, runs[1:]):
            gap = walk["points"][a1, foot, 0].mean() - walk["points"][a0, foot, 0].mean()
            assert gap == pytest.approx(SPEED * ((a1 + b1) - (a0 + b0)) / 2 / FPS, abs=0.03)


def _topology(mesh):
    faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    assert set(mesh.GetFaceVertexCountsAttr().Get()) == {3}
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    uses = Counter(map(tuple, np.sort(directed, 1)))
    boundary = [e for e, n in uses.items() if n == 1]
    # shells and boundary loops: connected components, by union-find
    parent = list(range(int(faces.max()) + 1))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in directed:
        parent[find(a)] = find(b)
    shell = np.array([find(v) for v in faces[:, 0]])  # each face's shell
    shells = len(set(shell))
    parent = list(range(len(parent)))
    for a, b in boundary:
        parent[find(a)] = find(b)
    loops = len({find(v) for e in boundary for v in e})
    return faces, directed, uses, boundary, shell, loops


def test_the_body_is_open_and_in_several_shells(walk):
    faces, directed, uses, boundary, shell, loops = _topology(walk["mesh"])
    assert len(boundary) > 0 and loops >= 4 and len(set(shell)) >= 4
    assert max(uses.values()) == 2  # open, but no edge shared by three faces
    assert len(set(map(tuple, directed))) == len(directed)  # consistently wound


def test_the_closed_variant_caps_every_opening(tmp_path):
    info = make_walk(str(tmp_path / "closed.usda"), closed=True, frames=2)
    stage = Usd.Stage.Open(str(tmp_path / "closed.usda"))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Walker/Body"))
    faces, directed, uses, boundary, shell, loops = _topology(mesh)
    assert boundary == [] and set(uses.values()) == {2} and info["triangles"] == len(faces)
    assert len(set(map(tuple, directed))) == len(directed)
    # every shell encloses a positive volume: the faces point out
    p = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
    vol = np.einsum("ij,ij->i", p[faces[:, 0]], np.cross(p[faces[:, 1]], p[faces[:, 2]])) / 6
    assert len(set(shell)) >= 4
    assert all(vol[shell == s].sum() > 0 for s in set(shell))
    opened = Usd.Stage.Open(str(SAMPLES / "walk.usda"))
    open_faces = _topology(UsdGeom.Mesh(opened.GetPrimAtPath("/World/Walker/Body")))[0]
    # the same body, capped: every point of the open body is a point of the closed one
    assert len(faces) > len(open_faces)
    closed_pts = {tuple(q) for q in np.round(p, 6)}
    open_pts = np.asarray(opened.GetPrimAtPath("/World/Walker/Body").GetAttribute("points").Get())
    assert all(tuple(q) in closed_pts for q in np.round(open_pts.astype(np.float64), 6))


def test_the_triangle_count_follows_the_request(tmp_path):
    info = make_walk(str(tmp_path / "w.usda"), triangles=6000, frames=2)
    assert info["triangles"] == pytest.approx(6000, rel=0.05)
