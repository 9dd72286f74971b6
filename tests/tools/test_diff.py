"""usdlayer diff: root layers compared spec by spec and sample by sample."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Vt

from usd_layered_ground.cli import main
from usd_layered_ground.tools.diff import describe_difference, diff_files
from usd_layered_ground.errors import InputError
from tests.conftest import ROOT

SAMPLE = ROOT / "samples" / "ball_drop.usda"
SMALL = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "--frames", "1:20"]
TILE = "/LayeredGround/Layer_000/Tile_002_002"  # under the ball: carved from frame 18
REST_TILE = "/LayeredGround/Rest/Tile_002_002"  # its rest state, shared by every layer


def bake(src: Path, out: Path, *extra: str) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    assert main(["bake", str(src), str(out), "-q", *SMALL, *extra]) == 0
    return out


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    """The same input baked twice into different folders, and once with other layers."""
    root = tmp_path_factory.mktemp("diff")
    src = root / "in" / "ball_drop.usda"
    src.parent.mkdir()
    shutil.copy(SAMPLE, src)
    a = bake(src, root / "a" / "out.usda")
    b = bake(src, root / "b" / "deeper" / "out.usda")  # another relative sublayer path
    c = bake(src, root / "c" / "out.usda", "--layer-count", "3")
    return a, b, c


def edited_copy(src: Path, dst: Path, edit) -> Path:
    """Open src's root layer alone, apply edit(layer), export to dst (same folder)."""
    layer = Sdf.Layer.OpenAsAnonymous(str(src))
    edit(layer)
    assert layer.Export(str(dst))
    return dst


def test_identical_bakes_in_different_folders_are_equal(bakes, capsys):
    a, b, _ = bakes
    la, lb = Sdf.Layer.OpenAsAnonymous(str(a)), Sdf.Layer.OpenAsAnonymous(str(b))
    assert la.subLayerPaths[0] != lb.subLayerPaths[0]
    r = diff_files(a, b)
    assert (r.count, r.lines) == (0, [])
    assert main(["diff", str(a), str(b)]) == 0
    assert capsys.readouterr().out == ""


def test_text_and_crate_bakes_of_one_input_are_equal(bakes):
    a = bakes[0]
    crate = bake(a.parent.parent / "in" / "ball_drop.usda", a.parent / "out.usdc")
    assert diff_files(a, crate).count == 0


