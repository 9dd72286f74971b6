"""usdlayer validate: the project's USD validators, run with the built-in ones.

A fresh bake validates clean; then each check gets a copy of it with one
thing broken (edited through Sdf and exported), and must report exactly that.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdValidation, Vt

from usd_layered_ground.cli import main
from usd_layered_ground.errors import InputError
from usd_layered_ground.tools.validation import register_validators, validator_names
from usd_layered_ground.tools.validate import validate_file
from tests.conftest import ROOT

SAMPLE = ROOT / "samples" / "ball_drop.usda"
SMALL = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "--frames", "1:20"]
TOP = "/LayeredGround/Layer_000/Tile_002_002"  # under the ball: carved from frame 18
DEEP = "/LayeredGround/Rest/Tile_000_000"  # the rest state every layer inherits: static


@pytest.fixture(scope="module")
def baked(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("validate")
    src = root / "ball_drop.usda"
    shutil.copy(SAMPLE, src)
    out = root / "baked.usda"
    assert main(["bake", str(src), str(out), "-q", *SMALL]) == 0
    return out


@pytest.fixture(scope="module")
def layer(baked) -> Sdf.Layer:
    """The bake's root layer, read-only for the tests."""
    return Sdf.Layer.OpenAsAnonymous(str(baked))


_copies = iter(range(10**6))


def corrupt(baked: Path, edit) -> Path:
    """A copy of the bake (beside it, so the input still resolves) after edit(layer)."""
    layer = Sdf.Layer.OpenAsAnonymous(str(baked))
    edit(layer)
    out = baked.with_name(f"corrupt_{next(_copies)}.usda")
    assert layer.Export(str(out))
    return out


def sample(layer: Sdf.Layer, path: str, t: float) -> np.ndarray:
    return np.asarray(layer.QueryTimeSample(Sdf.Path(path), t)).copy()


def times(layer: Sdf.Layer, path: str) -> list[float]:
    return layer.ListTimeSamplesForPath(Sdf.Path(path))


def set_sample(path: str, t: float, value, vt):
    return lambda layer: layer.SetTimeSample(Sdf.Path(path), t, vt.FromNumpy(np.ascontiguousarray(value)))


def last_carved_time(layer: Sdf.Layer) -> float:
    """Last sample of TOP's holes, which is also the last of its opacity, so a
    change there is seen at that one time only."""
    t = times(layer, f"{TOP}.holeIndices")[-1]
    assert times(layer, f"{TOP}.primvars:displayOpacity")[-1] == t
    assert sample(layer, f"{TOP}.holeIndices", t).size >= 2
    return t


# ----------------------------------------------------------------------


def test_fresh_bake_is_valid(baked, capsys):
    assert validate_file(baked) == []
    assert main(["validate", str(baked)]) == 0
    got = capsys.readouterr()  # data on stdout (none), messages on stderr, as diff's "match"
    assert got.out == "" and got.err == f"usdlayer: @{baked}@ is valid\n"


def test_fresh_usdc_bake_is_valid(baked, tmp_path):
    out = tmp_path / "baked.usdc"
    shutil.copy(SAMPLE, tmp_path / "in.usda")
    assert main(["bake", str(tmp_path / "in.usda"), str(out), "-q", *SMALL]) == 0
    assert validate_file(out) == []


def test_registration_is_once_per_process():
    first = register_validators()
    again = register_validators()
    assert [v.GetMetadata().name for v in first] == validator_names()
    assert [v.GetMetadata().name for v in again] == validator_names()
    registry = UsdValidation.ValidationRegistry()
    all_names = [v.GetMetadata().name for v in registry.GetOrLoadAllValidators()]
    for name in validator_names():
        assert all_names.count(name) == 1


# --- one test per check -------------------------------------------------


