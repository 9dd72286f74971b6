"""A collider's visibility: invisible at a frame (its own keyed visibility, or
an ancestor's), it shapes nothing there, as if keyed off by
``layeredGround:enabled``; invisible at every frame, it is left out; each is
said once, in one warning line."""

from __future__ import annotations

import shutil
import warnings

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

from samples import authoring as A
from usd_layered_ground.baking.baker import Baker
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.errors import SceneError
from usd_layered_ground.shot.read import read_input

from ..conftest import run_bake, tiles
from ..helpers import cli, one_error_line
from ..baking.test_resume import bake_stopped, request

GRID = dict(cell_size=0.04, layer_count=4, tile_size=16)
PATH = [(1, (-0.5, 0.3, 0.03)), (12, (0.5, 0.3, 0.03))]  # a ball sliding through the top layers


def _stage(path, *, end=12):
    st = A.new_stage(str(path), end=end)
    A.add_ground(st, "/World/Ground", size=(2, 2))
    return st


def _keyed(attr, keys):
    for t, v in keys:
        attr.Set(v, t)


def _ball_hidden_5_to_8(folder, how="visibility"):
    """``folder/shot.usda``: the ball slides along y = 0.3, hidden at frames 5 to 8: by its own keyed
    visibility, or keyed off by layeredGround:enabled (the bake's own way to cut
    a collider's path), or not at all."""
    folder.mkdir(exist_ok=True)
    path = folder / "shot.usda"
    st = _stage(path)
    ball = A.add_sphere(st, "/World/Ball", 0.1, PATH)
    if how == "visibility":
        _keyed(ball.CreateVisibilityAttr(), [(1, "inherited"), (5, "invisible"), (9, "inherited")])
    elif how == "enabled":
        _keyed(ball.GetPrim().CreateAttribute("layeredGround:enabled", Sdf.ValueTypeNames.Bool),
               [(1, True), (5, False), (9, True)])
    st.Save()
    return path


def _opacity(out, t):
    st = Usd.Stage.Open(str(out))
    return np.concatenate([np.asarray(UsdGeom.PrimvarsAPI(m.GetPrim()).GetPrimvar("displayOpacity").Get(t))
                           for m in tiles(st, 0)])


def _invisibility_warnings(record):
    return [str(w.message) for w in record if "invisible" in str(w.message)]