def test_different_layer_count_differs(bakes, capsys):
    a, _, c = bakes
    r = diff_files(a, c, limit=5)
    assert r.count > 5 and len(r.lines) == 5
    assert "</LayeredGround/Layer_003>: prim only in A" in diff_files(a, c, limit=10_000).lines
    assert any("layeredGround:layerCount> default differs: 4 vs 3" in line for line in r.lines)
    assert main(["diff", str(a), str(c), "--max", "2"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3 and out[-1] == f"{r.count} difference(s) ({r.count - 2} not shown)"


def test_one_changed_sample_is_reported_with_path_and_time(bakes, tmp_path):
    a = bakes[0]
    path = Sdf.Path(f"{TILE}.primvars:displayOpacity")

    def edit(layer):
        v = np.asarray(layer.QueryTimeSample(path, 19)).copy()
        v[37] = 0.25
        layer.SetTimeSample(path, 19, Vt.FloatArray.FromNumpy(v))

    b = edited_copy(a, a.parent / "edited.usda", edit)
    old = float(np.asarray(Sdf.Layer.OpenAsAnonymous(str(a)).QueryTimeSample(path, 19))[37])
    r = diff_files(a, b)
    assert r.count == 1
    assert r.lines == [f"<{path}> at t=19: values differ at index 37: {old:.6g} vs 0.25"]


def test_vector_arrays_report_the_element(bakes):
    a = bakes[0]
    path = Sdf.Path(f"{TILE}.primvars:normals")

    t0 = Sdf.Layer.OpenAsAnonymous(str(a)).ListTimeSamplesForPath(path)[0]  # the rest key

    def edit(layer):
        n = np.asarray(layer.QueryTimeSample(path, t0)).copy()
        n[5] = (0, 1, 0)
        n[9] = (1, 0, 0)
        layer.SetTimeSample(path, t0, Vt.Vec3fArray.FromNumpy(n))

    b = edited_copy(a, a.parent / "normals.usda", edit)
    r = diff_files(a, b)
    assert r.lines == [f"<{path}> at t={t0:g}: values differ at index 5: (0, 0, 1) vs (0, 1, 0) (and 1 more)"]


def test_time_sample_sets_are_compared_first(bakes):
    a = bakes[0]
    path = Sdf.Path(f"{TILE}.holeIndices")
    times = Sdf.Layer.OpenAsAnonymous(str(a)).ListTimeSamplesForPath(path)
    assert len(times) >= 2

    def edit(layer):
        layer.EraseTimeSample(path, times[1])

    b = edited_copy(a, a.parent / "fewer.usda", edit)
    r = diff_files(a, b)
    fmt = lambda ts: "[" + ", ".join(f"{t:g}" for t in ts) + "]"  # noqa: E731
    assert r.lines == [f"<{path}> time samples differ: A has {fmt(times)}, B has {fmt(times[:1] + times[2:])}"]


def test_float_tolerance(bakes):
    a = bakes[0]
    cell = Sdf.Path("/LayeredGround.layeredGround:cellSize")  # double
    points = Sdf.Path("/LayeredGround/Rest/Tile_000_000.points")  # float32, static

    def edit(layer):
        layer.GetAttributeAtPath(cell).default += 1e-9
        p = np.asarray(layer.GetAttributeAtPath(points).default).copy()
        p[0, 0] += 3e-7  # above one float32 ulp at 1.0, below the default atol
        layer.GetAttributeAtPath(points).default = Vt.Vec3fArray.FromNumpy(p)

    b = edited_copy(a, a.parent / "nudged.usda", edit)
    assert diff_files(a, b).count == 0
    strict = diff_files(a, b, rtol=0, atol=0)
    assert strict.count == 2
    assert strict.lines[0].startswith(f"<{cell}> default differs: 0.05 vs 0.05")
    assert strict.lines[1].startswith(f"<{points}> default differs: values differ at index 0:")
    assert main(["diff", str(a), str(b), "--atol", "0", "--rtol", "0"]) == 1


def test_metadata_and_missing_specs(bakes):
    a = bakes[0]
    normals = Sdf.Path(f"{REST_TILE}.primvars:normals")

    def edit(layer):
        layer.GetAttributeAtPath(normals).SetInfo("interpolation", "faceVarying")
        layer.pseudoRoot.SetInfo("upAxis", "Y")
        Sdf.CreatePrimInLayer(layer, "/Extra")
        layer.GetPrimAtPath(REST_TILE).RemoveProperty(layer.GetPrimAtPath(REST_TILE).attributes["primvars:st"])
        prim = layer.GetPrimAtPath(TILE)
        prim.customData = {"note": "edited"}

    b = edited_copy(a, a.parent / "meta.usda", edit)
    lines = diff_files(a, b, limit=100).lines
    assert "layer metadata upAxis differs: Z vs Y" in lines
    assert f"<{normals}> interpolation differs: vertex vs faceVarying" in lines
    assert "</Extra>: prim only in B" in lines
    assert f"<{REST_TILE}.primvars:st>: attribute only in A" in lines
    assert f"<{TILE}> customData differs: none vs {{'note': 'edited'}}" in lines
    assert len(lines) == 5


def test_sublayer_file_name_counts(bakes, tmp_path):
    a = bakes[0]

    def edit(layer):
        layer.subLayerPaths[0] = layer.subLayerPaths[0].replace("ball_drop", "ball_slide")

    b = edited_copy(a, a.parent / "other_input.usda", edit)
    assert diff_files(a, b).lines == ["layer metadata subLayers differs: [ball_drop.usda] vs [ball_slide.usda]"]


def test_describe_difference_values():
    assert describe_difference(1, 1) is None
    assert describe_difference(1, 2) == "1 vs 2"
    assert describe_difference(1.0, 1.0 + 1e-9) is None
    assert describe_difference("a", "b") == "a vs b"
    assert describe_difference(Vt.IntArray([1, 2]), Vt.IntArray([1, 2, 3])) == "lengths differ: 2 vs 3"
    assert describe_difference({"x": {"y": 1.0}}, {"x": {"y": 2.0}}) == "key 'x:y': 1 vs 2"
    assert describe_difference(Vt.FloatArray([np.nan]), Vt.FloatArray([np.nan])) is None
    assert describe_difference(1, 1.0) == "1 (int) vs 1 (float)"


def test_missing_or_unreadable_file(bakes, tmp_path, capsys):
    a = bakes[0]
    missing = tmp_path / "missing.usda"
    with pytest.raises(InputError, match=r"^cannot open @.*missing\.usda@: no such file$"):
        diff_files(a, missing)
    garbage = tmp_path / "garbage.usda"
    garbage.write_text("not usd\n")
    with pytest.raises(InputError, match="garbage.usda"):
        diff_files(garbage, a)
    capsys.readouterr()
    assert main(["diff", str(a), str(missing)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing.usda" in err and "Traceback" not in err
    assert main(["diff", str(garbage), str(a)]) == 2


@pytest.mark.parametrize("flag, value", [("--atol", "-1"), ("--rtol", "nan"), ("--max", "-1"), ("--rtol", "x")])
def test_bad_tolerances_are_usage_errors(bakes, capsys, flag, value):
    a = bakes[0]
    with pytest.raises(SystemExit) as e:
        main(["diff", str(a), str(a), flag, value])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"argument {flag}: '{value}'" in err, err


def test_equal_bakes_say_so_on_stderr_only(bakes, capsys):
    a, b, _ = bakes
    assert main(["diff", str(a), str(b)]) == 0
    out, err = capsys.readouterr()
    assert out == "" and err == f"usdlayer: @{a}@ and @{b}@ match (rtol 1e-06, atol 1e-06)\n"


@pytest.fixture(scope="module")
def contour_bakes(tmp_path_factory):
    """One input baked twice with outline 'contour' (contract v9: lower layers' tiles hold points
    samples), into different folders."""
    root = tmp_path_factory.mktemp("diff_contour")
    src = root / "in" / "ball_tunnel.usda"
    src.parent.mkdir()
    shutil.copy(ROOT / "samples" / "ball_tunnel.usda", src)
    flags = ["--outline", "contour", "--layer-count", "3", "--tile-size", "16", "--frames", "1:40"]
    return tuple(bake(src, root / name / "out.usdc", *flags) for name in ("a", "b"))


def test_contour_bakes_compare_lower_layers_points(contour_bakes, capsys):
    a, b = contour_bakes
    la = Sdf.Layer.OpenAsAnonymous(str(a))
    sampled = sorted(str(p.path) for p in la.GetPrimAtPath("/LayeredGround/Layer_001").nameChildren
                     if la.ListTimeSamplesForPath(p.path.AppendProperty("points")))
    assert sampled, "no lower-layer points samples to compare"
    assert main(["diff", str(a), str(b), "--rtol", "0", "--atol", "0"]) == 0
    path = Sdf.Path(f"{sampled[0]}.points")
    t = la.ListTimeSamplesForPath(path)[-1]

    def edit(layer):  # one vertex of one lower-layer sample moved 0.01 along x
        v = np.asarray(layer.QueryTimeSample(path, t)).copy()
        v[20, 0] += 0.01
        layer.SetTimeSample(path, t, Vt.Vec3fArray.FromNumpy(v))

    c = edited_copy(b, b.parent / "edited.usdc", edit)
    r = diff_files(a, c)
    assert r.count == 1 and r.lines[0].startswith(f"<{path}> at t={t:g}: values differ at index 20"), r.lines
    capsys.readouterr()
    assert main(["diff", str(a), str(c), "--rtol", "0", "--atol", "0"]) == 1