def test_opacity_length(baked, layer):
    t = last_carved_time(layer)
    op = sample(layer, f"{TOP}.primvars:displayOpacity", t)
    bad = corrupt(baked, set_sample(f"{TOP}.primvars:displayOpacity", t, op[:-1], Vt.FloatArray))
    assert validate_file(bad) == [
        f"<{TOP}.primvars:displayOpacity> at t={t:g}: 63 values for 64 faces (uniform: one per face)"]


def set_default(path: str, fn, vt):
    def edit(layer):
        attr = layer.GetAttributeAtPath(path)
        attr.default = vt.FromNumpy(np.ascontiguousarray(fn(np.asarray(attr.default).copy())))
    return edit


def test_normals_length(baked, layer):
    bad = corrupt(baked, set_default(f"{DEEP}.primvars:normals", lambda n: n[:-1], Vt.Vec3fArray))
    assert validate_file(bad) == [
        f"<{DEEP}.primvars:normals>: 80 values for 81 points (vertex: one per point)"]


def test_st_length(baked):
    def edit(layer):
        attr = layer.GetAttributeAtPath(f"{DEEP}.primvars:st")
        attr.default = Vt.Vec2fArray.FromNumpy(np.asarray(attr.default)[:-2].copy())

    assert validate_file(corrupt(baked, edit)) == [
        f"<{DEEP}.primvars:st>: 79 values for 81 points (vertex: one per point)"]


def test_primvar_interpolation(baked):
    def edit(layer):
        layer.GetAttributeAtPath(f"{DEEP}.primvars:normals").SetInfo("interpolation", "faceVarying")

    assert validate_file(corrupt(baked, edit)) == [
        f"<{DEEP}.primvars:normals>: interpolation is faceVarying, the contract requires vertex"]


def test_face_vertex_index_out_of_range(baked):
    def edit(layer):
        attr = layer.GetAttributeAtPath(f"{DEEP}.faceVertexIndices")
        idx = np.asarray(attr.default).copy()
        idx[7] = 999
        attr.default = Vt.IntArray.FromNumpy(idx)

    assert validate_file(corrupt(baked, edit)) == [
        f"<{DEEP}.faceVertexIndices>: index 999 at position 7 is out of range [0, 81)"]


def test_hole_not_carved(baked, layer):
    t = last_carved_time(layer)
    holes = sample(layer, f"{TOP}.holeIndices", t)
    op = sample(layer, f"{TOP}.primvars:displayOpacity", t)
    face = int(np.flatnonzero(op == 1)[0])
    bad = corrupt(baked, set_sample(f"{TOP}.holeIndices", t, np.sort(np.append(holes, face)), Vt.IntArray))
    assert validate_file(bad) == [f"<{TOP}.holeIndices> at t={t:g}: index {face} is not carved (displayOpacity 1)"]


def test_carved_face_not_a_hole(baked, layer):
    t = last_carved_time(layer)
    holes = sample(layer, f"{TOP}.holeIndices", t)
    bad = corrupt(baked, set_sample(f"{TOP}.holeIndices", t, holes[1:], Vt.IntArray))
    assert validate_file(bad) == [
        f"<{TOP}.holeIndices> at t={t:g}: face {holes[0]} is carved (displayOpacity 0) but not listed"]


def test_holes_unsorted(baked, layer):
    t = last_carved_time(layer)
    holes = sample(layer, f"{TOP}.holeIndices", t)
    swapped = holes.copy()
    swapped[[0, 1]] = holes[[1, 0]]
    bad = corrupt(baked, set_sample(f"{TOP}.holeIndices", t, swapped, Vt.IntArray))
    assert validate_file(bad) == [
        f"<{TOP}.holeIndices> at t={t:g}: not sorted ascending: {holes[1]} before {holes[0]} at position 0"]


def test_holes_duplicate(baked, layer):
    t = last_carved_time(layer)
    holes = sample(layer, f"{TOP}.holeIndices", t)
    bad = corrupt(baked, set_sample(f"{TOP}.holeIndices", t, np.insert(holes, 0, holes[0]), Vt.IntArray))
    assert validate_file(bad) == [
        f"<{TOP}.holeIndices> at t={t:g}: index {holes[0]} appears more than once (positions 0, 1)"]


