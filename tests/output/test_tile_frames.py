"""Contract v4: every tile in its own frame (README, The output).

The world-space points of every tile equal a v3 bake's (``tests/reference/v3/``:
bakes of the reference set made by the v3 code, frozen), and nothing else
differs; flat tiles share their rest arrays, which the crate stores once; a rest
surface that is not flat keeps points per tile; ``uvs = false`` leaves st out
and validates; every reader still reads the v3 bakes.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from samples import authoring as A
from tests.conftest import run_bake, tiles, world_points
from tests.reference import make as ref
from tests.tile_frames import unexpected_differences
from usd_layered_ground.tools.maps import write_maps
from usd_layered_ground.usd import contract as C
from usd_layered_ground.tools.validation import validate_path

V3 = ref.HERE / "v3"
#: Cases whose rim normals the v3 code took from the machine's BLAS: near a
#: rotated mesh a rounding flipped which triangle was nearest, on one CPU and
#: not on the next (core/fixed.py). Since the fixed-order arithmetic they are
#: the same on every machine but need not be the v3 bake's; all else still is.
BLAS_NORMALS = {"yup-cm-rigid-mesh"}


@pytest.fixture(scope="module", params=["ball_drop-mud", "yup-cm-rigid-mesh"])
def pair(request, tmp_path_factory):
    """(v3 bake, v4 bake) of one reference case, side by side with their input."""
    d = tmp_path_factory.mktemp(request.param)
    new = d / f"{request.param}.usdc"
    ref.bake_case(request.param, new)
    old = d / f"{request.param}.v3.usdc"
    shutil.copy(V3 / new.name, old)
    return old, new


def test_world_points_of_every_tile_equal_the_v3_bake(pair):
    old, new = pair
    assert C.open_bake(old).version == 3 and C.open_bake(new).version == C.UNREFINED_VERSION >= 4
    assert unexpected_differences(str(old), str(new), normals=old.stem[:-3] not in BLAS_NORMALS) == []
    sa, sb = Usd.Stage.Open(str(old)), Usd.Stage.Open(str(new))
    bake = C.open_bake(new)
    for k in range(bake.layers):
        ta, tb = tiles(sa, k), tiles(sb, k)
        assert [m.GetPath() for m in ta] == [m.GetPath() for m in tb]
        for a, b in zip(ta, tb):
            # every v4 tile has a translate of its own, inherited from its rest tile
            assert UsdGeom.Xformable(b).GetOrderedXformOps()[0].GetOpName() == C.TILE_TRANSLATE
            times = sorted(set(a.GetPointsAttr().GetTimeSamples()) | {bake.frame_range[0], bake.frame_range[1]})
            for t in times:
                pa, pb = world_points(a, t), world_points(b, t)
                scale = max(1.0, float(np.abs(pa).max()))
                np.testing.assert_allclose(pb, pa, rtol=0, atol=scale * 2.0 ** -22)
                # heights (the up axis) are the very same float32 values
                up = 2 if bake.up == "Z" else 1
                np.testing.assert_array_equal(np.asarray(b.GetPointsAttr().Get(t))[:, up],
                                              np.asarray(a.GetPointsAttr().Get(t))[:, up])


def test_every_reader_reads_the_v3_bake(pair, tmp_path):
    """info, validate and maps read the frozen v3 bake, and maps find what they find in v4."""
    from usd_layered_ground.tools.info import bake_info

    old, new = pair
    assert validate_path(old).problems == [] and validate_path(new).problems == []
    a, b = bake_info(old), bake_info(new)
    assert (a.contract_version, b.contract_version) == (3, C.UNREFINED_VERSION)
    np.testing.assert_array_equal(a.carved, b.carved)
    import OpenImageIO as oiio

    frame = int(C.open_bake(new).frame_range[1])
    write_maps(str(old), str(tmp_path / "v3"), frames=(frame, frame))
    write_maps(str(new), str(tmp_path / "v4"), frames=(frame, frame))
    names = ["height", "normal", "mask", "depth_open", "depth_carved"]
    if old.stem[:-3] in BLAS_NORMALS:
        names.remove("normal")
    for name in names:
        f = f"{name}.{frame:04d}.exr"
        pa, pb = (oiio.ImageBuf(str(tmp_path / v / f)).get_pixels(oiio.FLOAT) for v in ("v3", "v4"))
        np.testing.assert_array_equal(pa, pb, err_msg=name)


def _flat_bake(tmp_path, size: int, **params):
    inp = tmp_path / f"flat{size}.usda"
    st = A.new_stage(str(inp), start=1, end=3)
    A.add_ground(st, "/World/Ground", size=(size * 0.01, size * 0.01))
    A.add_sphere(st, "/World/Ball", 0.03, [(1, (0.0, 0.0, 0.02)), (3, (0.01, 0.0, 0.0))])
    st.Save()
    out = tmp_path / f"flat{size}_{'_'.join(f'{k}{v}' for k, v in params.items())}.usdc"
    run_bake(inp, out, cell_size=0.01, layer_count=2, tile_size=32, **params)
    return out


def test_flat_tiles_share_their_rest_arrays_and_the_crate_stores_them_once(tmp_path):
    small, big = _flat_bake(tmp_path, 128, uvs=False), _flat_bake(tmp_path, 512, uvs=False)
    layer = Sdf.Layer.FindOrOpen(str(big))
    bake = C.open_bake(big)
    r0, c0 = bake.reached_tiles()[0]
    first = {n: np.asarray(layer.GetAttributeAtPath(f"{C.rest_tile_path(r0, c0)}.{n}").default)
             for n in ("points", "extent", "primvars:normals")}
    assert len(bake.reached_tiles()) < 16  # the ball reaches few tiles: the cover holds the others
    for r, c in bake.reached_tiles():
        for n, v in first.items():  # one array for every tile of a flat ground
            assert np.array_equal(np.asarray(layer.GetAttributeAtPath(f"{C.rest_tile_path(r, c)}.{n}").default), v)
        np.testing.assert_array_equal(bake.tile_offset(r, c),
                                      [bake.grid.vertex_x[c * 32], bake.grid.vertex_y[r * 32], 0.0])
    # 240 more tiles cost what their specs cost, not 240 x 1089 points and normals (26 KB a tile)
    per_tile = (big.stat().st_size - small.stat().st_size) / (bake.grid.tiles_u * bake.grid.tiles_v - 16)
    assert per_tile < 2000, per_tile
    assert validate_path(big).problems == []


def test_without_uvs_st_is_left_out_and_the_bake_validates(tmp_path):
    on, off = _flat_bake(tmp_path, 128), _flat_bake(tmp_path, 128, uvs=False)
    for path, want in ((on, True), (off, False)):
        layer = Sdf.Layer.FindOrOpen(str(path))
        assert layer.GetAttributeAtPath(f"{C.GROUND_PATH}.{C.param_attr('uvs')}").default is want
        has_st = []
        layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: has_st.append(p) if p.name == "primvars:st" else None)
        assert bool(has_st) is want
        assert validate_path(path).problems == []
    assert off.stat().st_size < on.stat().st_size
    # st missing where uvs is true is still a fault
    layer = Sdf.Layer.FindOrOpen(str(on))
    with Sdf.ChangeBlock():
        for r, c in C.open_bake(on).reached_tiles():
            del layer.GetPrimAtPath(C.rest_tile_path(r, c)).properties["primvars:st"]
    broken = on.with_name("broken.usdc")
    layer.Export(str(broken))
    assert any("primvars:st>: missing" in p for p in validate_path(broken).problems)


def test_a_rest_surface_that_is_not_flat_keeps_points_per_tile(tmp_path):
    inp = tmp_path / "hill.usda"
    st = A.new_stage(str(inp), start=1, end=2)
    A.add_ground(st, "/World/Ground", size=(1.28, 1.28), divisions=16,
                 heights=lambda x, y: 0.05 * np.sin(3 * x) * np.cos(2 * y))
    A.add_sphere(st, "/World/Ball", 0.03, [(1, (0.0, 0.0, 0.3)), (2, (0.0, 0.0, 0.3))])
    st.Save()
    out = tmp_path / "hill.usdc"
    with pytest.warns(UserWarning):
        run_bake(inp, out, cell_size=0.04, layer_count=2, tile_size=8)
    bake = C.open_bake(out)
    stage = Usd.Stage.Open(str(out))
    arrays = {np.asarray(bake.tile_array(0, r, c, "points", 1, (81, 3), None)).tobytes() for r, c in bake.tiles()}
    assert len(arrays) == len(bake.tiles())  # every tile its own points, tile-local
    g = bake.grid
    for m in tiles(stage, 0):
        r, c = C.parse_tile_name(m.GetPrim().GetName())
        p = world_points(m, 1).reshape(9, 9, 3)
        j0, j1, i0, i1 = g.tile_faces(r, c)
        np.testing.assert_allclose(p[0, :, 0], g.vertex_x[i0:i1 + 1], atol=1e-6)
        np.testing.assert_allclose(p[:, 0, 1], g.vertex_y[j0:j1 + 1], atol=1e-6)
        assert np.asarray(m.GetPointsAttr().Get(1))[0, :2].tolist() == [0.0, 0.0]
    assert validate_path(out).problems == []
