"""Baking a stage that holds an earlier bake: the earlier one is ignored for detection and
fully overridden, so the composed result is that of a bake of the clean shot."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd

from usd_layered_ground.cli import main


def _composed(path, variant=None):
    """{prim path: {attribute: [value at every frame]}} of every active prim under /LayeredGround,
    with the ``holes`` variant ``variant`` selected (a bake of holes "both")."""
    st = Usd.Stage.Open(str(path))
    if variant is not None:
        st.GetPrimAtPath("/LayeredGround").GetVariantSet("holes").SetVariantSelection(variant)
    frames = range(int(st.GetStartTimeCode()), int(st.GetEndTimeCode()) + 1)
    out = {}
    for prim in Usd.PrimRange(st.GetPrimAtPath("/LayeredGround")):
        if prim.GetPath().name == "Rest":  # a class: what inherits it is compared
            continue
        attrs = {}
        for a in prim.GetAttributes():
            if a.HasValue():
                attrs[a.GetName()] = [a.Get(t) for t in frames]
        out[str(prim.GetPath())] = attrs
    return out


def _same(a, b):
    assert set(a) == set(b), (sorted(set(a) - set(b))[:5], sorted(set(b) - set(a))[:5])
    for path in a:
        assert set(a[path]) == set(b[path]), path
        for name, va in a[path].items():
            for t, (x, y) in enumerate(zip(va, b[path][name])):
                assert (np.array_equal(np.asarray(x), np.asarray(y)) if x is not None and y is not None
                        else x is y), f"{path}.{name} differs at frame index {t}"


_HEAD = ('    upAxis = "Z"\n    metersPerUnit = 1\n    startTimeCode = 1\n    endTimeCode = 36\n'
         '    framesPerSecond = 24\n    timeCodesPerSecond = 24\n)\n')


@pytest.mark.parametrize("how", ["sublayered", "referenced"])
@pytest.mark.parametrize("old", [["--cell-size", "0.05", "--layer-count", "6"], ["--cell-size", "0.1", "--layer-count", "3"]],
                         ids=["finer-deeper-earlier-bake", "same-grid-earlier-bake"])
def test_a_rebake_of_a_shot_holding_a_bake_composes_as_a_bake_of_the_clean_shot(sample, tmp_path, capsys, old,
                                                                                  how):
    inp = sample("ball_drop")
    first = tmp_path / "first.usdc"
    assert main(["bake", str(inp), str(first), *old, "--tile-size", "8", "-qq"]) == 0
    shot = tmp_path / "shot.usda"
    if how == "sublayered":  # a shot that sublayers last week's bake
        shot.write_text(f'#usda 1.0\n(\n    subLayers = [@{first.name}@]\n' + _HEAD)
    else:  # the clean shot, with last week's bake referenced in at /LayeredGround
        shot.write_text(f'#usda 1.0\n(\n    subLayers = [@{inp.name}@]\n' + _HEAD +
                        f'\nover "LayeredGround" (\n    prepend references = @{first.name}@\n)\n{{\n}}\n')
    new = ["--cell-size", "0.1", "--layer-count", "3", "--tile-size", "8", "-qq"]
    capsys.readouterr()
    assert main(["bake", str(shot), str(tmp_path / "again.usdc"), *new]) == 0
    err = capsys.readouterr().err
    assert err.count("already holds a bake at </LayeredGround>") == 1 and "first.usdc@" in err
    assert main(["bake", str(inp), str(tmp_path / "clean.usdc"), *new]) == 0
    _same(_composed(tmp_path / "clean.usdc"), _composed(tmp_path / "again.usdc"))
    assert main(["validate", str(tmp_path / "again.usdc")]) == 0


@pytest.mark.parametrize("old,new", [("both", "opacity"), ("both", "topology"), ("both", "both"),
                                     ("topology", "opacity")])
def test_a_rebake_over_an_earlier_bake_of_another_hole_form(sample, tmp_path, capsys, old, new):
    """Every hole form over every other: each variant of the re-bake composes as
    that variant of a bake of the clean shot."""
    inp = sample("ball_drop")
    first = tmp_path / "first.usdc"
    assert main(["bake", str(inp), str(first), "--cell-size", "0.05", "--layer-count", "6", "--tile-size", "8",
                 "--holes", old, "-qq"]) == 0
    shot = tmp_path / "shot.usda"
    shot.write_text(f'#usda 1.0\n(\n    subLayers = [@{first.name}@]\n' + _HEAD)
    args = ["--cell-size", "0.1", "--layer-count", "3", "--tile-size", "8", "--holes", new, "-qq"]
    assert main(["bake", str(shot), str(tmp_path / "again.usdc"), *args]) == 0
    assert main(["bake", str(inp), str(tmp_path / "clean.usdc"), *args]) == 0
    for variant in (["opacity", "topology"] if new == "both" else [None]):
        _same(_composed(tmp_path / "clean.usdc", variant), _composed(tmp_path / "again.usdc", variant))
    assert main(["validate", str(tmp_path / "again.usdc")]) == 0


def test_holes_both_refuses_to_override_an_earlier_bake_of_local_holes(sample, tmp_path, capsys):
    inp = sample("ball_drop")
    first = tmp_path / "first.usdc"
    assert main(["bake", str(inp), str(first), "--cell-size", "0.1", "--layer-count", "3", "--tile-size", "8", "-qq"]) == 0
    shot = tmp_path / "shot.usda"
    shot.write_text(f'#usda 1.0\n(\n    subLayers = [@{first.name}@]\n' + _HEAD)
    capsys.readouterr()
    assert main(["bake", str(shot), str(tmp_path / "again.usdc"), "--holes", "both", "-qq"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1 and "holes = both cannot override" in err[0] and "'opacity'" in err[0]
    assert not (tmp_path / "again.usdc").exists()