def test_hole_out_of_range(baked, layer):
    t = last_carved_time(layer)
    holes = sample(layer, f"{TOP}.holeIndices", t)
    bad = corrupt(baked, set_sample(f"{TOP}.holeIndices", t, np.append(holes, 64), Vt.IntArray))
    assert validate_file(bad) == [
        f"<{TOP}.holeIndices> at t={t:g}: index 64 at position {holes.size} is out of range [0, 64)"]


def test_extent_too_small(baked, layer):
    t = times(layer, f"{TOP}.extent")[-1]
    ext = sample(layer, f"{TOP}.extent", t)
    ext[1, 2] -= 0.01  # the top layer lies at height 0: every point is now above the box
    bad = corrupt(baked, set_sample(f"{TOP}.extent", t, ext, Vt.Vec3fArray))
    problems = validate_file(bad)
    assert len(problems) == 1
    assert re.fullmatch(rf"<{TOP}\.extent> at t={t:g}: \[\(.*\), \(.*\)\] does not contain point 0 "
                        r"\(.*\) \(and \d+ more\)", problems[0]), problems[0]


def test_static_extent_checked_too(baked):
    def edit(layer):
        attr = layer.GetAttributeAtPath(f"{DEEP}.extent")
        ext = np.asarray(attr.default).copy()
        ext[0, 0] += 0.01  # min x: the first column of points falls outside
        attr.default = Vt.Vec3fArray.FromNumpy(ext)

    problems = validate_file(corrupt(baked, edit))
    assert len(problems) == 1 and problems[0].startswith(f"<{DEEP}.extent>: [")
    assert problems[0].endswith("does not contain point 0 (0, 0, 0) (and 8 more)")  # tile-local (v4)


def test_normal_not_unit(baked, layer):
    def double(n):
        n[3] *= 2
        return n

    bad = corrupt(baked, set_default(f"{DEEP}.primvars:normals", double, Vt.Vec3fArray))
    assert validate_file(bad) == [f"<{DEEP}.primvars:normals>: normal 3 has length 2, not 1"]


@pytest.mark.parametrize("value", [1.5, -0.5, float("nan")])
def test_opacity_out_of_range(baked, layer, value):
    t = last_carved_time(layer)
    op = sample(layer, f"{TOP}.primvars:displayOpacity", t)
    face = int(np.flatnonzero(op == 1)[0])
    op[face] = value
    bad = corrupt(baked, set_sample(f"{TOP}.primvars:displayOpacity", t, op, Vt.FloatArray))
    assert validate_file(bad) == [
        f"<{TOP}.primvars:displayOpacity> at t={t:g}: value {value:g} at face {face} is outside [0, 1]"]


def test_first_sample_must_be_the_rest_state(baked, layer):
    # TOP first changes after the first frame: its first opacity sample is a
    # rest key. Dropping it leaves frames 1..t0 reading the changed state.
    path = f"{TOP}.primvars:displayOpacity"
    ts = times(layer, path)
    assert ts[0] > 1 and np.all(sample(layer, path, ts[0]) == 1) and len(ts) >= 2
    bad = corrupt(baked, lambda lyr: lyr.EraseTimeSample(Sdf.Path(path), ts[0]))
    problems = validate_file(bad)
    assert (f"<{path}> at t={ts[1]:g}: the first sample is not the rest value of "
            f"</LayeredGround/Rest/Tile_002_002.primvars:displayOpacity>, so frames 1 to {ts[1]:g} read a "
            f"changed state") in problems
    # the rest key of holeIndices now disagrees with the opacity: also reported
    assert len(problems) == 2 and problems[0].startswith(f"<{TOP}.holeIndices> at t={ts[0]:g}: face ")


