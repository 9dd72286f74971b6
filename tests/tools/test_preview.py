"""``usdlayer preview``: slices and top views, read back pixel by pixel.

The bakes are small (a 2 m ground at 5 cm cells, 6 layers 5 cm apart, 16-face
tiles) so the features are hand-computable: in ball_drop the ball (radius
0.25) comes to rest with its centre 0.125 above the ground, so it reaches
0.125 below it and carves layers 0, 1 and 2 (at 0, -0.05, -0.10) and leaves
layers 3, 4 and 5 whole.
"""

from __future__ import annotations

import math
import re
import shutil
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

from usd_layered_ground import cli
from usd_layered_ground.tools import image, preview as pv
from usd_layered_ground.usd.contract import open_bake
from samples import authoring
from tests.conftest import ROOT

SAMPLES = ROOT / "samples"
SMALL = ["--cell-size", "0.05", "--layer-count", "6", "--tile-size", "16", "-q"]
SUNK = 30  # ball_drop: the ball has been at rest since frame 20
R, REST_Z = 0.25, 0.125  # ball radius and resting centre height
SPACING = 0.05


def _bake(src: Path, out: Path, *extra: str) -> Path:
    """Bake with displacement off: these tests check the drawing against hand-computed,
    flat-topped layers; displacement is injected where a test needs it."""
    flat = out.parent / "flat.toml"
    flat.write_text("displacement_scale = 0.0\ndisplacement_max = 0.0\n")
    assert cli.main(["bake", str(src), str(out), *SMALL, "--params", str(flat), *extra]) == 0
    return out


@pytest.fixture(scope="module")
def drop(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("drop")
    shutil.copy(SAMPLES / "ball_drop.usda", d / "ball_drop.usda")
    return _bake(d / "ball_drop.usda", d / "drop.usdc")


def _run(*args: str) -> int:
    return cli.main(["preview", *map(str, args)])


def _read(path: Path) -> np.ndarray:
    """(height, width, 3) float32 pixels of an image file, as stored."""
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        return inp.read_image(0, 0, 0, 3, oiio.FLOAT)
    finally:
        inp.close()


def _read_slice(path: Path) -> np.ndarray:
    """Pixels of a slice above its caption band."""
    img = _read(path)
    return img[:-image.CAPTION_PX] if img.shape[1] >= image.CAPTION_MIN_WIDTH else img


def _description(path: Path) -> str:
    inp = oiio.ImageInput.open(str(path))
    try:
        return inp.spec().get_string_attribute("ImageDescription")
    finally:
        inp.close()


def _layer_colors(baked: Path) -> np.ndarray:
    """(layers, 3) linear displayColor of each layer, read with Usd."""
    stage = Usd.Stage.Open(str(baked))
    ground = stage.GetPrimAtPath("/LayeredGround")
    layers = sorted((p for p in ground.GetChildren() if p.GetName().startswith("Layer_")),
                    key=lambda p: p.GetName())
    return np.array([np.asarray(UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(f"{p.GetPath()}/Tile_000_000"))
                                .FindPrimvarWithInheritance("displayColor").Get())[0] for p in layers])


def _runs(column: np.ndarray, background) -> list[tuple[int, int]]:
    """Half-open row ranges of a (height, 3) pixel column that are not background."""
    fg = np.any(np.abs(column - np.asarray(background)) > 0.02, axis=1)
    edges = np.flatnonzero(np.diff(np.r_[0, fg.astype(np.int8), 0]))
    return list(zip(edges[::2], edges[1::2]))


def _column(width: int, stage_coord: float, lo: float = -1.0, length: float = 2.0) -> int:
    """Pixel column of a coordinate along a slice of a ground spanning lo .. lo + length."""
    margin = max(pv.MIN_MARGIN_PX, round(pv.MARGIN_FRACTION * width))
    return margin + int((stage_coord - lo) / length * (width - 2 * margin))


# --- slices ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def drop_slice(drop, tmp_path_factory):
    """Slice x=0 through the resting ball, linear EXR, 400 px: pixels, layer rows."""
    out = tmp_path_factory.mktemp("slice") / "slice.exr"
    assert _run(drop, "--frame", SUNK, "--slice", "x=0", "-o", out, "--width", 400) == 0
    img = _read_slice(out)
    far = _runs(img[:, _column(400, -0.9)], pv.BACKGROUND)
    return img, far


