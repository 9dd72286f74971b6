"""One name per concept (docs/names.md): the deprecated spellings of flags, keywords and
TOML keys still bake what their new names bake, each with one warning naming the new one."""

from __future__ import annotations

import warnings

import pytest

import usd_layered_ground as lg
from usd_layered_ground.cli import main
from usd_layered_ground.errors import RenamedWarning
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.tools.info import bake_info

NEW = ["--cell-size", "0.1", "--layer-count", "3", "--tile-size", "8", "--layer-spacing", "0.05"]
OLD = ["--cell", "0.1", "--layers", "3", "--tile", "8", "--spacing", "0.05"]


def _warnings(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("usdlayer: warning: ")]


def test_deprecated_flags_bake_the_same_with_one_warning_each(sample, tmp_path, capsys):
    inp = sample("ball_drop")
    assert main(["bake", str(inp), str(tmp_path / "new.usdc"), *NEW, "-qq"]) == 0
    assert _warnings(capsys.readouterr().err) == []
    assert main(["bake", str(inp), str(tmp_path / "old.usdc"), *OLD, "-qq"]) == 0
    assert _warnings(capsys.readouterr().err) == [
        "usdlayer: warning: --cell is deprecated, use --cell-size (layeredGround:cellSize)",
        "usdlayer: warning: --layers is deprecated, use --layer-count (layeredGround:layerCount)",
        "usdlayer: warning: --spacing is deprecated, use --layer-spacing (layeredGround:layerSpacing)",
        "usdlayer: warning: --tile is deprecated, use --tile-size (layeredGround:tileSize)"]
    d = diff_files(str(tmp_path / "new.usdc"), str(tmp_path / "old.usdc"), rtol=0, atol=0)
    assert d.count == 0, d.lines


def test_a_flag_and_its_old_spelling_together_are_refused(sample, tmp_path, capsys):
    out = tmp_path / "o.usdc"
    assert main(["bake", str(sample("ball_drop")), str(out), "--layers", "3", "--layer-count", "4"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--layer-count and --layers are the same parameter" in err, err
    assert not out.exists()


def test_deprecated_keys_of_a_parameter_file_warn_from_bake_and_init(sample, tmp_path, capsys):
    toml = tmp_path / "p.toml"
    toml.write_text("layers = 3\nblend = 0.25\ncell = 0.1\ntile = 8\n")
    assert main(["bake", str(sample("ball_drop")), str(tmp_path / "o.usdc"), "--params", str(toml),
                 "-qq"]) == 0
    got = _warnings(capsys.readouterr().err)
    assert f"usdlayer: warning: parameter file @{toml}@: layers is deprecated, use layer_count " \
           f"(layeredGround:layerCount)" in got
    assert f"usdlayer: warning: parameter file @{toml}@: blend is deprecated, use blend_fraction " \
           f"(layeredGround:blendFraction)" in got
    assert main(["init", str(sample("ball_drop")), str(tmp_path / "shot.usda"), "--params", str(toml)]) == 0
    assert sum("is deprecated, use" in w for w in _warnings(capsys.readouterr().err)) == 4


def test_deprecated_keywords_warn_once_each_naming_the_caller(sample, tmp_path):
    inp = sample("ball_drop")
    with pytest.warns(RenamedWarning) as caught:
        old = lg.bake(inp, tmp_path / "old.usdc", cell=0.1, layers=3, tile=8, rings=2,
                      ring_heights=[0.2, 0.1], filter_sizes=[1, 1], blend=0.25)
    assert sorted(str(w.message) for w in caught) == [
        f"keyword: {o} is deprecated, use {n} ({u})" for o, n, u in sorted([
            ("blend", "blend_fraction", "layeredGround:blendFraction"),
            ("cell", "cell_size", "layeredGround:cellSize"),
            ("layers", "layer_count", "layeredGround:layerCount"),
            ("rings", "ring_count", "layeredGround:ringCount"),
            ("tile", "tile_size", "layeredGround:tileSize")])]
    assert {w.filename for w in caught} == {__file__}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new names: not a word
        new = lg.bake(inp, tmp_path / "new.usdc", cell_size=0.1, layer_count=3, tile_size=8,
                      ring_count=2, ring_heights=[0.2, 0.1], filter_sizes=[1, 1], blend_fraction=0.25)
    assert old.carved_faces == new.carved_faces > 0
    d = diff_files(str(tmp_path / "new.usdc"), str(tmp_path / "old.usdc"), rtol=0, atol=0)
    assert d.count == 0, d.lines
    info = bake_info(tmp_path / "new.usdc")
    with pytest.warns(RenamedWarning, match="BakeInfo.cell is renamed cell_size"):
        assert info.cell == info.cell_size == (0.1, 0.1)