def test_a_sample_at_the_first_frame_needs_no_rest_key(baked, layer):
    path = f"{TOP}.primvars:displayOpacity"
    ts = times(layer, path)
    value = sample(layer, path, ts[0])  # the rest key, copied to the first frame
    bad = corrupt(baked, lambda lyr: lyr.SetTimeSample(Sdf.Path(path), 1, Vt.FloatArray.FromNumpy(value)))
    assert validate_file(bad) == []


# --- built-in validators, exit codes ------------------------------------


def test_builtin_errors_count(baked):
    bad = corrupt(baked, lambda layer: layer.pseudoRoot.ClearInfo("upAxis"))
    problems = validate_file(bad)
    assert len(problems) == 1
    assert problems[0].endswith("[usdGeomValidators:StageMetadataChecker.MissingUpAxisMetadata]")


def test_builtin_warnings_do_not_fail(baked, capsys):
    registry = UsdValidation.ValidationRegistry()
    name = "layeredGroundTest:Warn"
    if not registry.HasValidator(name):
        def task(prim, time_range):
            if prim.GetPath() != Sdf.Path("/WarnMe"):
                return []
            site = UsdValidation.ValidationErrorSite(prim.GetStage(), prim.GetPath())
            return [UsdValidation.ValidationError("W", UsdValidation.ValidationErrorType.Warn, [site],
                                                  "</WarnMe>: a warning")]

        registry.RegisterPrimValidator(
            UsdValidation.ValidatorMetadata(name=name, doc="test only", keywords=["layeredGroundTest"]), task)

    def edit(layer):
        Sdf.CreatePrimInLayer(layer, "/WarnMe").specifier = Sdf.SpecifierDef

    odd = corrupt(baked, edit)
    with pytest.warns(UserWarning, match="</WarnMe>: a warning"):
        assert validate_file(odd) == []
    assert main(["validate", str(odd)]) == 0
    captured = capsys.readouterr()
    assert "usdlayer: warning: </WarnMe>: a warning [layeredGroundTest:Warn.W]" in captured.err
    assert captured.err.endswith("is valid\n") and captured.out == ""


