"""Height-field rest surfaces (``restSurface = "heightField"``): an image read
with OpenImageIO, sampled bilinearly over the ground rectangle. Oracles: the
pixel values themselves at the vertices they sit on, a ``restSurface =
"mesh"`` bake of the same heights, and a map of ``usdlayer maps`` fed back."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Usd, UsdGeom

from samples import authoring as A
from usd_layered_ground.cli import main

from ..conftest import run_bake, world_points
from ..helpers import cli, one_error_line

N = 16  # faces a side: cell 0.125 over a 2 m ground


def _hill() -> np.ndarray:
    """(N + 1, N + 1) float32 — a smooth bump, one value per vertex, row 0 = far edge (+y)."""
    t = np.linspace(-1.0, 1.0, N + 1)
    x, y = np.meshgrid(t, t[::-1])
    return (0.3 * np.exp(-3 * (x * x + (y - 0.2) ** 2))).astype(np.float32)


def _write(path, values: np.ndarray, fmt=oiio.FLOAT) -> None:
    spec = oiio.ImageSpec(values.shape[1], values.shape[0], 1, fmt)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    assert out.write_image(np.ascontiguousarray(values.astype(np.float32)[:, :, None]))
    out.close()


def _shot(path, *, ball=True):
    st = A.new_stage(str(path), up="Z", start=1, end=12)
    A.add_ground(st, "/World/Ground", size=(2.0, 2.0))
    if ball:
        A.add_sphere(st, "/World/Ball", 0.2, [(1, (0.0, 0.0, 0.8)), (12, (0.3, 0.1, 0.15))])
    else:  # a collider that never reaches the ground
        A.add_sphere(st, "/World/Ball", 0.2, [(1, (0.0, 0.0, 3.0)), (12, (0.3, 0.1, 3.0))])
    st.Save()
    return path


def _rest_heights(out) -> np.ndarray:
    """(N + 1, N + 1) — the rest class's top-layer heights, by vertex (row 0 = y min), through USD."""
    st = Usd.Stage.Open(str(out))
    h = np.full((N + 1, N + 1), np.nan)
    x0 = y0 = -1.0
    for prim in st.GetPrimAtPath("/LayeredGround/Rest").GetAllChildren():
        pts = world_points(UsdGeom.Mesh(prim))  # v4: tile-local points, placed by the tile's translate
        i = np.rint((pts[:, 0] - x0) / 0.125).astype(int)
        j = np.rint((pts[:, 1] - y0) / 0.125).astype(int)
        h[j, i] = pts[:, 2]
    assert not np.isnan(h).any()
    return h


GRID = dict(cell_size=0.125, layer_count=4, tile_size=8)


def test_the_rest_surface_is_the_image_at_its_vertices(tmp_path):
    hill = _hill()
    _write(tmp_path / "hill.exr", hill)
    inp = _shot(tmp_path / "shot.usda")
    run_bake(inp, tmp_path / "o.usdc", rest_surface="heightField", rest_height_field=str(tmp_path / "hill.exr"),
             rest_height_scale=2.0, rest_height_offset=-0.1, **GRID)
    want = 0.0 - 0.1 + 2.0 * hill[::-1].astype(np.float64)  # ground at 0; row 0 of the image is +y
    assert np.allclose(_rest_heights(tmp_path / "o.usdc"), want, rtol=0, atol=1e-6)


def test_a_height_field_bakes_as_a_mesh_of_the_same_heights(tmp_path):
    hill = _hill()
    _write(tmp_path / "hill.exr", hill)
    inp = _shot(tmp_path / "shot.usda")
    st = Usd.Stage.Open(str(inp))
    t = np.linspace(-1.0, 1.0, N + 1)
    x, y = np.meshgrid(t, t)
    v = np.stack([x.ravel(), y.ravel(), hill[::-1].ravel().astype(np.float64)], axis=1)
    idx = np.arange((N + 1) ** 2).reshape(N + 1, N + 1)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:]], axis=-1).reshape(-1, 3)
    quads2 = np.stack([idx[:-1, :-1], idx[1:, 1:], idx[1:, :-1]], axis=-1).reshape(-1, 3)
    A.add_mesh(st, "/World/Terrain", v, np.concatenate([quads, quads2]))
    st.Save()
    run_bake(inp, tmp_path / "field.usdc", rest_surface="heightField",
             rest_height_field=str(tmp_path / "hill.exr"), ground="/World/Ground", **GRID)
    run_bake(inp, tmp_path / "mesh.usdc", rest_surface="mesh", rest_mesh="/World/Terrain",
             ground="/World/Ground", **GRID)
    assert np.allclose(_rest_heights(tmp_path / "field.usdc"), _rest_heights(tmp_path / "mesh.usdc"),
                       rtol=0, atol=1e-5)


@pytest.mark.parametrize("ext,fmt,top", [(".png", oiio.UINT8, 255), (".tif", oiio.UINT16, 65535)])
def test_8_and_16_bit_images_read_as_0_to_1(tmp_path, ext, fmt, top):
    steps = np.rint(_hill() / 0.3 * top) / top
    _write(tmp_path / f"hill{ext}", steps, fmt)
    inp = _shot(tmp_path / "shot.usda")
    run_bake(inp, tmp_path / "o.usdc", rest_surface="heightField", rest_height_field=str(tmp_path / f"hill{ext}"),
             rest_height_scale=0.3, **GRID)
    assert np.allclose(_rest_heights(tmp_path / "o.usdc"), 0.3 * steps[::-1], rtol=0, atol=1e-6)


