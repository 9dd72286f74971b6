"""A TD's real-shot cases: an OUT the shot composes, a partial bake's info and
validate, an instanced ground, a resumed run's report, a metre asset in a cm
shot, PointInstancer instances named back, and --collider hints."""

from __future__ import annotations

import json
import shutil
import signal
from pathlib import Path

import pytest
from pxr import Sdf, Usd, UsdGeom

from samples import authoring as A

from ..helpers import FAST, cli, digest, leftovers, one_error_line, shot


# ----------------------------------------------------------------------
# 1. An OUT the input composes is refused


def _asset(path: Path) -> Path:
    st = A.new_stage(str(path), start=1, end=12)
    A.add_sphere(st, "/Ball", 0.15, [(1, (-0.25, 0.0, 0.25)), (12, (0.25, 0.05, -0.08))])
    st.SetDefaultPrim(st.GetPrimAtPath("/Ball"))
    st.Save()
    return path


@pytest.mark.parametrize("arc", ["reference", "payload", "sublayer", "clip"])
def test_an_out_that_the_input_composes_is_refused_before_anything_is_written(tmp_path, arc):
    asset = _asset(tmp_path / "ball_asset.usda")
    inp = shot(tmp_path / "ref.usda", collider=None)
    layer = Sdf.Layer.FindOrOpen(str(inp))
    if arc == "sublayer":
        layer.subLayerPaths.append("ball_asset.usda")
    elif arc == "clip":  # the ball's radius from a value clip
        layer.Save()
        st = Usd.Stage.Open(str(inp))
        UsdGeom.Sphere.Define(st, "/World/Ball").GetRadiusAttr().Set(0.15)
        clips = Usd.ClipsAPI(st.GetPrimAtPath("/World/Ball"))
        clips.SetClipAssetPaths([Sdf.AssetPath("ball_asset.usda")])
        clips.SetClipPrimPath("/Ball")
        clips.SetClipActive([(1, 0)])
        clips.SetClipTimes([(1, 1)])
        st.Save()
    else:
        prim = Sdf.CreatePrimInLayer(layer, "/World/Ball")
        prim.specifier = Sdf.SpecifierDef
        items = prim.referenceList if arc == "reference" else prim.payloadList
        items.Prepend(Sdf.Reference("ball_asset.usda") if arc == "reference" else Sdf.Payload("ball_asset.usda"))
    layer.Save()
    before, shot_before = digest(asset), digest(inp)
    code, err = cli("bake", inp, asset, *FAST, "--overwrite")
    assert code == 2, err
    line = one_error_line(err)
    assert "ball_asset.usda@" in line and "composes" in line and "ref.usda@" in line, line
    assert digest(asset) == before and digest(inp) == shot_before
    assert leftovers(tmp_path, inp, asset) == set()
    out = tmp_path / "out.usdc"  # any other OUT bakes
    code, err = cli("bake", inp, out, *FAST)
    assert code == 0, err


# ----------------------------------------------------------------------
# 2. A partial bake says it is one: info and validate


def _stopped_partial(tmp_path, after=7):
    from .test_resume import bake_stopped, request

    inp = shot(tmp_path / "in.usda", end=12)
    out = tmp_path / "x.usdc"
    bake_stopped(request(inp, out), after=after)
    partial = tmp_path / "x.partial.usdc"
    assert partial.exists() and not out.exists()
    return inp, out, partial