def test_slice_width_and_one_line_per_layer(drop_slice):
    img, far = drop_slice
    assert img.shape[1] == 400
    assert len(far) == 6  # far from the ball every layer is there, top to bottom


def test_slice_far_column_shows_every_layer_colour(drop, drop_slice):
    img, far = drop_slice
    colors = _layer_colors(drop)
    col = img[:, _column(400, -0.9)]
    for k, (r0, r1) in enumerate(far):
        np.testing.assert_allclose(col[(r0 + r1) // 2], colors[k], atol=2e-3)
    # darker with depth
    assert np.all(np.diff(colors.sum(axis=1)) < 0)


def test_slice_centre_column_carved_above_whole_below(drop, drop_slice):
    img, far = drop_slice
    colors = _layer_colors(drop)
    col = img[:, _column(400, 0.0)]
    for k, (r0, r1) in enumerate(far):
        got = col[(r0 + r1) // 2]
        if k <= 2:  # layers the ball reaches: a hole shows the background
            np.testing.assert_allclose(got, pv.BACKGROUND, atol=2e-3)
        else:
            np.testing.assert_allclose(got, colors[k], atol=2e-3)


def test_slice_is_one_to_one(drop_slice):
    img, far = drop_slice
    centres = np.array([(a + b) / 2 for a, b in far])
    px_per_unit = (400 - 2 * max(pv.MIN_MARGIN_PX, round(pv.MARGIN_FRACTION * 400))) / 2.0
    np.testing.assert_allclose(np.diff(centres), SPACING * px_per_unit, atol=1.0)


def test_slice_hole_width_matches_the_sphere(drop_slice):
    """The top layer's gap spans the faces whose centres the resting ball covers."""
    img, far = drop_slice
    r0, r1 = far[0]
    row = img[(r0 + r1) // 2]
    is_bg = np.all(np.abs(row - np.asarray(pv.BACKGROUND)) < 0.02, axis=1)
    lo, hi = _column(400, -0.5), _column(400, 0.5)
    hole_px = int(is_bg[lo:hi].sum())
    # faces of column i = 20 (x centre 0.025) whose centres lie inside the ball at z = 0
    y = -1 + 0.05 * (np.arange(40) + 0.5)
    carved = int(np.sum(y ** 2 + 0.025 ** 2 + REST_Z ** 2 < R ** 2))
    px_per_face = 0.05 * (400 - 16) / 2.0
    assert abs(hole_px - carved * px_per_face) <= 2


def test_slice_png_is_srgb_encoded(drop, tmp_path):
    out = tmp_path / "slice.png"
    assert _run(drop, "--frame", SUNK, "--slice", "y=0", "-o", out) == 0
    img = _read_slice(out)
    assert img.shape[1] == 800
    far = _runs(img[:, _column(800, -0.9)], image.srgb_encode(pv.BACKGROUND))
    assert len(far) == 6
    r0, r1 = far[5]
    np.testing.assert_allclose(img[(r0 + r1) // 2, _column(800, -0.9)],
                               image.srgb_encode(_layer_colors(drop)[5]), atol=1.5 / 255)
    assert "slice y = 0" in _description(out)


def _displace(baked: Path, t: float, dz: float) -> None:
    """Raise the top layer's points where y > 0.5 by dz from frame t on (with a held key)."""
    stage = Usd.Stage.Open(str(baked))
    for prim in stage.GetPrimAtPath("/LayeredGround/Layer_000").GetChildren():
        attr = UsdGeom.Mesh(prim).GetPointsAttr()
        times = attr.GetTimeSamples()
        pts = np.array(attr.Get(times[0] if times else Usd.TimeCode.Default()), dtype=np.float32)
        up = pts.copy()
        y = pts[:, 1] + UsdGeom.Xformable(prim).GetLocalTransformation()[3][1]  # v4: tile-local points
        up[y > 0.5, 2] += dz
        attr.Set(Vt.Vec3fArray.FromNumpy(pts), t - 1)
        attr.Set(Vt.Vec3fArray.FromNumpy(up), t)
    stage.GetRootLayer().Save()


def test_slice_draws_the_top_layer_from_its_points(drop, tmp_path):
    """Displacement lands in the top layer's points; the slice follows them."""
    baked = tmp_path / "displaced.usdc"
    shutil.copy(drop, baked)
    (tmp_path / "ball_drop.usda").write_text((SAMPLES / "ball_drop.usda").read_text())
    _displace(baked, 30, 0.1)

    def top_row(frame: float) -> float:
        out = tmp_path / f"f{frame}.exr"
        assert _run(baked, "--frame", frame, "--slice", "x=0", "-o", out, "--width", 400) == 0
        img = _read_slice(out)
        near, far = _runs(img[:, _column(400, -0.9)], pv.BACKGROUND), \
            _runs(img[:, _column(400, 0.9)], pv.BACKGROUND)
        assert len(near) == len(far) == 6
        # the rest of the stack does not move
        assert [r[0] for r in near[1:]] == [r[0] for r in far[1:]]
        return (far[0][0] + far[0][1]) / 2 - (near[0][0] + near[0][1]) / 2

    px = 0.1 * (400 - 16) / 2.0
    assert abs(top_row(29)) <= 0.5  # held key: still at rest
    assert abs(top_row(30) + px) <= 1.0  # raised: fewer rows from the top
    assert abs(top_row(29.5) + px / 2) <= 1.0  # linear between samples, as Usd interpolates


def test_values_match_usd_between_sparse_samples(drop, tmp_path):
    baked = tmp_path / "displaced.usdc"
    shutil.copy(drop, baked)
    (tmp_path / "ball_drop.usda").write_text((SAMPLES / "ball_drop.usda").read_text())
    _displace(baked, 25, 0.05)
    bake = open_bake(str(baked))
    stage = Usd.Stage.Open(str(baked))
    tile = "/LayeredGround/Layer_001/Tile_001_001"
    for name in ("primvars:displayOpacity", "holeIndices", "points"):
        for path in (f"{tile}.{name}", f"/LayeredGround/Layer_000/Tile_002_001.{name}"):
            attr = stage.GetAttributeAtPath(path)
            for t in (1, 5, 16.5, 17, 17.25, 18, 24.5, 25, 30, 36):
                want = np.asarray(attr.Get(Usd.TimeCode(t)), dtype=np.float64)
                k, r, c = (int(x) for x in re.findall(r"_(\d{3})", path))
                got = np.asarray(bake.tile_value(k, r, c, name, t), dtype=np.float64)
                np.testing.assert_allclose(got, want, atol=1e-6, err_msg=f"{path} at {t}")


# --- top view ----------------------------------------------------------------------------
def test_top_view_marks_the_hole(drop, tmp_path):
    out = tmp_path / "top.png"
    assert _run(drop, "--frame", SUNK, "--top", "-o", out, "--width", 300) == 0
    full = _read(out)
    assert full.shape == (300 + image.CAPTION_PX, 300, 3)  # a square ground stays square, a caption below
    img = full[:300]
    np.testing.assert_allclose(full[-1, -1], image.srgb_encode(pv.BACKGROUND), atol=1.5 / 255)
    hole = image.srgb_encode(pv.HOLE_COLOR)
    np.testing.assert_allclose(img[150, 150], hole, atol=1.5 / 255)
    for corner in (img[0, 0], img[0, -1], img[-1, 0], img[-1, -1]):
        assert np.abs(corner - hole).max() > 0.2
        np.testing.assert_allclose(corner, pv.GREY_FLAT, atol=1.5 / 255)  # flat: mid-grey


def test_top_view_before_contact_has_no_hole(drop, tmp_path):
    out = tmp_path / "top1.png"
    assert _run(drop, "--frame", 1, "--top", "-o", out, "--width", 64) == 0
    np.testing.assert_allclose(_read(out), pv.GREY_FLAT, atol=1.5 / 255)


def test_top_view_tints_faces_carved_only_below(tmp_path):
    """ball_surface: the ball rising from below has carved lower layers, not the top."""
    shutil.copy(SAMPLES / "ball_surface.usda", tmp_path / "ball_surface.usda")
    baked = _bake(tmp_path / "ball_surface.usda", tmp_path / "surface.usdc")
    out = tmp_path / "top.png"
    assert _run(baked, "--frame", 20, "--top", "-o", out, "--width", 100) == 0
    img = _read(out)
    centre, corner = img[50, 50], img[0, 0]
    assert centre[2] > centre[0] + 0.2  # blue tint
    np.testing.assert_allclose(corner, pv.GREY_FLAT, atol=1.5 / 255)
    assert np.abs(centre - image.srgb_encode(pv.HOLE_COLOR)).max() > 0.2


# --- Y-up: ground (x, y, h) = stage (X, -Z, Y) ---------------------------------------------
@pytest.fixture(scope="module")
def yup(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("yup")
    st = authoring.new_stage(str(d / "yup.usda"), up="Y", start=1, end=4)
    authoring.add_ground(st, "/World/Ground", size=(2.0, 1.0))
    # ground (0.3, 0.2): stage X = 0.3, Z = -0.2; the centre comes to rest at the surface
    authoring.add_sphere(st, "/World/Ball", R, [(t, (0.3, 0.2, 0.3 - 0.1 * t)) for t in range(1, 5)])
    st.Save()
    return _bake(d / "yup.usda", d / "yup.usdc")


def test_yup_slice_along_z(yup, tmp_path):
    for z, holed in ((-0.2, True), (0.2, False)):
        out = tmp_path / f"z{z}.exr"
        assert _run(yup, "--frame", 4, "--slice", f"z={z}", "-o", out, "--width", 400) == 0
        img = _read_slice(out)
        col = img[:, _column(400, 0.3)]
        runs = _runs(img[:, _column(400, -0.9)], pv.BACKGROUND)
        assert len(runs) == 6
        r0, r1 = runs[0]
        is_bg = np.allclose(col[(r0 + r1) // 2], pv.BACKGROUND, atol=2e-3)
        assert is_bg == holed, f"z={z}"


def test_yup_slice_along_x_runs_along_stage_z(yup, tmp_path):
    out = tmp_path / "x.exr"
    assert _run(yup, "--frame", 4, "--slice", "x=0.3", "-o", out, "--width", 400) == 0
    img = _read_slice(out)
    r0, r1 = _runs(img[:, 10], pv.BACKGROUND)[0]
    row = img[(r0 + r1) // 2]
    is_bg = np.all(np.abs(row - np.asarray(pv.BACKGROUND)) < 0.02, axis=1)
    margin = max(pv.MIN_MARGIN_PX, round(pv.MARGIN_FRACTION * 400))
    hole = np.flatnonzero(is_bg[margin:400 - margin]) + margin
    # stage z runs left to right over -0.5 .. 0.5; the hole is centred at z = -0.2
    centre_z = -0.5 + (hole.mean() - margin) / (400 - 2 * margin)
    assert abs(centre_z - (-0.2)) < 0.03


def test_yup_top_view_orientation(yup, tmp_path):
    out = tmp_path / "top.png"
    assert _run(yup, "--frame", 4, "--top", "-o", out, "--width", 200) == 0
    img = _read(out)
    assert img.shape[:2] == (100, 200)
    hole = image.srgb_encode(pv.HOLE_COLOR)
    # ground (0.3, 0.2) -> column (0.3 + 1) / 2 * 200, row (0.5 - 0.2) * 100: up is -Z
    np.testing.assert_allclose(img[30, 130], hole, atol=1.5 / 255)
    assert np.abs(img[70, 130] - hole).max() > 0.2


# --- scale choices ---------------------------------------------------------------------------
def test_thin_layers_are_stretched_and_say_so(tmp_path):
    shutil.copy(SAMPLES / "ball_drop.usda", tmp_path / "ball_drop.usda")
    baked = _bake(tmp_path / "ball_drop.usda", tmp_path / "thin.usdc", "--layer-spacing", "0.002")
    out = tmp_path / "thin.exr"
    assert _run(baked, "--frame", SUNK, "--slice", "x=0", "-o", out, "--width", 400) == 0
    desc = _description(out)
    assert "vertical x" in desc and "squashed" not in desc
    runs = _runs(_read_slice(out)[:, _column(400, -0.9)], pv.BACKGROUND)
    # 6 layers at MIN_LAYER_PITCH_PX apart, lines LINE_FRACTION of that thick
    assert len(runs) == 6
    np.testing.assert_allclose(np.diff([a for a, _ in runs]), pv.MIN_LAYER_PITCH_PX, atol=1)


def test_deep_stacks_are_squashed_to_fit(tmp_path):
    shutil.copy(SAMPLES / "ball_drop.usda", tmp_path / "ball_drop.usda")
    baked = tmp_path / "deep.usdc"
    assert cli.main(["bake", str(tmp_path / "ball_drop.usda"), str(baked), "--cell-size", "0.1",
                     "--layer-count", "80", "-q"]) == 0
    out = tmp_path / "deep.png"
    assert _run(baked, "--frame", SUNK, "--slice", "x=0", "-o", out, "--width", 200) == 0
    img = _read(out)
    assert img.shape[1] == 200
    assert img.shape[0] <= pv.MAX_HEIGHT_RATIO * 200 + pv.TOP_MARGIN_PX + image.CAPTION_PX + 2
    assert "squashed" in _description(out)


@pytest.mark.parametrize("width", [16, 123, 1000])
def test_requested_width(drop, tmp_path, width):
    for mode in (["--slice", "y=0.25"], ["--top"]):
        out = tmp_path / f"w{width}.jpg"
        assert _run(drop, "--frame", 20, *mode, "-o", out, "--width", width) == 0
        assert _read(out).shape[1] == width


def test_output_is_replaced_and_no_temp_left(drop, tmp_path):
    out = tmp_path / "img.png"
    out.write_bytes(b"old")
    assert _run(drop, "--frame", 10, "--top", "-o", out, "--width", 32) == 0
    assert _read(out).shape == (32, 32, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["img.png"]


# --- errors ----------------------------------------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (["--slice", "z=0"], "up axis"),
    (["--slice", "x0.1"], "expected AXIS=VALUE"),
    (["--slice", "x=abc"], "expected AXIS=VALUE"),
    (["--slice", "w=0.1"], "unknown axis"),
    (["--slice", "x=1.5"], "off the ground"),
    (["--frame", "0", "--top"], "1:36"),
    (["--frame", "37", "--slice", "x=0"], "1:36"),
    (["--top", "--width", "4"], "--width"),
    (["--top", "-o", "{tmp}/img.nope"], "cannot write"),
    (["--top", "-o", "{tmp}/no/such/dir/img.png"], "does not exist"),
])
def test_usage_errors_exit_2_with_one_line(drop, tmp_path, capsys, args, words):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    if "--frame" not in args:
        args += ["--frame", "20"]
    if "-o" not in args:
        args += ["-o", str(tmp_path / "img.png")]
    assert _run(drop, *args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("usdlayer: error: ") and words in err, err
    assert list(tmp_path.iterdir()) == []  # nothing written, not even a temp file


@pytest.mark.parametrize("make", ["input", "missing", "garbage"])
def test_not_a_bake_exits_1_with_one_line(tmp_path, capsys, make):
    src = {"input": SAMPLES / "ball_drop.usda", "missing": tmp_path / "nope.usdc",
           "garbage": tmp_path / "garbage.usda"}[make]
    if make == "garbage":
        src.write_text("#usda 1.0\nthis is not usd\n")
    out = tmp_path / "img.png"
    assert _run(src, "--frame", 1, "--top", "-o", out) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("usdlayer: error: ") and f"@{src}@" in err, err
    assert not out.exists()


def test_tile_without_points_exits_1(drop, tmp_path, capsys):
    baked = tmp_path / "broken.usda"
    layer = Sdf.Layer.FindOrOpen(str(drop))
    layer.Export(str(baked))
    (tmp_path / "ball_drop.usda").write_text((SAMPLES / "ball_drop.usda").read_text())
    broken = Sdf.Layer.FindOrOpen(str(baked))
    broken.GetAttributeAtPath("/LayeredGround/Rest/Tile_001_001.points").ClearDefaultValue()
    broken.Save()
    assert _run(baked, "--frame", 20, "--slice", "x=0", "-o", tmp_path / "a.png") == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "</LayeredGround/Rest/Tile_001_001.points>" in err, err
    assert not (tmp_path / "a.png").exists()


def test_preview_requires_one_mode(drop, tmp_path):
    from usd_layered_ground.errors import UsageError

    with pytest.raises(UsageError):
        pv.preview(str(drop), frame=1, slice_spec=None, top=False, output=str(tmp_path / "a.png"),
                   width=100)
    assert math.isclose(pv.parse_slice(" X = -0.25 ", "Z")[1], -0.25)


def test_top_view_caption_states_orientation_and_scale(drop, yup):
    """Z up: image up is +y; Y up: image up is -z; the caption says so, with the size and heights."""
    z = pv.top_caption(pv.open_bake(str(drop)), SUNK)
    assert z.startswith(f"from above at frame {SUNK:g}: x right, y up; 2 x 2 m; height ") and "red holes" in z
    y = pv.top_caption(pv.open_bake(str(yup)), 4)
    assert "x right, -z up;" in y


# --- outline 'contour' (contract v9) ---------------------------------------------------------
def _world_layer(stage: Usd.Stage, k: int, t: float, nv: int, nu: int, tile: int):
    """(nv + 1, nu + 1, 3) world points and (nv, nu) displayOpacity of layer k at t, composed by Usd."""
    pts, op = np.empty((nv + 1, nu + 1, 3)), np.empty((nv, nu))
    for prim in stage.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}").GetChildren():
        r, c = map(int, prim.GetName().split("_")[1:])
        mesh = UsdGeom.Mesh(prim)
        m = mesh.ComputeLocalToWorldTransform(t)
        p = np.array([m.Transform(v) for v in mesh.GetPointsAttr().Get(t)])
        o = np.asarray(UsdGeom.PrimvarsAPI(prim).FindPrimvarWithInheritance("displayOpacity").Get(t))
        j0, i0 = r * tile, c * tile
        fh, fw = min(tile, nv - j0), min(tile, nu - i0)
        pts[j0:j0 + fh + 1, i0:i0 + fw + 1] = p.reshape(fh + 1, fw + 1, 3)
        op[j0:j0 + fh, i0:i0 + fw] = o.reshape(fh, fw)
    return pts, op


def test_slice_draws_contour_hole_edges_where_they_moved(tmp_path):
    """A contour bake (v9) moves hole edges within each layer: a slice draws each layer's gap
    from where its edges cross the slice (read here with Usd), not from the grid lines."""
    shutil.copy(SAMPLES / "ball_tunnel.usda", tmp_path / "ball_tunnel.usda")
    baked = _bake(tmp_path / "ball_tunnel.usda", tmp_path / "contour.usdc", "--outline", "contour")
    t, x, width = 72.0, 0.02, 1200
    out = tmp_path / "slice.exr"
    assert _run(baked, "--frame", t, "--slice", f"x={x}", "-o", out, "--width", width) == 0
    img = _read_slice(out)
    bands = _runs(img[:, _column(width, -0.9)], pv.BACKGROUND)
    assert len(bands) == 6
    stage = Usd.Stage.Open(str(baked))
    off_grid = 0
    margin = max(pv.MIN_MARGIN_PX, round(pv.MARGIN_FRACTION * width))
    px = 2.0 / (width - 2 * margin)  # stage units per pixel
    for k in range(1, 4):  # the tunnel's layers
        pts, op = _world_layer(stage, k, t, 40, 40, 16)
        i = int((x + 1) // 0.05)
        a, b = pts[:, i], pts[:, i + 1]  # the edges across the strip of faces the slice crosses
        s = (x - a[:, 0]) / (b[:, 0] - a[:, 0])
        y = a[:, 1] + s * (b[:, 1] - a[:, 1])  # (nv + 1,) where each edge crosses the slice
        carved = np.flatnonzero(op[:, i] == 0)
        assert carved.size and np.all(np.diff(carved) == 1)
        lo, hi = y[carved[0]], y[carved[-1] + 1]
        grid_lo, grid_hi = -1 + 0.05 * carved[0], -1 + 0.05 * (carved[-1] + 1)
        off_grid += max(abs(lo - grid_lo), abs(hi - grid_hi)) > 3 * px
        r0, r1 = bands[k]
        row = img[(r0 + r1) // 2]
        empty = np.flatnonzero(np.all(np.abs(row - np.asarray(pv.BACKGROUND)) < 0.02, axis=1)[margin:width - margin])
        centres = -1 + (empty + 0.5) * px
        assert abs(centres.min() - lo) <= 1.5 * px and abs(centres.max() - hi) <= 1.5 * px, (k, centres.min(), lo,
                                                                                            centres.max(), hi)
    assert off_grid, "no layer's hole edge moved off the grid at the slice: nothing tested"