def test_a_height_map_fed_back_as_the_rest_surface_reproduces_the_ground(tmp_path):
    inp = _shot(tmp_path / "shot.usda")
    first = tmp_path / "first.usdc"
    run_bake(inp, first, **GRID)
    assert main(["maps", str(first), "--frames", "12:12", "-o", str(tmp_path / "maps"), "-q"]) == 0
    flat = _shot(tmp_path / "flat.usda", ball=False)
    again = tmp_path / "again.usdc"
    run_bake(flat, again, rest_surface="heightField", rest_height_field=str(tmp_path / "maps" / "height.0012.exr"),
             **GRID)
    st = Usd.Stage.Open(str(first))
    top = np.full((N + 1, N + 1), np.nan)
    for prim in st.GetPrimAtPath("/LayeredGround/Layer_000").GetChildren():
        pts = world_points(UsdGeom.Mesh(prim), 12)
        i = np.rint((pts[:, 0] + 1.0) / 0.125).astype(int)
        j = np.rint((pts[:, 1] + 1.0) / 0.125).astype(int)
        top[j, i] = pts[:, 2]
    assert np.ptp(top) > 0.01  # the first bake raised a rim to reproduce
    assert np.allclose(_rest_heights(again), top, rtol=0, atol=1e-6)


def test_bad_height_fields_are_one_line(tmp_path):
    inp = _shot(tmp_path / "shot.usda")
    code, err = cli("bake", inp, tmp_path / "o.usdc", "--cell-size", "0.125", "--params",
                    _toml(tmp_path, 'rest_surface = "heightField"\nrest_height_field = "missing.exr"\n'))
    assert code == 1 and "missing.exr" in one_error_line(err)
    _write(tmp_path / "one.exr", _hill())
    code, err = cli("bake", inp, tmp_path / "o.usdc", "--cell-size", "0.125", "--params",
                    _toml(tmp_path, f'rest_surface = "heightField"\nrest_height_field = "{tmp_path / "one.exr"}"\n'
                                    'rest_height_channel = 2\n'))
    assert code == 1 and "channel 2 is not one of them" in one_error_line(err)
    code, err = cli("bake", inp, tmp_path / "o.usdc", "--params", _toml(tmp_path, 'rest_surface = "heightField"\n'))
    assert code == 2 and "restHeightField" in one_error_line(err)
    assert not (tmp_path / "o.usdc").exists()


def _toml(tmp_path, text: str) -> str:
    p = tmp_path / "p.toml"
    p.write_text(text)
    return str(p)


def test_the_hill_roll_sample_carves_a_trench_that_follows_the_hill(tmp_path):
    """samples/hill_roll.usda rests its ground on hill.exr; the ball, half its
    radius in all along, carves as deep on the crest as on the flat."""
    import shutil

    from usd_layered_ground.usd.contract import open_bake

    from ..conftest import SAMPLES

    from samples import copy_sample

    copy_sample("hill_roll", tmp_path / "hill_roll.usda")  # with its crate cache (the ball's path)
    shutil.copy(SAMPLES / "hill.exr", tmp_path / "hill.exr")
    from usd_layered_ground.baking.baker import BakeRequest, bake

    out = tmp_path / "hill.usdc"
    bake(BakeRequest(str(tmp_path / "hill_roll.usda"), str(out)))  # the stage's own parameters
    b = open_bake(out)
    g = b.grid
    deepest = {}
    for k in range(g.layers):
        for r, c in b.tiles():
            op = b.tile_opacity(k, r, c, 48)
            if op is not None and (op == 0).any():
                j0, j1, i0, i1 = g.tile_faces(r, c)
                jj, ii = np.nonzero(op.reshape(j1 - j0, i1 - i0) == 0)
                for x in g.x0 + g.du * (ii + i0 + 0.5):
                    key = "crest" if abs(x) < 0.1 else "flat" if abs(x) > 0.55 else None
                    if key:
                        deepest[key] = max(deepest.get(key, 0), k + 1)
    assert deepest["crest"] >= 3 and abs(deepest["crest"] - deepest["flat"]) <= 1, deepest


def test_a_relative_height_field_in_a_parameter_file_is_read_from_the_file_s_folder(tmp_path, monkeypatch):
    hill = _hill()
    (tmp_path / "maps36").mkdir()
    _write(tmp_path / "maps36" / "h.exr", hill)
    inp = _shot(tmp_path / "shot.usda")
    toml = _toml(tmp_path, 'rest_surface = "heightField"\nrest_height_field = "maps36/h.exr"\n')
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path / "sub")  # the file is ../p.toml from here
    code, err = cli("bake", "../shot.usda", "o.usdc", "--params", "../p.toml", "--cell-size", "0.125",
                    "--layer-count", "4", "--tile-size", "8")
    assert code == 0, err
    assert np.allclose(_rest_heights(tmp_path / "sub" / "o.usdc"), hill[::-1], rtol=0, atol=1e-6)
    from usd_layered_ground.params import load_params_file

    assert load_params_file("../p.toml")["rest_height_field"] == "../maps36/h.exr"
    monkeypatch.chdir(tmp_path)  # from the file's own folder: the path as written
    assert load_params_file("p.toml")["rest_height_field"] == "maps36/h.exr"
    assert load_params_file(toml)["rest_height_field"] == "maps36/h.exr"
    # a path given from Python (as a flag would be) stays relative to the current folder
    monkeypatch.chdir(tmp_path / "sub")
    with pytest.raises(Exception, match="maps36/h.exr"):
        run_bake("../shot.usda", "k.usdc", rest_surface="heightField", rest_height_field="maps36/h.exr", **GRID)