def test_info_and_validate_of_a_partial_bake_say_it_is_unfinished(tmp_path, capsys):
    from usd_layered_ground.cli import main

    inp, out, partial = _stopped_partial(tmp_path)  # stopped after frame 7: the stop saves 1:7
    assert main(["info", str(partial)]) == 0
    text = capsys.readouterr().out
    assert "unfinished partial bake" in text and "frames 1:7 of 1:12" in text, text
    assert "run the same usdlayer bake command again" in text and "x.usdc@" in text
    frames = [ln for ln in text.splitlines() if ln.startswith("frames:")]
    assert frames == ["frames: 1:7 held (7 frames) of the bake's 1:12 (12 frames)"], text
    assert "1:12 (12 frames)\n" not in text.replace("of the bake's 1:12 (12 frames)", "")
    assert main(["validate", str(partial)]) == 1
    got = capsys.readouterr()
    problems = [ln for ln in got.out.splitlines() if "problem(s)" not in ln]
    assert len(problems) == 1 and "unfinished partial bake" in problems[0], got.out
    assert "frames 1:7 of 1:12" in problems[0] and "run the same usdlayer bake command" in problems[0]
    assert "is valid" not in got.err
    # preview and maps read the frames it holds, and say what it is
    assert main(["preview", str(partial), "--frame", "7", "--top", "-o", str(tmp_path / "top.png")]) == 0
    err = capsys.readouterr().err
    assert "usdlayer: warning: @" in err and "is an unfinished partial bake" in err and "frames 1:7 of 1:12" in err, err
    assert main(["maps", str(partial), "-o", str(tmp_path / "maps"), "--frames", "1:1"]) == 0
    assert "is an unfinished partial bake" in capsys.readouterr().err
    # past its last checkpoint: refused like a frame outside a finished bake's range
    for cmd in (["preview", str(partial), "--frame", "10", "--top", "-o", str(tmp_path / "late.png")],
                ["maps", str(partial), "-o", str(tmp_path / "late"), "--frames", "5:9"]):
        assert main(cmd) == 2, cmd
        line = one_error_line(capsys.readouterr().err)
        assert "is outside the frames 1:7 that the unfinished partial bake @" in line, line
        assert "x.partial.usdc@ holds (of 1:12)" in line, line
    assert not (tmp_path / "late.png").exists() and not (tmp_path / "late").exists()
    # every frame it holds, and only those, with the warning saying so
    assert main(["maps", str(partial), "-o", str(tmp_path / "all")]) == 0
    err = capsys.readouterr().err
    warned = [ln for ln in err.splitlines() if "warning:" in ln]
    assert len(warned) == 1 and "maps are written only for the frames it holds: 1:7" in warned[0], err
    assert sorted(p.name for p in (tmp_path / "all").glob("height.*.exr")) == [
        f"height.{f:04d}.exr" for f in range(1, 8)]
    from usd_layered_ground.baking.baker import Baker

    from .test_resume import request

    Baker(request(inp, out)).run()  # the same bake again finishes it
    capsys.readouterr()
    assert main(["validate", str(out)]) == 0
    assert main(["info", str(out)]) == 0
    assert "unfinished" not in capsys.readouterr().out


# ----------------------------------------------------------------------
# 3. A ground inside an instanceable set


def _instanced_ground_shot(tmp_path) -> Path:
    st = A.new_stage(str(tmp_path / "set.usda"), start=1, end=12)
    st.RemovePrim("/World")
    UsdGeom.Xform.Define(st, "/Set")
    A.add_ground(st, "/Set/Ground", size=(1, 1))
    st.SetDefaultPrim(st.GetPrimAtPath("/Set"))
    st.Save()
    inp = shot(tmp_path / "instground.usda", collider="ball")
    st = Usd.Stage.Open(str(inp))
    st.RemovePrim("/World/Ground")
    s = st.DefinePrim("/World/Set")
    s.GetReferences().AddReference("set.usda")
    s.SetInstanceable(True)
    st.Save()
    return inp


def test_a_ground_inside_an_instance_warns_that_it_stays_visible(tmp_path):
    inp = _instanced_ground_shot(tmp_path)
    code, err = cli("bake", inp, tmp_path / "out.usdc", *FAST[:-1], "-q", "--ground", "/World/Set/Ground")
    assert code == 0, err
    warned = [ln for ln in err.splitlines() if "inside the instance" in ln]
    assert len(warned) == 1, err
    assert "</World/Set/Ground>" in warned[0] and "</World/Set>" in warned[0] and "not instanceable" in warned[0]
    code, err = cli("bake", inp, tmp_path / "out2.usdc", *FAST)  # discovery does not look inside instances
    assert code == 1, err
    line = one_error_line(err)
    assert "no ground found" in line and "inside an instance" in line and "--ground PATH" in line, line


