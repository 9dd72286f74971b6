"""Bad input and faults (issue 6): one test per row of the issue's table.

Every row checks the exit code, that the message names the problem (the prim,
the time, the value) on one line with no traceback, and that nothing is left
beside OUT unless the row says so. Most rows run ``usdlayer`` in this process
(``main``); signals, kills, file-size limits and dropped privileges run it in
a subprocess, through ``tests/driver.py`` where a fault must be injected at a
chosen frame.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

from usd_layered_ground.baking.baker import Baker, BakeRequest, check_memory
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.errors import UsageError
from usd_layered_ground.params import ParamSources
from samples import authoring as A
from usd_layered_ground.tools.validate import validate_file

from ..conftest import ROOT, read_layer, world_points
from ..helpers import (FAST, assert_finite, cli, digest, leftovers, one_error_line, run, shot, start,
    unprivileged)

# ----------------------------------------------------------------------
# IN


@pytest.mark.parametrize("case", ["missing", "directory", "unreadable"])
def test_input_missing_directory_or_unreadable_exit_1_naming_it(tmp_path, case):
    inp = tmp_path / "in.usda"
    if case == "directory":
        inp.mkdir()
    elif case == "unreadable":
        shot(inp)
        inp.chmod(0)
    if case == "unreadable":
        res = run("bake", inp, tmp_path / "o.usdc", *FAST, prefix=unprivileged())
        code, err = res.returncode, res.stderr
    else:
        code, err = cli("bake", inp, tmp_path / "o.usdc", *FAST)
    assert code == 1, err
    line = one_error_line(err)
    assert f"@{inp}@" in line
    assert {"missing": "no such file", "directory": "it is a directory",
            "unreadable": "permission denied"}[case] in line
    assert leftovers(tmp_path, inp) == set()


@pytest.mark.parametrize("case, reason", [
    ("garbage.usdc", "bootstrap section corrupt"),
    ("garbage.usda", "not a valid usda layer"),
    ("truncated.usdc", "possibly truncated"),
    ("readme.usda", "not a valid usda layer"),
])
def test_input_that_is_not_usd_cannot_open_with_usds_reason(tmp_path, case, reason):
    inp = tmp_path / case
    if case.startswith("garbage"):
        inp.write_bytes(np.random.default_rng(6).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    elif case == "truncated.usdc":
        Sdf.Layer.FindOrOpen(str(shot(tmp_path / "src.usda"))).Export(str(tmp_path / "full.usdc"))
        data = (tmp_path / "full.usdc").read_bytes()
        inp.write_bytes(data[:len(data) // 2])
    else:
        inp.write_text("Ball tunnel shot\n================\n\nBake it with usdlayer.\n")
    code, err = cli("bake", inp, tmp_path / "o.usdc", *FAST)
    assert code == 1
    line = one_error_line(err)
    assert line.startswith(f"usdlayer: error: cannot open @{inp}@: ") and reason in line
    assert not list(tmp_path.glob("o*"))


def test_stage_with_no_prims_says_so(tmp_path):
    inp = tmp_path / "empty.usda"
    inp.write_text("#usda 1.0\n")
    code, err = cli("bake", inp, tmp_path / "o.usdc", *FAST)
    assert code == 1 and "holds no prims" in one_error_line(err)
    assert leftovers(tmp_path, inp) == set()


def test_no_time_range_and_no_frames_says_what_is_missing(tmp_path):
    inp = shot(tmp_path / "in.usda")
    layer = Sdf.Layer.FindOrOpen(str(inp))
    layer.ClearStartTimeCode()
    layer.ClearEndTimeCode()
    layer.Save()
    code, err = cli("bake", inp, tmp_path / "o.usdc", *FAST)
    assert code == 1
    line = one_error_line(err)
    assert "no time range" in line and "--frames" in line
    assert leftovers(tmp_path, inp) == set()
    code, err = cli("bake", inp, tmp_path / "o.usdc", *FAST, "--frames", "1:12")
    assert code == 0, err


@pytest.mark.parametrize("case", ["none", "several"])
def test_ground_missing_or_ambiguous_lists_candidates(tmp_path, case):
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=4)
    if case == "several":
        A.add_ground(st, "/World/GroundA", size=(1, 1))
        A.add_ground(st, "/World/GroundB", size=(1, 1), center=(3, 0))
    A.add_sphere(st, "/World/Ball", 0.1, [(1, (0, 0, 0.2)), (4, (0, 0, 0))])
    st.Save()
    code, err = cli("bake", inp, tmp_path / "o.usdc", *FAST)
    assert code == 1
    line = one_error_line(err)
    if case == "none":
        assert "no ground found" in line and "--ground" in line
    else:
        assert "</World/GroundA>" in line and "</World/GroundB>" in line
    assert leftovers(tmp_path, inp) == set()


def test_a_layer_of_ones_own_without_the_shots_up_axis_says_so(tmp_path):
    """USD reads an up axis from the root layer alone (Y when it authors none): a layer over
    a Z-up shot that lacks the metadata sees the ground on edge, and the error says why."""
    from ..conftest import SAMPLES

    shutil.copy(SAMPLES / "ball_slide.usda", tmp_path / "shot.usda")
    mine = tmp_path / "mine.usda"
    mine.write_text('#usda 1.0\n(\n    subLayers = [@shot.usda@]\n)\n')
    code, err = cli("bake", mine, tmp_path / "o.usdc", *FAST)
    line = one_error_line(err)
    assert code == 1 and "@mine.usda@ authors no upAxis, so USD reads Y" in line
    assert "@shot.usda@ says Z: copy the shot's stage metadata into it" in line


@pytest.mark.parametrize("case", ["none", "missing", "xform", "scope"])
def test_no_collider_or_a_bad_collider_flag_exit_1(tmp_path, case):
    inp = shot(tmp_path / "in.usda", collider=None if case == "none" else "ball")
    st = Usd.Stage.Open(str(inp))
    UsdGeom.Scope.Define(st, "/World/Looks")
    st.Save()
    flags = {"none": [], "missing": ["--collider", "/World/Bal"], "xform": ["--collider", "/World"],
             "scope": ["--collider", "/World/Looks"]}[case]
    code, err = cli("bake", inp, tmp_path / "o.usdc", *FAST, *flags)
    assert code == 1
    line = one_error_line(err)
    expect = {"none": "no collider found", "missing": "--collider </World/Bal>: no such prim",
              "xform": "--collider </World> is a Xform", "scope": "--collider </World/Looks> is a Scope"}
    assert expect[case] in line, line
    assert leftovers(tmp_path, inp) == set()


# ----------------------------------------------------------------------
# Colliders that are legal but odd


def test_collider_that_never_touches_leaves_the_ground_untouched_with_a_warning(tmp_path):
    inp = shot(tmp_path / "in.usda", keys=[(1, (-0.3, 0, 1.0)), (12, (0.3, 0, 0.8))])
    out = tmp_path / "o.usdc"
    code, err = cli("bake", inp, out, *FAST, "--collider", "/World/Ball")
    assert code == 0, err
    assert "usdlayer: warning: collider </World/Ball> never touched the ground </World/Ground>" in err
    assert "frames 1:12" in err and err.count("\n") == 1
    st = Usd.Stage.Open(str(out))
    for prim in st.Traverse():
        if prim.IsA(UsdGeom.Mesh) and prim.GetPath().HasPrefix("/LayeredGround"):
            mesh = UsdGeom.Mesh(prim)
            for attr in (mesh.GetHoleIndicesAttr(), mesh.GetPointsAttr(), mesh.GetNormalsAttr(),
                         UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals").GetAttr()):
                assert len(attr.GetTimeSamples()) <= 1, f"{attr.GetPath()} changed"
            assert len(mesh.GetHoleIndicesAttr().Get(12)) == 0
            pts = world_points(mesh, 12)
            k = int(prim.GetParent().GetName().split("_")[1])
            np.testing.assert_allclose(pts[:, 2], -k * 0.05, atol=1e-7)
    assert leftovers(tmp_path, inp, out) == set()


def _card_shot(path: Path, kind: str) -> Path:
    """A 1 x 1 ground and a card collider, /World/Card: "triangle", one triangle
    sliding through the ground (deforming); "quad", two triangles tilted through
    it (rigid, moving); "above", the quad 30 cm over the ground."""
    st = A.new_stage(str(path), start=1, end=3)
    A.add_ground(st, "/World/Ground", size=(1, 1))
    if kind == "triangle":
        tri = np.array([[-0.1, -0.1, -0.05], [0.1, -0.1, -0.05], [0, 0.1, 0.05]])
        A.add_mesh(st, "/World/Card", None, np.array([[0, 1, 2]]),
                   points_by_time={t: tri + [0.1 * t - 0.2, 0, 0] for t in (1, 3)})
    else:
        quad = np.array([[-0.2, -0.2, -0.1], [0.2, -0.2, -0.1], [0.2, 0.2, 0.1], [-0.2, 0.2, 0.1]])
        card = A.add_mesh(st, "/World/Card", quad, np.array([[0, 1, 2], [0, 2, 3]]))
        tr = card.AddTranslateOp()
        z = 0.3 if kind == "above" else 0.0
        tr.Set(Gf.Vec3d(-0.1, 0, z), 1)
        tr.Set(Gf.Vec3d(0.1, 0, z), 3)
    st.Save()
    return path


@pytest.mark.parametrize("kind", ["triangle", "quad"])
def test_a_sheet_crossing_the_ground_says_it_has_no_inside_not_that_it_never_touched(tmp_path, kind):
    inp = _card_shot(tmp_path / "in.usda", kind)
    out = tmp_path / "o.usdc"
    code, err = cli("bake", inp, out, *FAST, "--collider", "/World/Card")
    assert code == 0, err
    assert "never touched" not in err
    line = [ln for ln in err.splitlines() if "shapes nothing" in ln]
    assert line == ["usdlayer: warning: collider </World/Card> crossed the ground </World/Ground> (first at "
                    "time 1 of frames 1:3) but has no inside, so it shapes nothing: it is an open sheet whose "
                    "faces enclose no volume, and only a collider's inside carves; give it thickness or close "
                    "it to collide"], err
    st = Usd.Stage.Open(str(out))  # the outcome is as before: nothing carved
    holes = [UsdGeom.Mesh(p).GetHoleIndicesAttr().Get(3) for p in st.Traverse()
             if p.IsA(UsdGeom.Mesh) and p.GetPath().HasPrefix("/LayeredGround")]
    assert holes and all(h is None or len(h) == 0 for h in holes)


def test_a_sheet_above_the_ground_never_touched_it(tmp_path):
    inp = _card_shot(tmp_path / "in.usda", "above")
    code, err = cli("bake", inp, tmp_path / "o.usdc", *FAST, "--collider", "/World/Card")
    assert code == 0, err
    assert ("usdlayer: warning: collider </World/Card> never touched the ground </World/Ground> over frames "
            "1:3; it leaves the ground untouched") in err.splitlines()
    assert "no inside" not in err


def test_static_collider_carves_once_at_the_first_frame_with_no_motion(tmp_path):
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=8)
    A.add_ground(st, "/World/Ground", size=(1, 1))
    rock = UsdGeom.Sphere.Define(st, "/World/Rock")
    rock.CreateRadiusAttr(0.2)
    UsdGeom.Xformable(rock).AddTranslateOp().Set(Gf.Vec3d(0, 0, 0.05))
    st.Save()
    out = tmp_path / "o.usdc"
    req = BakeRequest(str(inp), str(out), ParamSources(above=[("test", {"cell_size": 0.05, "layer_count": 4, "tile_size": 8})]),
                      stage_params=False)
    report = Baker(req).run()
    assert report.colliders == ["/World/Rock"]
    assert report.frames[0].carved_faces_new > 0 and all(f.carved_faces_new == 0 for f in report.frames[1:])
    assert all(f.cases == {"/World/Rock": "none"} for f in report.frames)
    stage = Usd.Stage.Open(str(out))
    carved_tiles = 0
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh) and prim.GetPath().HasPrefix("/LayeredGround"):
            holes = UsdGeom.Mesh(prim).GetHoleIndicesAttr()
            assert holes.GetTimeSamples() in ([], [1.0]), f"{holes.GetPath()} changed after the first frame"
            carved_tiles += len(holes.Get(1)) > 0
    assert carved_tiles > 0
    assert validate_file(out) == []


def _bad_shot(tmp_path, what: str) -> Path:
    """A ball whose transform, or a box whose points, is not finite at time 5."""
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=9)
    A.add_ground(st, "/World/Ground", size=(1, 1))
    if what in ("nan-translate", "inf-scale"):
        ball = A.add_sphere(st, "/World/Ball", 0.15, [(t, (-0.3 + 0.075 * t, 0, 0.1)) for t in range(1, 10)])
        if what == "nan-translate":
            UsdGeom.Xformable(ball).GetOrderedXformOps()[0].Set(Gf.Vec3d(math.nan, 0, 0.1), 5)
        else:
            op = UsdGeom.Xformable(ball).AddScaleOp()
            for t in range(1, 10):
                op.Set(Gf.Vec3f(1, 1, 1) if t != 5 else Gf.Vec3f(math.inf, 1, 1), t)
    else:
        import trimesh

        box = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
        v = np.asarray(box.vertices)
        frames = {t: v + [-0.3 + 0.075 * t, 0, 0.1] for t in range(1, 10)}
        frames[5] = frames[5].copy()
        frames[5][3] = [0.0, math.nan, 0.1]
        A.add_mesh(st, "/World/Box", v, np.asarray(box.faces), points_by_time=frames)
    st.Save()
    return inp


@pytest.mark.parametrize("what, needle", [
    ("nan-translate", "collider </World/Ball> has a non-finite transform at time 5: "
                      "</World/Ball.xformOp:translate> = (nan, 0, 0.1)"),
    ("inf-scale", "collider </World/Ball> has a non-finite transform at time 5: "
                  "</World/Ball.xformOp:scale> = (inf, 1, 1)"),
    ("nan-point", "collider </World/Box> has a non-finite point (index 3: (0, nan, 0.1)) at time 5"),
])
def test_non_finite_collider_data_fails_naming_prim_time_and_value(tmp_path, what, needle):
    inp = _bad_shot(tmp_path, what)
    out = tmp_path / "o.usdc"
    code, err = cli("bake", inp, out, *FAST)
    assert code == 1
    assert needle in one_error_line(err)
    assert leftovers(tmp_path, inp) == set(), "the partial file is removed"


@pytest.mark.parametrize("what", ["nan-translate", "nan-point"])
def test_skip_bad_frames_ignores_the_collider_at_those_frames(tmp_path, what):
    inp = _bad_shot(tmp_path, what)
    out = tmp_path / "o.usdc"
    code, err = cli("bake", inp, out, *FAST, "--skip-bad-frames")
    assert code == 0, err
    prim = "</World/Ball>" if what == "nan-translate" else "</World/Box>"
    warn = [ln for ln in err.splitlines() if ln.startswith("usdlayer: warning:")]
    assert len(warn) == 1 and prim in warn[0] and "at time 5" in warn[0] and "--skip-bad-frames" in warn[0]
    assert_finite(out)
    assert validate_file(out) == []
    # At time 5 nothing moved: the ground at 5 is the ground at 4.
    stage = Usd.Stage.Open(str(out))
    state = {t: [read_layer(stage, k, t) for k in range(4)] for t in (4, 5, 6)}

    def same(a, b):
        return all(np.allclose(x, y, rtol=0, atol=1e-6) for la, lb in zip(a, b) for x, y in zip(la, lb))

    assert same(state[4], state[5]) and not same(state[5], state[6])
    assert leftovers(tmp_path, inp, out) == set()


@pytest.mark.parametrize("case", ["open", "degenerate", "flat"])
def test_open_or_degenerate_mesh_warns_falls_back_and_stays_finite(tmp_path, case):
    import trimesh

    box = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    if case == "open":
        f = f[2:]  # one side missing: an open shell
    elif case == "degenerate":
        v = np.vstack([v, v[:1]])
        f = np.vstack([f, [[0, 0, 1], [0, 8, 1], [2, 2, 2]]])  # zero-area faces
    else:
        v = np.array([[-0.2, -0.2, 0], [0.2, -0.2, 0], [0.2, 0.2, 0], [-0.2, 0.2, 0.0]])
        f = np.array([[0, 1, 2], [0, 2, 3]])  # a flat quad: no inside at all
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=6)
    A.add_ground(st, "/World/Ground", size=(1, 1))
    A.add_mesh(st, "/World/Rock", v, f, points_by_time={t: v + [0, 0, 0.2 - 0.05 * t] for t in range(1, 7)})
    st.Save()
    out = tmp_path / "o.usdc"
    code, err = cli("bake", inp, out, *FAST)
    assert code == 0, err
    expect = {"open": "is not a closed, consistently wound mesh",
              "degenerate": "has 3 zero-area face(s); they are ignored",
              "flat": "is not a closed, consistently wound mesh"}[case]
    assert f"usdlayer: warning: collider </World/Rock> {expect}" in err
    assert_finite(out)
    assert validate_file(out) == []


# ----------------------------------------------------------------------
# Parameters and memory


@pytest.mark.parametrize("flags, needle", [
    (["--layer-spacing", "-1"], "spacing"),
    (["--layer-count", "0"], "layerCount"),
    (["--preset", "clay"], "unknown preset 'clay'"),
    (["--params", "RINGS"], "has 2 values but ring_count = 7"),
])
def test_bad_parameters_exit_2_before_any_file(tmp_path, flags, needle):
    inp = shot(tmp_path / "in.usda")
    (tmp_path / "rings.toml").write_text("ring_heights = [0.1, 0.2]\n")
    flags = [str(tmp_path / "rings.toml") if f == "RINGS" else f for f in flags]
    code, err = cli("bake", inp, tmp_path / "o.usdc", *flags)
    assert code == 2
    assert needle in one_error_line(err)
    assert leftovers(tmp_path, inp, tmp_path / "rings.toml") == set()


def test_grid_too_large_for_memory_exit_2_before_allocating(tmp_path, monkeypatch):
    inp = shot(tmp_path / "in.usda")
    res = run("bake", inp, tmp_path / "o.usdc", "--cell-size", "1e-5", "--layer-count", "64", "-q")
    assert res.returncode == 2, res.stderr
    line = one_error_line(res.stderr)
    assert "a 100000 x 100000-face, 64-layer ground needs about" in line
    assert "GiB, over the limit of" in line and "--cell-size" in line
    assert leftovers(tmp_path, inp) == set()

    # In process: nothing grid-sized is allocated before the check refuses.
    from usd_layered_ground.baking import baker as bake_mod
    from usd_layered_ground.shot import scene as scene_io

    def forbidden(*a, **k):
        raise AssertionError("allocated before the memory check")

    monkeypatch.setattr(scene_io, "sample_rest_surface", forbidden)
    monkeypatch.setattr(bake_mod, "GroundState", forbidden)
    monkeypatch.setattr(bake_mod, "face_centre_heights", forbidden)
    checked = []
    monkeypatch.setattr(bake_mod, "check_memory", lambda g, *a, **kw: (checked.append(g), check_memory(g, *a, **kw)))
    req = BakeRequest(str(inp), str(tmp_path / "o.usdc"), ParamSources(above=[("t", {"cell_size": 1e-5, "layer_count": 64})]),
                      stage_params=False)
    with pytest.raises(UsageError, match="over the limit"):
        Baker(req)
    assert checked and checked[0].nu == 100_000


def test_memory_check_runs_before_allocation_in_a_subprocess(tmp_path):
    """Peak memory of the refused 100k x 100k x 64 bake stays that of a tiny one."""
    inp = shot(tmp_path / "in.usda")
    code = ("import resource, sys; sys.path.insert(0, %r); from usd_layered_ground.cli import main; "
            "rc = main(sys.argv[1:]); print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); "
            "sys.exit(rc)") % str(ROOT)
    res = subprocess.run([sys.executable, "-c", code, "bake", str(inp), str(tmp_path / "o.usdc"),
                          "--cell-size", "1e-5", "--layer-count", "64", "-q"], capture_output=True, text=True)
    assert res.returncode == 2, res.stderr
    assert int(res.stdout.split()[-1]) < 1024 * 1024, "peak RSS (KiB) under 1 GiB"


# ----------------------------------------------------------------------
# OUT


@pytest.mark.parametrize("case", ["same", "nodir", "readonly", "exists"])
def test_output_refusals_leave_in_and_out_untouched(tmp_path, case):
    inp = shot(tmp_path / "in.usda")
    before = digest(inp)
    folder = tmp_path / "ro"
    out = {"same": inp, "nodir": tmp_path / "missing" / "o.usdc", "readonly": folder / "o.usdc",
           "exists": tmp_path / "o.usdc"}[case]
    if case == "readonly":
        folder.mkdir()
        folder.chmod(0o555)
    if case == "exists":
        out.write_text("keep me")
    if case == "readonly":
        res = run("bake", inp, out, *FAST, prefix=unprivileged())
        code, err = res.returncode, res.stderr
    else:
        code, err = cli("bake", inp, out, *FAST)
    assert code == 2, err
    line = one_error_line(err)
    expect = {"same": "is the input", "nodir": "does not exist", "readonly": "is not writable",
              "exists": "pass --overwrite"}[case]
    assert expect in line
    assert digest(inp) == before
    if case == "exists":
        assert out.read_text() == "keep me"
    assert leftovers(tmp_path, inp, out, folder) == set()
    if case == "readonly":
        assert list(folder.iterdir()) == []


# ----------------------------------------------------------------------
# Faults while baking


def _reference(tmp_path, inp, *flags) -> Path:
    ref = tmp_path / "ref" / "o.usdc"
    ref.parent.mkdir(exist_ok=True)
    shutil.copy(inp, ref.parent / inp.name)
    code, err = cli("bake", ref.parent / inp.name, ref, *flags)
    assert code == 0, err
    return ref


SLOW = [*FAST, "--params", "SAVE3"]


def _save3(tmp_path) -> Path:
    p = tmp_path / "save3.toml"
    p.write_text("save_every = 3\n")
    return p


def _flags(tmp_path, flags):
    return [str(_save3(tmp_path)) if f == "SAVE3" else f for f in flags]


def test_disk_full_mid_bake_keeps_the_partial_at_its_checkpoint_and_old_out(tmp_path):
    inp = shot(tmp_path / "in.usda")
    out = tmp_path / "o.usdc"
    out.write_text("the previous bake")
    flags = _flags(tmp_path, SLOW)
    # The file-size limit lands after the first checkpoint: the second save fails.
    res = run("bake", inp, out, *flags, "--overwrite",
              env={"DRIVER_AT": "checkpoint:1", "DRIVER_DO": "fsize"})
    assert res.returncode == 1, res.stderr
    line = one_error_line(res.stderr.replace("driver: ready\n", ""))
    assert f"cannot save @{tmp_path / 'o.partial.usdc'}@: " in line and "File too large" in line
    assert "is kept with frames 1 to 3: run the same command again" in line
    assert out.read_text() == "the previous bake"
    assert leftovers(tmp_path, inp, out, tmp_path / "save3.toml") == {"o.partial.usdc"}
    # The space is back: --resume continues from frame 4 and gives the same bake.
    code, err = cli("bake", inp, out, *flags, "--overwrite", "--resume")
    assert code == 0, err
    assert diff_files(out, _reference(tmp_path, inp, *flags), rtol=0, atol=0).count == 0
    assert leftovers(tmp_path, inp, out, tmp_path / "save3.toml", tmp_path / "ref") == set()


def test_disk_full_before_any_checkpoint_removes_the_partial(tmp_path):
    inp = shot(tmp_path / "in.usda")
    out = tmp_path / "o.usdc"
    out.write_text("the previous bake")
    res = run("bake", inp, out, *_flags(tmp_path, SLOW), "--overwrite",
              env={"DRIVER_AT": "frame:1", "DRIVER_DO": "fsize"})
    assert res.returncode == 1, res.stderr
    line = one_error_line(res.stderr.replace("driver: ready\n", ""))
    assert "File too large" in line and "no partial bake was kept" in line
    assert out.read_text() == "the previous bake"
    assert leftovers(tmp_path, inp, out, tmp_path / "save3.toml") == set()


def test_failed_move_onto_out_leaves_the_complete_bake_in_the_partial(tmp_path, monkeypatch):
    from usd_layered_ground.output import writer

    inp = shot(tmp_path / "in.usda")
    out = tmp_path / "o.usdc"
    out.write_text("the previous bake")

    def refuse(a, b):
        raise PermissionError(13, "Permission denied", str(b))

    monkeypatch.setattr(writer.os, "replace", refuse)
    code, err = cli("bake", inp, out, *FAST, "--overwrite")
    assert code == 1
    line = one_error_line(err)
    assert "cannot move" in line and "Permission denied" in line and "complete bake is left in" in line
    assert out.read_text() == "the previous bake"
    monkeypatch.undo()
    assert validate_file(tmp_path / "o.partial.usdc") == []


def _acknowledged(err: str, sig) -> str:
    """The stderr of a bake stopped by ``sig``, less the line that says at once that it will
    stop after the current frame (checked to be there, first)."""
    lines = err.splitlines()
    assert lines and lines[0] == (f"usdlayer: {sig.name}: stopping after the current frame, with a "
                                  f"checkpoint (interrupt again to stop at once, keeping only the checkpoints saved so far)"), err
    return "\n".join(lines[1:])


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_sigint_or_sigterm_stops_after_the_frame_and_keeps_a_resumable_partial(tmp_path, sig, code):
    inp = shot(tmp_path / "in.usda")
    out = tmp_path / "o.usdc"
    out.write_text("the previous bake")
    flags = _flags(tmp_path, SLOW)
    proc = start("bake", inp, out, *flags, "--overwrite", env={"DRIVER_AT": "frame:4", "DRIVER_DO": "sleep:0.2"})
    proc.send_signal(sig)
    err = _acknowledged(proc.stderr.read(), sig)
    assert proc.wait(30) == code, err
    line = one_error_line(err)
    assert line.startswith(f"usdlayer: stopped by {sig.name}; the partial bake @{tmp_path / 'o.partial.usdc'}@ "
                           f"is kept with frames 1 to ")
    assert out.read_text() == "the previous bake"
    assert leftovers(tmp_path, inp, out, tmp_path / "save3.toml") == {"o.partial.usdc"}
    code2, err2 = cli("bake", inp, out, *flags, "--overwrite", "--resume")
    assert code2 == 0, err2
    assert diff_files(out, _reference(tmp_path, inp, *flags), rtol=0, atol=0).count == 0


def test_a_stop_during_the_last_frame_finishes_the_bake_and_says_so(tmp_path):
    inp = shot(tmp_path / "in.usda")  # frames 1 to 12: the signal comes while the 12th is written
    out = tmp_path / "o.usdc"
    flags = _flags(tmp_path, SLOW)
    proc = start("bake", inp, out, *flags, env={"DRIVER_AT": "frame:12", "DRIVER_DO": "sleep:0.5"})
    proc.send_signal(signal.SIGINT)
    err = _acknowledged(proc.stderr.read(), signal.SIGINT)
    assert proc.wait(30) == 0, err
    assert "usdlayer: the stop came during the last frame: the bake is complete" in err
    assert leftovers(tmp_path, inp, out, tmp_path / "save3.toml") == set()
    assert diff_files(out, _reference(tmp_path, inp, *flags), rtol=0, atol=0).count == 0


def test_a_second_sigint_stops_at_once_and_keeps_the_last_checkpoint(tmp_path):
    inp = shot(tmp_path / "in.usda")
    out = tmp_path / "o.usdc"
    flags = _flags(tmp_path, SLOW)
    proc = start("bake", inp, out, *flags, env={"DRIVER_AT": "frame:7", "DRIVER_DO": "hang"})
    proc.send_signal(signal.SIGINT)
    time.sleep(0.3)
    assert proc.poll() is None, "the first SIGINT waits for the frame to end"
    proc.send_signal(signal.SIGINT)
    err = _acknowledged(proc.stderr.read(), signal.SIGINT)
    assert proc.wait(30) == 130, err
    assert "kept with frames 1 to 6" in one_error_line(err)
    assert not out.exists()
    code, err = cli("bake", inp, out, *flags, "--resume")
    assert code == 0, err
    assert diff_files(out, _reference(tmp_path, inp, *flags), rtol=0, atol=0).count == 0


def test_two_bakes_to_one_out_the_second_refuses_and_a_stale_lock_is_taken_over(tmp_path):
    inp = shot(tmp_path / "in.usda")
    out = tmp_path / "o.usdc"
    first = start("bake", inp, out, *FAST, env={"DRIVER_AT": "frame:2", "DRIVER_DO": "hang"})
    try:
        lock = tmp_path / "o.usdc.lock"
        assert lock.exists()
        res = run("bake", inp, out, *FAST)
        assert res.returncode == 2, res.stderr
        line = one_error_line(res.stderr)
        assert f"@{out}@ is being baked by another usdlayer (pid {first.pid} on " in line
        assert f"its lock is @{lock}@" in line
        assert not list(tmp_path.glob("o.usdc"))
    finally:
        first.kill()
        first.wait()
    assert lock.exists(), "SIGKILL leaves the lock file behind"
    code, err = cli("bake", inp, out, *FAST)
    assert code == 0, err
    assert f"took over the stale lock @{lock}@ of pid {first.pid} on" in err
    assert leftovers(tmp_path, inp, out) == set()


def test_a_lock_whose_recorded_holder_has_ended_is_waited_for_a_moment(tmp_path):
    """The kernel may drop a killed bake's lock a moment after its parent saw it end (its
    writer process's copy of the lock, passed over a socket, released later): a lock file
    naming a process of this host that has ended is waited for, up to DEAD_HOLDER_GRACE;
    one naming a live process is refused at once, as before."""
    import fcntl
    import socket as socket_

    from usd_layered_ground.errors import OutputLockedError
    from usd_layered_ground.baking import lock as L

    out = tmp_path / "o.usdc"
    dead = subprocess.Popen(["true"])  # a pid that has ended (and was reaped)
    dead.wait()
    for pid, waits in ((dead.pid, True), (os.getpid(), False)):
        path = L.OutputLock(out).path
        path.write_text(f"pid {pid} on {socket_.gethostname()} since now\n")
        holder = subprocess.Popen([sys.executable, "-c", "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDONLY); "
                                   "fcntl.flock(fd, fcntl.LOCK_SH); print('held', flush=True); time.sleep(0.4)", str(path)],
                                  stdout=subprocess.PIPE, text=True)
        assert holder.stdout.readline() == "held\n"
        t0 = time.monotonic()
        lock = L.OutputLock(out)
        if waits:
            with pytest.warns(UserWarning, match=f"took over the stale lock .* of pid {pid} on "):
                lock.acquire()  # once the holder has ended
            assert 0.2 < time.monotonic() - t0 < L.DEAD_HOLDER_GRACE
            lock.release()
        else:
            with pytest.raises(OutputLockedError, match=f"being baked by another usdlayer \\(pid {pid} on "):
                lock.acquire()
            assert time.monotonic() - t0 < 0.2
        holder.wait()


def test_lock_is_held_while_baking_and_removed_after(tmp_path, monkeypatch):
    from usd_layered_ground.output import writer

    inp = shot(tmp_path / "in.usda")
    out = tmp_path / "o.usdc"
    seen = []
    orig = writer.Writer.write_frame

    def spy(self, t, dirty):
        seen.append((tmp_path / "o.usdc.lock").read_text())
        orig(self, t, dirty)

    monkeypatch.setattr(writer.Writer, "write_frame", spy)
    code, err = cli("bake", inp, out, *FAST)
    assert code == 0, err
    assert seen and seen[0].startswith(f"pid {os.getpid()} on ")
    assert leftovers(tmp_path, inp, out) == set()


# ----------------------------------------------------------------------
# Security


def _tree(root: Path) -> dict[str, tuple]:
    """Every file and link under root: (is a link, content digest, mtime); folders by name only."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_symlink():
            out[str(p.relative_to(root))] = ("link", os.readlink(p))
        elif p.is_file():
            out[str(p.relative_to(root))] = ("file", digest(p), p.stat().st_mtime_ns)
        else:
            out[str(p.relative_to(root))] = ("dir",)
    return out