def test_a_collider_keyed_invisible_carves_nothing_at_those_frames(tmp_path):
    inp = _ball_hidden_5_to_8(tmp_path / "hidden")
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        report = run_bake(inp, tmp_path / "hidden.usdc", **GRID)
    assert _invisibility_warnings(got) == [
        "collider </World/Ball> is invisible at frames 5:8: it shapes nothing there"]
    carved = {f.time: f.carved_faces_new for f in report.frames}
    assert [carved[t] for t in (5, 6, 7, 8)] == [0, 0, 0, 0], carved
    assert all(carved[t] > 0 for t in (1, 2, 3, 4, 9, 10, 11, 12)), carved  # it slides on, visible
    queries = {f.time: f.inside_queries for f in report.frames}
    assert "/World/Ball" not in queries[6] and "/World/Ball" in queries[4] and "/World/Ball" in queries[10]
    # the ground at frames 5 to 8 is the ground at frame 4, face for face
    four = _opacity(tmp_path / "hidden.usdc", 4)
    assert (four < 0.5).sum() > 0
    for t in (5, 8):
        assert np.array_equal(_opacity(tmp_path / "hidden.usdc", t), four), t
    assert ((_opacity(tmp_path / "hidden.usdc", 12) < 0.5).sum() > (four < 0.5).sum())
    # and it is the bake of the ball's path cut at those frames (keyed off), sample for sample
    cut = _ball_hidden_5_to_8(tmp_path / "cut", how="enabled")
    run_bake(cut, tmp_path / "cut" / "o.usdc", **GRID)
    run_bake(inp, tmp_path / "hidden" / "o.usdc", **GRID)
    d = diff_files(str(tmp_path / "cut" / "o.usdc"), str(tmp_path / "hidden" / "o.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)
    # and not the bake of the ball always visible: visibility is not ignored
    run_bake(_ball_hidden_5_to_8(tmp_path / "seen", how=None), tmp_path / "seen.usdc", **GRID)
    assert not np.array_equal(_opacity(tmp_path / "seen.usdc", 8), _opacity(tmp_path / "hidden.usdc", 8))


def test_frames_baked_where_it_is_visible_say_nothing(tmp_path):
    inp = _ball_hidden_5_to_8(tmp_path / "hidden")
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        report = run_bake(inp, tmp_path / "o.usdc", frames=(1, 4), **GRID)
    assert _invisibility_warnings(got) == [] and report.colliders == ["/World/Ball"]


def test_inherited_invisibility_keyed_and_constant(tmp_path):
    """A ball under a rig keyed invisible at frames 3 to 6 (the ball itself says
    nothing) is hidden there; a ball under an always-invisible group is left out."""
    st = _stage(tmp_path / "rig.usda")
    rig = UsdGeom.Xform.Define(st, "/World/Rig")
    _keyed(rig.CreateVisibilityAttr(), [(1, "inherited"), (3, "invisible"), (7, "inherited")])
    A.add_sphere(st, "/World/Rig/Ball", 0.1, PATH)
    UsdGeom.Xform.Define(st, "/World/Hidden").CreateVisibilityAttr("invisible")
    A.add_sphere(st, "/World/Hidden/Ball", 0.1, [(1, (-0.3, -0.3, 0.03)), (12, (0.3, -0.3, 0.03))])
    st.Save()
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        report = run_bake(tmp_path / "rig.usda", tmp_path / "rig.usdc", **GRID)
    assert sorted(_invisibility_warnings(got)) == [
        "collider </World/Hidden/Ball> is invisible at every frame baked (1:12): it is left out",
        "collider </World/Rig/Ball> is invisible at frames 3:6: it shapes nothing there"]
    assert report.colliders == ["/World/Rig/Ball"]
    carved = {f.time: f.carved_faces_new for f in report.frames}
    assert [carved[t] for t in (3, 4, 5, 6)] == [0, 0, 0, 0] and carved[2] > 0 and carved[7] > 0, carved
    # nothing carved on the hidden ball's side (y < 0) at any frame
    stage = Usd.Stage.Open(str(tmp_path / "rig.usdc"))
    for m in tiles(stage, 0):
        op = np.asarray(UsdGeom.PrimvarsAPI(m.GetPrim()).GetPrimvar("displayOpacity").Get(12))
        pts = np.asarray(m.GetPointsAttr().Get(12), dtype=np.float64)
        M = np.asarray(UsdGeom.Xformable(m).ComputeLocalToWorldTransform(12))
        idx = np.asarray(m.GetFaceVertexIndicesAttr().Get(12)).reshape(-1, 4)
        centres = (pts @ M[:3, :3] + M[3, :3])[idx].mean(1)
        assert not ((op < 0.5) & (centres[:, 1] < 0)).any()


def test_the_warning_is_one_line_once_per_collider_on_the_command_line(tmp_path):
    inp = _ball_hidden_5_to_8(tmp_path / "hidden")
    code, err = cli("bake", inp, tmp_path / "o.usdc", "--cell-size", "4cm", "--layer-count", "4")
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if "invisible" in ln]
    assert lines == ["usdlayer: warning: collider </World/Ball> is invisible at frames 5:8: "
                     "it shapes nothing there"], err


def test_a_named_collider_invisible_throughout_is_left_out_or_refused_alone(tmp_path):
    st = _stage(tmp_path / "named.usda")
    A.add_sphere(st, "/World/Ball", 0.1, PATH).CreateVisibilityAttr("invisible")
    A.add_sphere(st, "/World/Other", 0.1, [(1, (-0.3, -0.3, 0.03)), (12, (0.3, -0.3, 0.03))])
    st.Save()
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        names = [c.path for c in read_input(str(tmp_path / "named.usda"),
                                            colliders=["/World/Ball", "/World/Other"]).colliders]
    assert names == ["/World/Other"]
    assert _invisibility_warnings(got) == [
        "collider </World/Ball> is invisible at every frame baked (1:12): it is left out"]
    with pytest.raises(SceneError, match=r"^no collider to bake in @.*named.usda@: every one found "
                                         r"\(</World/Ball>\) is invisible at every frame baked"):
        read_input(str(tmp_path / "named.usda"), colliders=["/World/Ball"])
    code, err = cli("bake", tmp_path / "named.usda", tmp_path / "o.usdc", "--collider", "/World/Ball")
    assert code == 1 and one_error_line(err).startswith("usdlayer: error: no collider to bake"), err


def test_point_instancer_instances_take_the_instancers_visibility_in_one_warning(tmp_path):
    st = _stage(tmp_path / "herd.usda")
    herd = UsdGeom.Xform.Define(st, "/World/HerdRig")
    _keyed(herd.CreateVisibilityAttr(), [(1, "inherited"), (4, "invisible"), (10, "inherited")])
    pi = UsdGeom.PointInstancer.Define(st, "/World/HerdRig/Herd")
    ball = UsdGeom.Sphere.Define(st, "/World/HerdRig/Herd/Protos/Ball")
    ball.GetRadiusAttr().Set(0.08)
    pi.CreatePrototypesRel().SetTargets([ball.GetPath()])
    pi.CreateProtoIndicesAttr().Set([0, 0, 0])
    for t, x in ((1, -0.5), (12, 0.5)):
        pi.CreatePositionsAttr().Set([Gf.Vec3f(x, y, 0.02) for y in (-0.5, 0.0, 0.5)], t)
    st.Save()
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        report = run_bake(tmp_path / "herd.usda", tmp_path / "herd.usdc", **GRID)
    assert len(report.colliders) == 3
    assert _invisibility_warnings(got) == [
        "3 instance colliders of the PointInstancer </World/HerdRig/Herd> are invisible at frames 4:9: "
        "they shape nothing there"]
    carved = {f.time: f.carved_faces_new for f in report.frames}
    assert all(carved[t] == 0 for t in range(4, 10)) and carved[3] > 0 and carved[10] > 0, carved


def test_stopped_while_hidden_then_resumed_equals_uninterrupted(tmp_path):
    inp = _ball_hidden_5_to_8(tmp_path / "in")
    out = tmp_path / "o.usdc"
    params = dict(cell_size=0.04, layer_count=4, save_every=2)
    bake_stopped(request(inp, out, **params), 6)
    report = Baker(request(inp, out, resume=True, **params)).run()
    assert report.resumed_at == 6
    carved = {f.time: f.carved_faces_new for f in report.frames}  # frames 7 to 12, resumed
    assert carved[7] == carved[8] == 0 and carved[9] > 0, carved
    (tmp_path / "ref").mkdir()
    shutil.copy(inp, tmp_path / "ref" / "shot.usda")
    Baker(request(tmp_path / "ref" / "shot.usda", tmp_path / "ref" / "o.usdc", **params)).run()
    d = diff_files(str(out), str(tmp_path / "ref" / "o.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


def _layer_at(out, t, layer=0):
    st = Usd.Stage.Open(str(out))
    meshes = tiles(st, layer)
    return (np.concatenate([np.asarray(m.GetPointsAttr().Get(t)) for m in meshes]),
            np.concatenate([np.asarray(UsdGeom.PrimvarsAPI(m.GetPrim()).GetPrimvar("displayOpacity").Get(t))
                            for m in meshes]))


def test_a_collider_seen_at_one_frame_only_takes_nothing_from_the_hidden_frame_after(tmp_path):
    """Visible at frame 6 alone, the ball's frame 6 is that of a bake that ends at
    frame 6: its velocity there is not taken from its pose at frame 7, where it is hidden."""
    (tmp_path / "a").mkdir()
    st = _stage(tmp_path / "a" / "shot.usda")
    ball = A.add_sphere(st, "/World/Ball", 0.1, [(1, (-0.5, 0.0, 0.05)), (12, (0.6, 0.0, 0.05))])
    _keyed(ball.CreateVisibilityAttr(), [(1, "invisible"), (6, "inherited"), (7, "invisible")])
    st.Save()
    params = dict(GRID, displacement_scale=4.0)
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        report = run_bake(tmp_path / "a" / "shot.usda", tmp_path / "a" / "o.usdc", **params)
    assert _invisibility_warnings(got) == [
        "collider </World/Ball> is invisible at frames 1:5, 7:12: it shapes nothing there"]
    assert {f.time for f in report.frames if f.carved_faces_new} == {6.0}
    run_bake(tmp_path / "a" / "shot.usda", tmp_path / "a" / "to6.usdc", frames=(1, 6), **params)
    (p, o), (q, r) = _layer_at(tmp_path / "a" / "o.usdc", 6), _layer_at(tmp_path / "a" / "to6.usdc", 6)
    assert np.array_equal(o, r) and np.array_equal(p, q)