def test_a_ground_outside_instances_gives_no_instance_warning(tmp_path):
    inp = shot(tmp_path / "in.usda")
    code, err = cli("bake", inp, tmp_path / "out.usdc", *FAST[:-1], "-q")
    assert code == 0 and "inside the instance" not in err, err


# ----------------------------------------------------------------------
# 4. The report of a resumed run


def test_a_resumed_runs_report_says_so_and_totals_the_whole_bake(tmp_path):
    from .test_resume import bake_stopped, request

    inp = shot(tmp_path / "in.usda", end=16)
    params = {"preset": "sand"}  # refill and settling too
    flags = ["--cell-size", "0.05", "--layer-count", "5", "--tile-size", "8", "--preset", "sand", "--params",
             tmp_path / "p.toml", "-qq", "--overwrite"]
    (tmp_path / "p.toml").write_text("save_every = 4\n")
    ref = tmp_path / "ref"
    ref.mkdir()
    shutil.copy(inp, ref / "in.usda")
    code, err = cli("bake", ref / "in.usda", ref / "o.usdc", *flags, "--report", ref / "rep.json")
    assert code == 0, err
    whole = json.loads((ref / "rep.json").read_text())
    assert "resumed" not in whole

    out = tmp_path / "o.usdc"
    bake_stopped(request(inp, out, **params), after=9)
    code, err = cli("bake", inp, out, *flags, "--report", tmp_path / "rep.json")
    assert code == 0, err
    got = json.loads((tmp_path / "rep.json").read_text())
    assert got["resumed"]["first_frame"] == 10 and got["resumed"]["frames_before"] == 9
    assert got["resumed"]["frames_this_run"] == len(got["frames"]) == 7
    assert [f["time"] for f in got["frames"]] == [f["time"] for f in whole["frames"][9:]]
    assert whole["totals"]["settled_volume"] > 0 or whole["totals"]["refilled_volume"] > 0
    for key in ("frames", "carved_faces", "carved_volume", "displaced_volume", "refilled_volume",
                "settled_volume", "samples_written"):
        assert got["totals"][key] == whole["totals"][key], key
    for a, b in zip(got["frames"], whole["frames"][9:]):  # running totals: the whole bake's
        assert (a["carved_faces_total"], a["carved_volume_total"]) == (b["carved_faces_total"],
                                                                       b["carved_volume_total"])
    this_run = sum(f["carved_faces_new"] for f in got["frames"])
    assert got["resumed"]["carved_faces_this_run"] == this_run < got["totals"]["carved_faces"]


# ----------------------------------------------------------------------
# 5. A metre asset in a centimetre shot


def _cm_shot_with_asset(tmp_path, asset_mpu, *, split=False) -> Path:
    """A cm shot referencing a ball asset (of ``asset_mpu``) at /World/Ball; ``split``: the asset's
    root layer says the units and sublayers the layer that defines the ball."""
    geo = tmp_path / ("geo.usda" if split else "ball_asset.usda")
    st = A.new_stage(str(geo), start=1, end=12, meters_per_unit=asset_mpu)
    st.RemovePrim("/World")
    A.add_sphere(st, "/Ball", 15, [(1, (-25, 0, 25)), (12, (25, 5, -8))])
    st.SetDefaultPrim(st.GetPrimAtPath("/Ball"))
    if split:
        st.GetRootLayer().pseudoRoot.ClearInfo("metersPerUnit")
    st.Save()
    if split:
        root = Sdf.Layer.CreateNew(str(tmp_path / "ball_asset.usda"))
        root.subLayerPaths.append("geo.usda")
        root.defaultPrim = "Ball"
        root.pseudoRoot.SetInfo("metersPerUnit", asset_mpu)
        root.Save()
    st = A.new_stage(str(tmp_path / "shot.usda"), start=1, end=12, meters_per_unit=0.01)
    A.add_ground(st, "/World/Ground", size=(100, 100))
    st.DefinePrim("/World/Ball").GetReferences().AddReference("ball_asset.usda")
    st.Save()
    return tmp_path / "shot.usda"