def test_problems_exit_1(baked, layer, capsys):
    t = last_carved_time(layer)
    holes = sample(layer, f"{TOP}.holeIndices", t)
    bad = corrupt(baked, set_sample(f"{TOP}.holeIndices", t, holes[::-1], Vt.IntArray))
    assert main(["validate", str(bad)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[-1] == f"{len(out) - 1} problem(s) in @{bad}@"
    assert all(line.startswith(f"<{TOP}.holeIndices> at t={t:g}: ") for line in out[:-1])


def test_not_a_bake_exit_2(tmp_path, capsys):
    src = tmp_path / "ball_drop.usda"
    shutil.copy(SAMPLE, src)
    with pytest.raises(InputError, match=r"^@.*ball_drop\.usda@ is not a usdlayer bake: its root layer has "
                                         r"no </LayeredGround> prim$"):
        validate_file(src)
    assert main(["validate", str(src)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is not a usdlayer bake" in err


def test_unreadable_exit_2(tmp_path, capsys):
    missing = tmp_path / "missing.usda"
    with pytest.raises(InputError, match=r"^cannot open @.*missing\.usda@: no such file$"):
        validate_file(missing)
    assert main(["validate", str(missing)]) == 2
    garbage = tmp_path / "garbage.usdc"
    garbage.write_bytes(b"\0not a crate file")
    assert main(["validate", str(garbage)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(line.startswith("usdlayer: error: cannot open @") for line in err)


def test_moved_bake_reports_its_missing_input(baked, tmp_path, capfd):
    moved = tmp_path / "elsewhere" / "deeper" / "baked.usda"
    moved.parent.mkdir(parents=True)
    shutil.copy(baked, moved)  # its relative sublayer path no longer resolves
    capfd.readouterr()
    assert main(["validate", str(moved)]) == 1
    captured = capfd.readouterr()  # file descriptors: USD's C++ diagnostics too
    assert "[usdValidation:CompositionErrorTest.CompositionError]" in captured.out
    assert captured.err == ""  # USD's own warnings are not repeated on stderr


@pytest.fixture(scope="module")
def messy_input(tmp_path_factory) -> tuple[Path, Path]:
    """(input, bake): an input with problems of its own (an unresolved reference,
    a materialBind GeomSubset with familyType unset), and a good bake of it."""
    root = tmp_path_factory.mktemp("messy")
    src = root / "shot.usda"
    shutil.copy(SAMPLE, src)
    stage = Usd.Stage.Open(str(src))
    stage.DefinePrim("/World/Ref").GetReferences().AddReference("./no_such_asset.usda")
    ground = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Ground"))
    UsdGeom.Subset.CreateGeomSubset(ground, "mud", "face", Vt.IntArray([0]), "materialBind")
    stage.Save()
    out = root / "baked.usdc"
    assert main(["bake", str(src), str(out), "-q", *SMALL]) == 0  # a warning for the reference
    return src, out


def test_the_inputs_problems_are_a_warning_naming_it_not_the_bakes(messy_input, capfd):
    src, out = messy_input
    with pytest.warns(UserWarning) as got:
        assert validate_file(out) == []
    lines = [str(w.message) for w in got]
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"the input @{src}@ (composed under the bake) has 3 problems of its own, "
                               "not the bake's; they do not fail validate")
    for found in ("no_such_asset.usda", "[usdShadeValidators:SubsetsMaterialBindFamily.InvalidFamilyType]",
                  "[usdValidation:CompositionErrorTest.CompositionError]"):
        assert found in lines[0]
    capfd.readouterr()
    assert main(["validate", str(out)]) == 0
    captured = capfd.readouterr()
    assert captured.out == ""  # no problem line: none is the bake's
    err = captured.err.splitlines()
    assert err == [f"usdlayer: warning: {lines[0]}", f"usdlayer: @{out}@ is valid"]


def test_strict_counts_the_inputs_problems(messy_input, capsys):
    src, out = messy_input
    problems = validate_file(out, strict=True)
    assert len(problems) == 3 and all(p.startswith(f"the input @{src}@: ") for p in problems), problems
    assert main(["validate", "--strict", str(out)]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[:-1] == problems
    assert lines[-1] == f"3 problem(s) in @{out}@ (3 of them its input's, --strict)"


def test_a_problem_the_bake_authors_still_fails_over_a_messy_input(messy_input, capsys):
    src, out = messy_input
    bad = out.with_name("no_up_axis.usda")  # beside it, so the input still resolves
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    layer.pseudoRoot.ClearInfo("upAxis")
    assert layer.Export(str(bad))
    with pytest.warns(UserWarning, match=r"^the input @.*@ \(composed under the bake\) has 3 problems"):
        problems = validate_file(bad)
    assert len(problems) == 1 and problems[0].endswith(
        "[usdGeomValidators:StageMetadataChecker.MissingUpAxisMetadata]"), problems
    assert main(["validate", "--strict", str(bad)]) == 1
    assert capsys.readouterr().out.splitlines()[-1] == f"4 problem(s) in @{bad}@ (3 of them its input's, --strict)"


def test_a_fault_in_a_changed_tile_names_the_tile_not_the_rest_class(baked):
    def edit(layer):
        for k in (0, 1):
            tile = layer.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}/Tile_002_002")
            tile.RemoveProperty(tile.attributes["holeIndices"])

    problems = validate_file(corrupt(baked, edit))
    assert problems and all(p.startswith(("</LayeredGround/Layer_000/Tile_002_002.holeIndices>",
                                          "</LayeredGround/Layer_001/Tile_002_002.holeIndices>"))
                            for p in problems), problems
    assert any("Layer_001" in p for p in problems)