def test_bake_writes_nothing_outside_outs_folder_whatever_the_input_references(tmp_path):
    """An input whose sublayers, references and asset paths climb out of its
    folder (``../../etc/passwd``) is read, and only OUT's folder is written:
    OUT, and while baking its partial file and lock."""
    root = tmp_path / "farm"
    shots, outdir, etc = root / "show" / "shots", root / "show" / "renders", root / "etc"
    for d in (shots, outdir, etc):
        d.mkdir(parents=True)
    (etc / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (etc / "shadow.usda").write_text("#usda 1.0\ndef Xform \"Secret\" {}\n")
    anim = root / "show" / "anim.usda"
    st = A.new_stage(str(anim), start=1, end=6)
    A.add_sphere(st, "/World/Ball", 0.15, [(1, (0, 0, 0.25)), (6, (0.2, 0, -0.05))])
    st.Save()
    inp = shots / "in.usda"
    st = A.new_stage(str(inp), start=1, end=6)
    A.add_ground(st, "/World/Ground", size=(1, 1))
    layer = st.GetRootLayer()
    layer.subLayerPaths = ["../anim.usda", "../../etc/passwd", "../../../../../../etc/passwd",
                           "../../etc/missing.usda", "/etc/passwd"]
    ref = st.DefinePrim("/World/Ref")
    ref.GetReferences().AddReference("../../etc/shadow.usda", "/Secret")
    ref.GetPayloads().AddPayload("../../etc/nothing_here.usda")
    attr = ref.CreateAttribute("texture", Sdf.ValueTypeNames.Asset)
    attr.Set(Sdf.AssetPath("../../etc/passwd"))
    st.Save()
    # Planted links where the bake writes its partial file and lock: never followed.
    victim = root / "victim.usdc"
    (outdir / "o.partial.usdc").symlink_to(victim)
    before = _tree(root)
    real_passwd = os.stat("/etc/passwd").st_mtime_ns
    res = run("bake", inp, outdir / "o.usdc", *FAST, "--collider", "/World/Ball")
    assert res.returncode == 0, res.stderr
    after = _tree(root)
    changed = {k for k in set(before) | set(after) if before.get(k) != after.get(k)}
    assert changed == {"show/renders/o.usdc", "show/renders/o.partial.usdc"}, changed
    assert not victim.exists() and not (outdir / "o.partial.usdc").exists()
    assert os.stat("/etc/passwd").st_mtime_ns == real_passwd
    with pytest.warns(UserWarning, match=r"^the input @.*in\.usda@ \(composed under the bake\) has \d+ problems"):
        assert validate_file(outdir / "o.usdc") == [], "the unresolved paths are the input's, not the bake's"
    # A planted lock link is refused, not followed.
    (outdir / "p.usdc.lock").symlink_to(victim)
    res = run("bake", inp, outdir / "p.usdc", *FAST, "--collider", "/World/Ball")
    assert res.returncode == 2 and "is a symbolic link" in one_error_line(res.stderr)
    assert not victim.exists() and not (outdir / "p.usdc").exists()