@pytest.mark.parametrize("split", [False, True], ids=["asset-layer", "asset-root-layer"])
def test_a_metre_asset_in_a_cm_shot_warns_once_naming_both_units(tmp_path, split):
    inp = _cm_shot_with_asset(tmp_path, 1.0, split=split)
    code, err = cli("bake", inp, tmp_path / "o.usdc", "--cell-size", "5", "--layer-count", "4", "--tile-size", "8", "-q")
    assert code == 0, err
    warned = [ln for ln in err.splitlines() if "metersPerUnit" in ln]
    assert len(warned) == 1, err
    w = warned[0]
    assert "</World/Ball>" in w and "@ball_asset.usda@" in w and "= 1," in w and "says 0.01" in w, w
    assert "does not rescale" in w


def test_an_asset_of_the_shots_units_gives_no_units_warning(tmp_path):
    inp = _cm_shot_with_asset(tmp_path, 0.01)
    code, err = cli("bake", inp, tmp_path / "o.usdc", "--cell-size", "5", "--layer-count", "4", "--tile-size", "8", "-q")
    assert code == 0 and "metersPerUnit" not in err and "upAxis" not in err, err


def test_a_y_up_asset_in_a_z_up_shot_warns_once_naming_both_axes(tmp_path):
    """USD does not rotate a reference: a Y-up post lies on its side in a Z-up shot."""
    inp = _cm_shot_with_asset(tmp_path, 0.01)
    asset = Sdf.Layer.FindOrOpen(str(tmp_path / "ball_asset.usda"))
    asset.pseudoRoot.SetInfo("upAxis", "Y")
    asset.Save()
    code, err = cli("bake", inp, tmp_path / "o.usdc", "--cell-size", "5", "--layer-count", "4", "--tile-size", "8", "-q")
    assert code == 0, err
    warned = [ln for ln in err.splitlines() if "upAxis" in ln]
    assert len(warned) == 1, err
    w = warned[0]
    assert w.startswith("usdlayer: warning: collider </World/Ball> comes from @ball_asset.usda@, which says "
                        "upAxis = Y, while the stage says Z: USD does not rotate"), w


# ----------------------------------------------------------------------
# 6. PointInstancer instances named back; 7. --collider hints


def test_a_point_instancer_instance_is_selected_by_the_name_logs_give_it(tmp_path):
    from usd_layered_ground.errors import SceneError

    from ..shot.test_collider_groups import _herd, _names

    herd = tmp_path / "shot.usda"
    _herd(herd)
    every = _names(herd)
    assert every == ["/World/Herd.instance[0]/Stone", "/World/Herd.instance[1]", "/World/Herd.instance[2]/Stone"]
    assert _names(herd, colliders=["/World/Herd"]) == every  # the instancer: all its instances
    assert _names(herd, colliders=["/World/Herd.instance[1]"]) == ["/World/Herd.instance[1]"]
    assert _names(herd, colliders=["/World/Herd.instance[2]/Stone"]) == ["/World/Herd.instance[2]/Stone"]
    assert _names(herd, colliders=["/World/Herd.instance[0]"]) == ["/World/Herd.instance[0]/Stone"]
    with pytest.raises(SceneError, match=r"--collider </World/Herd.instance\[7\]>: the PointInstancer "
                                         r"</World/Herd> has no such collider"):
        _names(herd, colliders=["/World/Herd.instance[7]"])
    with pytest.raises(SceneError, match=r"</World/Ground> is a .*not a PointInstancer"):
        _names(herd, colliders=["/World/Ground.instance[0]"])
    code, err = cli("bake", herd, tmp_path / "o.usdc", *FAST, "--collider", "/World/Herd.instance[1]")
    assert code == 0, err


def test_a_collider_path_without_its_leading_slash_suggests_the_prim(tmp_path):
    inp = shot(tmp_path / "in.usda")
    code, err = cli("bake", inp, tmp_path / "o.usdc", *FAST, "--collider", "World/Ball")
    assert code == 1, err
    line = one_error_line(err)
    assert "--collider <World/Ball>: no such prim" in line and "did you mean </World/Ball>?" in line, line
    code, err = cli("bake", inp, tmp_path / "o.usdc", *FAST, "--collider", "World/Nope")
    assert code == 1 and "did you mean" not in err, err
