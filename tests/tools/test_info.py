"""usdlayer info, checked against the bake's own report."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from usd_layered_ground.baking.baker import BakeRequest, bake
from usd_layered_ground.cli import main
from usd_layered_ground.errors import InputError
from usd_layered_ground.tools.info import bake_info, carved_table, info_text
from usd_layered_ground.params import ParamSources
from tests.conftest import ROOT
from tests.helpers import as_v1_layout

SAMPLE = ROOT / "samples" / "ball_drop.usda"


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """(output path, BakeReport) of a small bake through the library API."""
    root = tmp_path_factory.mktemp("info")
    src = root / "ball_drop.usda"
    shutil.copy(SAMPLE, src)
    out = root / "baked.usdc"
    params = ParamSources(above=[("test", {"layer_count": 4, "cell_size": "0.05", "tile_size": 8})])
    report = bake(BakeRequest(str(src), str(out), params, stage_params=False, frames=(1, 24)))
    return out, report


def test_carved_per_frame_matches_the_bake_report(baked):
    out, report = baked
    info = bake_info(out)
    expected = np.cumsum([f.carved_faces_new for f in report.frames])  # faces carved so far, all layers
    assert expected[-1] > 0 and expected[0] == 0  # the ball lands during the range
    np.testing.assert_array_equal(info.frames, [f.time for f in report.frames])
    np.testing.assert_array_equal(info.carved, expected)


def test_counts(baked):
    out, report = baked
    info = bake_info(out)
    g = report.grid
    assert (info.layers, info.tile_rows, info.tile_cols) == (4, g.tiles_v, g.tiles_u) == (4, 5, 5)
    assert (info.grid_nu, info.grid_nv, info.tile_size) == (g.nu, g.nv, 8) == (40, 40, 8)
    assert info.faces == 4 * 40 * 40
    assert (info.first_frame, info.last_frame, info.frames.size) == (1, 24, 24)
    assert info.time_samples == report.samples_written  # every sample the writer set, held keys included
    assert info.file_bytes == os.path.getsize(out)
    assert info.file_format == "usdc"
    assert info.spacing == pytest.approx(0.05)


def test_text(baked, capsys):
    out, report = baked
    text = info_text(out)
    size = os.path.getsize(out)
    total = int(np.sum([f.carved_faces_new for f in report.frames]))
    assert text.splitlines()[0] == f"@{out}@: usdc, {size} bytes ({size / 2**20:.2f} MiB)"
    for line in ["layers: 4, 0.05 apart",
                 "tiles: 5 x 5 per layer (rows x cols) of up to 8 x 8 faces, 100 in all",
                 "grid: 40 x 40 faces of 0.05 x 0.05 (1600 per layer, 6400 in all tiles)",
                 "frames: 1:24 (24 frames)",
                 f"time samples: {report.samples_written}"]:
        assert line in text.splitlines()
    assert f"faces open: {total} at the end, {100 * total / 6400:.2f}% of all faces" in text
    assert main(["info", str(out)]) == 0
    assert capsys.readouterr().out == text + "\n"


def test_a_contour_bake_says_its_outline_and_counts_lower_tiles_with_points(tmp_path):
    """outline 'contour' (contract v9): one line, with the count of lower-layer tiles whose points
    are time-sampled, counted here through the composed stage; a cells bake has no such line."""
    from pxr import Usd

    src = tmp_path / "ball_tunnel.usda"
    shutil.copy(ROOT / "samples" / "ball_tunnel.usda", src)
    out = tmp_path / "contour.usdc"
    assert main(["bake", str(src), str(out), "-q", "--cell-size", "0.05", "--layer-count", "3",
                 "--tile-size", "16", "--frames", "1:40", "--outline", "contour"]) == 0
    stage = Usd.Stage.Open(str(out))
    lower = sum(1 for prim in stage.Traverse() if prim.GetPath().pathElementCount == 3
                and prim.GetParent().GetName() not in ("Layer_000", "Rest") and prim.GetParent().GetName().startswith("Layer_")
                and prim.GetAttribute("points").GetNumTimeSamples() > 0)
    assert lower > 0
    assert bake_info(out).outlined_lower == lower
    assert (f"outline: contour (hole edges on the colliders' contours), {lower} lower-layer tiles with "
            f"points samples") in info_text(out).splitlines()


def test_a_cells_bake_says_nothing_of_its_outline(baked):
    out, _ = baked
    assert bake_info(out).outlined_lower is None
    assert not any(line.startswith("outline") for line in info_text(out).splitlines())


def test_carved_table():
    frames = np.arange(1, 13, dtype=float)
    carved = np.array([0] * 10 + [5, 120])
    assert carved_table(frames, carved, per_row=10) == [
        "   1:   0   0   0   0   0   0   0   0   0   0",
        "  11:   5 120"]


def test_not_a_bake_or_missing(tmp_path, capsys):
    src = tmp_path / "ball_drop.usda"
    shutil.copy(SAMPLE, src)
    with pytest.raises(InputError, match=r"^@.*ball_drop\.usda@ is not a usdlayer bake: its root layer has no </LayeredGround> prim$"):
        info_text(src)
    with pytest.raises(InputError, match=r"no such file"):
        info_text(tmp_path / "missing.usda")
    assert main(["info", str(src)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("usdlayer: error: ")


def test_a_contract_v1_layout_still_reads(baked, tmp_path):
    """v1 held every tile in every layer, with no rest class: info counts the same."""
    from pxr import Sdf

    out, _ = baked
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    as_v1_layout(layer, 4)
    v1 = out.parent / "v1_layout.usdc"  # beside the bake: its sublayer still resolves
    layer.Export(str(v1))
    a, b = bake_info(out), bake_info(v1)
    assert (b.layers, b.tile_rows, b.tile_cols, b.faces) == (a.layers, a.tile_rows, a.tile_cols, a.faces)
    np.testing.assert_array_equal(b.carved, a.carved)
