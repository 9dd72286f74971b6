"""``usdlayer maps``: the EXRs read back with OpenImageIO, against the bake read with Usd.

The oracle reads the composed tile meshes of the bake through ``pxr.Usd``
(points, normals and displayOpacity of ``/LayeredGround/Layer_NNN/Tile_RRR_CCC``,
rest points of the ``/LayeredGround/Rest`` class), not through the contract
readers the command uses. Values compare exactly: the bake stores float32 and
the maps are float32.

The tunnel bake is ball_tunnel at 5 cm cells, 8 layers 5 cm apart, 16-face
tiles (40 x 40 faces, 3 x 3 tiles): the ball enters near x = -0.6, runs under
the surface and comes out near x = 0.6, so in between the top layer is whole
over carved layers.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Sdf, Usd, UsdGeom

from usd_layered_ground import cli
from usd_layered_ground.tools import maps as maps_module
from samples import authoring
from tests.conftest import ROOT
from tests.helpers import as_v1_layout

SAMPLES = ROOT / "samples"
SMALL = ["--cell-size", "0.05", "--layer-count", "8", "--tile-size", "16", "-q"]
MAPS = ("height", "normal", "mask", "depth_open", "depth_carved")
TUNNEL = 50  # a frame with the ball under an intact top


def _bake(src: Path, out: Path) -> Path:
    assert cli.main(["bake", str(src), str(out), *SMALL]) == 0
    return out


@pytest.fixture(scope="module")
def tunnel(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("tunnel")
    shutil.copy(SAMPLES / "ball_tunnel.usda", d / "ball_tunnel.usda")
    return _bake(d / "ball_tunnel.usda", d / "tunnel.usdc")


@pytest.fixture(scope="module")
def tunnel_maps(tunnel, tmp_path_factory) -> Path:
    """Every baked frame's maps (no --frames)."""
    out = tmp_path_factory.mktemp("maps") / "maps"
    assert cli.main(["maps", str(tunnel), "-o", str(out), "-q"]) == 0
    return out


@pytest.fixture(scope="module")
def yup(tmp_path_factory) -> Path:
    """A Y-up, centimetre stage, 2 x 1 (40 x 20 faces): a ball sinks in, raising a rim."""
    d = tmp_path_factory.mktemp("yup")
    st = authoring.new_stage(str(d / "yup.usda"), up="Y", meters_per_unit=0.01, start=1, end=5)
    authoring.add_ground(st, "/World/Ground", size=(2.0, 1.0))
    authoring.add_sphere(st, "/World/Ball", 0.25, [(t, (0.3, 0.2, 0.35 - 0.1 * t)) for t in range(1, 6)])
    st.Save()
    return _bake(d / "yup.usda", d / "yup.usdc")


def _run(*args) -> int:
    try:
        return cli.main(["maps", *map(str, args)])
    except SystemExit as exc:  # argparse's own errors
        return exc.code


def _read(path: Path) -> tuple[np.ndarray, oiio.ImageSpec]:
    """(rows, cols, channels) float32 pixels as stored, and the header."""
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        return inp.read_image(oiio.FLOAT), inp.spec()
    finally:
        inp.close()


# --- the oracle: the bake through Usd --------------------------------------------------------
class UsdGround:
    """The composed tiles of a bake, assembled into grid arrays (row j = v, column i = u)."""

    def __init__(self, baked: Path):
        self.stage = Usd.Stage.Open(str(baked))
        ground = self.stage.GetPrimAtPath("/LayeredGround")
        g = ground.GetCustomDataByKey("layeredGround:grid")
        self.nu, self.nv, self.tile = int(g["nu"]), int(g["nv"]), int(g["tile"])
        self.x0, self.y0, self.du, self.dv = (float(g[k]) for k in ("x0", "y0", "du", "dv"))
        self.spacing = float(ground.GetAttribute("layeredGround:layerSpacing").Get())
        self.layers = len([c for c in ground.GetChildren() if c.GetName().startswith("Layer_")])
        self.up = UsdGeom.GetStageUpAxis(self.stage)
        self.mpu = UsdGeom.GetStageMetersPerUnit(self.stage)

    def _tiles(self):
        for r in range(-(-self.nv // self.tile)):
            for c in range(-(-self.nu // self.tile)):
                j0, i0 = r * self.tile, c * self.tile
                yield r, c, j0, min(self.nv, j0 + self.tile), i0, min(self.nu, i0 + self.tile)

    def _vertex(self, prim: str, get) -> np.ndarray:
        """(nv + 1, nu + 1, 3) float32 of a vertex array of every tile under ``prim``."""
        out = np.full((self.nv + 1, self.nu + 1, 3), np.nan, dtype=np.float32)
        for r, c, j0, j1, i0, i1 in self._tiles():
            mesh = UsdGeom.Mesh(self.stage.GetPrimAtPath(f"{prim}/Tile_{r:03d}_{c:03d}"))
            out[j0:j1 + 1, i0:i1 + 1] = np.asarray(get(mesh), dtype=np.float32).reshape(
                j1 - j0 + 1, i1 - i0 + 1, 3)
        return out

    def to_ground(self, v: np.ndarray) -> np.ndarray:
        """Stage axes -> ground (x, y, up): Y up is (X, -Z, Y)."""
        return v if self.up == "Z" else np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)

    @staticmethod
    def _placed(mesh, t) -> np.ndarray:
        """A tile's points in its layer's frame: its own translate applied (v4 tile frames)."""
        return np.asarray(mesh.GetPointsAttr().Get(t), np.float64) + np.asarray(mesh.GetLocalTransformation(t))[3, :3]

    def points(self, t: float) -> np.ndarray:
        return self.to_ground(self._vertex("/LayeredGround/Layer_000", lambda m: self._placed(m, t)))

    def rest_points(self) -> np.ndarray:
        return self.to_ground(self._vertex("/LayeredGround/Rest", lambda m: self._placed(m, Usd.TimeCode.Default())))

    def normals(self, t: float) -> np.ndarray:
        return self.to_ground(self._vertex(
            "/LayeredGround/Layer_000", lambda m: UsdGeom.PrimvarsAPI(m).GetPrimvar("normals").Get(t)))

    def opacity(self, k: int, t: float) -> np.ndarray:
        """(nv, nu) float32 displayOpacity of layer k's faces."""
        out = np.full((self.nv, self.nu), np.nan, dtype=np.float32)
        for r, c, j0, j1, i0, i1 in self._tiles():
            mesh = UsdGeom.Mesh(self.stage.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}/Tile_{r:03d}_{c:03d}"))
            v = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("displayOpacity").Get(t)
            out[j0:j1, i0:i1] = np.asarray(v, dtype=np.float32).reshape(j1 - j0, i1 - i0)
        return out


@pytest.fixture(scope="module")
def oracle(tunnel) -> UsdGround:
    return UsdGround(tunnel)


def _img(a: np.ndarray) -> np.ndarray:
    """Grid order (row 0 = v 0) -> image order (row 0 = the last grid row: ground +y up)."""
    return a[::-1]


# --- pixels ----------------------------------------------------------------------------------
def test_every_baked_frame_gets_five_maps(tunnel_maps):
    names = sorted(p.name for p in tunnel_maps.iterdir())
    assert names == sorted(f"{m}.{f:04d}.exr" for m in MAPS for f in range(1, 73))


def test_vertex_maps_have_a_pixel_per_vertex_and_face_maps_one_per_face(tunnel_maps, oracle):
    for name, shape in [("height", (41, 41, 1)), ("normal", (41, 41, 3)), ("mask", (40, 40, 1)),
                        ("depth_open", (40, 40, 1)), ("depth_carved", (40, 40, 1))]:
        px, spec = _read(tunnel_maps / f"{name}.{TUNNEL:04d}.exr")
        assert px.shape == shape and px.dtype == np.float32, name
        assert spec.format == oiio.FLOAT
        assert tuple(spec.channelnames) == (("R", "G", "B") if name == "normal" else ("Y",))
    assert (oracle.nv + 1, oracle.nu + 1) == (41, 41)


def _equal(got: np.ndarray, want: np.ndarray, frame: int) -> None:
    # the contract's reader interpolates as Usd does, so the maps are exact at every frame
    np.testing.assert_array_equal(got, want, err_msg=f"frame {frame}")


@pytest.mark.parametrize("frame", [1, 12, 20, TUNNEL, 72])
def test_height_is_the_top_points_above_the_rest_points(tunnel_maps, oracle, frame):
    px, _ = _read(tunnel_maps / f"height.{frame:04d}.exr")
    top = oracle.points(frame)[..., 2].astype(np.float64)
    rest = oracle.rest_points()[..., 2].astype(np.float64)
    _equal(px[..., 0], _img((top - rest).astype(np.float32)), frame)
    if frame >= 20:
        assert px.max() > 0.01  # the rim is there: the comparison is not of zeros


@pytest.mark.parametrize("frame", [1, 12, TUNNEL])
def test_normal_map_is_the_baked_normals_in_the_ground_frame(tunnel_maps, oracle, frame):
    px, _ = _read(tunnel_maps / f"normal.{frame:04d}.exr")
    _equal(px, _img(oracle.normals(frame)), frame)
    np.testing.assert_allclose(np.linalg.norm(px, axis=-1), 1.0, atol=1e-6)
    if frame == TUNNEL:
        assert px[..., 2].min() < 0.99  # tilted by the rims somewhere


@pytest.mark.parametrize("frame", [1, 12, 20, TUNNEL, 72])
def test_mask_is_the_top_layer_opacity(tunnel_maps, oracle, frame):
    px, _ = _read(tunnel_maps / f"mask.{frame:04d}.exr")
    np.testing.assert_array_equal(px[..., 0], _img(oracle.opacity(0, frame)))
    assert (px == 0).any() == (frame > 1)


@pytest.mark.parametrize("frame", [TUNNEL, 72])
def test_depths_follow_the_layer_stack_and_differ_exactly_under_tunnels(tunnel_maps, oracle, frame):
    op = np.stack([oracle.opacity(k, frame) for k in range(oracle.layers)])  # (layers, nv, nu)
    carved = op < 0.5
    s, n = oracle.spacing, oracle.layers
    want_open = np.full(carved.shape[1:], n * s)
    want_carved = np.zeros(carved.shape[1:])
    for j in range(carved.shape[1]):
        for i in range(carved.shape[2]):
            ks = np.flatnonzero(~carved[:, j, i])
            if len(ks):
                want_open[j, i] = ks[0] * s
            kc = np.flatnonzero(carved[:, j, i])
            if len(kc):
                want_carved[j, i] = (kc[-1] + 1) * s
    d_open = _read(tunnel_maps / f"depth_open.{frame:04d}.exr")[0][..., 0]
    d_carved = _read(tunnel_maps / f"depth_carved.{frame:04d}.exr")[0][..., 0]
    np.testing.assert_array_equal(d_open, _img(want_open.astype(np.float32)))
    np.testing.assert_array_equal(d_carved, _img(want_carved.astype(np.float32)))
    # A tunnel: some carved layer below an opaque one. Exactly there the maps differ.
    below = np.zeros(carved.shape[1:], dtype=bool)
    for k in range(n - 1):
        below |= ~carved[k] & carved[k + 1:].any(axis=0)
    np.testing.assert_array_equal(d_open != d_carved, _img(below))
    under_top = below & ~carved[0]
    assert under_top.sum() >= 10, "ball_tunnel runs under an intact top layer"
    assert (d_open[_img(under_top)] == 0).all()  # seen from above: the intact top
    assert (d_open[_img(carved[0])] > 0).all()  # seen through a hole: a lower layer


def test_pixel_positions_from_the_metadata_are_the_vertices(tunnel_maps, oracle):
    """The registration a height-field rest surface reads back: pixel (row, col) of a vertex
    map is vertex (i = col, j = rows - 1 - row) at (x0 + i du, y0 + j dv); the rest plus the
    height is the top layer."""
    px, spec = _read(tunnel_maps / f"height.{TUNNEL:04d}.exr")
    x0, y0, w, h = spec.getattribute("usdlayer:groundRect")
    rows, cols = px.shape[:2]
    assert spec.get_string_attribute("usdlayer:registration") == "vertex"
    assert spec.get_string_attribute("usdlayer:rowOrder") == "yUp"
    xs = x0 + w * np.arange(cols) / (cols - 1)
    ys = y0 + h * (rows - 1 - np.arange(rows)) / (rows - 1)
    pts = oracle.points(TUNNEL)[::-1]  # image order
    np.testing.assert_allclose(pts[..., 0], np.broadcast_to(xs[None, :], pts.shape[:2]), atol=1e-6)
    np.testing.assert_allclose(pts[..., 1], np.broadcast_to(ys[:, None], pts.shape[:2]), atol=1e-6)
    np.testing.assert_allclose(oracle.rest_points()[::-1][..., 2] + px[..., 0], pts[..., 2], atol=1e-7)
    # A face map's pixel centres are the face centres of the same rectangle.
    _, fspec = _read(tunnel_maps / f"mask.{TUNNEL:04d}.exr")
    assert fspec.get_string_attribute("usdlayer:registration") == "face"
    assert fspec.getattribute("usdlayer:groundRect") == (x0, y0, w, h)


def test_metadata_names_the_rectangle_unit_frame_and_layers(tunnel_maps):
    for name in MAPS:
        _, spec = _read(tunnel_maps / f"{name}.{TUNNEL:04d}.exr")
        get = spec.getattribute
        assert spec.get_string_attribute("usdlayer:map") == name
        assert spec.get_string_attribute("usdlayer:registration") == (
            "vertex" if name in ("height", "normal") else "face")
        assert get("usdlayer:groundRect") == (-1.0, -1.0, 2.0, 2.0)
        assert get("usdlayer:faces") == (40, 40)
        assert np.allclose(get("usdlayer:cellSize"), (0.05, 0.05))
        assert get("usdlayer:metersPerUnit") == 1.0
        assert spec.get_string_attribute("usdlayer:unit") == "m"
        assert spec.get_string_attribute("usdlayer:upAxis") == "Z"
        assert get("usdlayer:frame") == float(TUNNEL)
        assert np.isclose(get("usdlayer:layerSpacing"), 0.05) and get("usdlayer:layerCount") == 8
        assert spec.get_string_attribute("usdlayer:rowOrder") == "yUp"
        assert spec.get_string_attribute("usdlayer:bake") == "tunnel.usdc"
        # data, not colour: OpenImageIO reads the "Raw" it was given as "data"
        assert spec.get_string_attribute("oiio:ColorSpace") in ("Raw", "data")


def test_yup_centimetre_stage(yup, tmp_path):
    """Y up: ground (x, y, up) = stage (X, -Z, Y); heights are stage Y; the unit is cm."""
    out = tmp_path / "m"
    assert _run(yup, "-o", out, "--frames", "5:5", "-q") == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{m}.0005.exr" for m in MAPS)
    o = UsdGround(yup)
    assert (o.nu, o.nv, o.up) == (40, 20, "Y")
    height, spec = _read(out / "height.0005.exr")
    assert height.shape == (21, 41, 1)
    top, rest = o.points(5.0)[..., 2].astype(np.float64), o.rest_points()[..., 2].astype(np.float64)
    np.testing.assert_array_equal(height[..., 0], _img((top - rest).astype(np.float32)))
    assert height.max() > 0
    normal, _ = _read(out / "normal.0005.exr")
    np.testing.assert_array_equal(normal, _img(o.normals(5.0)))
    assert normal[..., 2].min() > 0  # up is the third channel
    assert np.isclose(spec.getattribute("usdlayer:metersPerUnit"), 0.01)
    assert spec.get_string_attribute("usdlayer:unit") == "cm"
    assert spec.get_string_attribute("usdlayer:upAxis") == "Y"
    assert "-stage Z" in spec.get_string_attribute("usdlayer:groundFrame")
    mask, _ = _read(out / "mask.0005.exr")
    np.testing.assert_array_equal(mask[..., 0], _img(o.opacity(0, 5.0)))
    # the hole under the ball (ground x 0.3, y 0.2): row from the top = nv - 1 - j
    j, i = int((0.2 - o.y0) / o.dv), int((0.3 - o.x0) / o.du)
    assert mask[o.nv - 1 - j, i, 0] == 0


def test_a_contract_v1_layout_gives_the_same_maps(tunnel, tunnel_maps, tmp_path):
    """v1 held every tile in every layer, with no rest class; the rest is layer 1's points."""
    layer = Sdf.Layer.OpenAsAnonymous(str(tunnel))
    as_v1_layout(layer, 8)
    shutil.copy(SAMPLES / "ball_tunnel.usda", tmp_path / "ball_tunnel.usda")
    v1 = tmp_path / "v1.usdc"
    layer.Export(str(v1))
    out = tmp_path / "m"
    assert _run(v1, "--frames", f"{TUNNEL}:{TUNNEL}", "-o", out, "-q") == 0
    for name in MAPS:
        got, want = (_read(d / f"{name}.{TUNNEL:04d}.exr")[0] for d in (out, tunnel_maps))
        np.testing.assert_array_equal(got, want, err_msg=name)


# --- frames, progress, overwriting -------------------------------------------------------------
def test_frames_subset_writes_only_those_and_reports_progress(tunnel, tmp_path):
    out = tmp_path / "sub"
    res = subprocess.run([sys.executable, "-m", "usd_layered_ground", "maps", str(tunnel), "--frames",
                          "10:12", "-o", str(out)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{m}.{f:04d}.exr" for m in MAPS for f in (10, 11, 12))
    lines = res.stderr.splitlines()
    assert all(line.startswith("usdlayer: ") for line in lines) and "\r" not in res.stderr
    assert lines[-2].startswith("usdlayer: progress: frame 3/3 (100%)")
    assert lines[-1] == f"usdlayer: wrote 15 maps (3 frames) in @{out}@"
    assert _read(out / "height.0011.exr")[1].getattribute("usdlayer:frame") == 11.0


def test_existing_files_are_refused_unless_overwrite(tunnel, tmp_path, capsys):
    out = tmp_path / "m"
    assert _run(tunnel, "--frames", "3:4", "-o", out, "-q") == 0
    capsys.readouterr()
    (out / "mask.0004.exr").write_bytes(b"old")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert _run(tunnel, "--frames", "4:5", "-o", out, "-q") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists" in err and "--overwrite" in err, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing touched, nothing added
    assert _run(tunnel, "--frames", "4:5", "-o", out, "-q", "--overwrite") == 0
    assert _read(out / "mask.0004.exr")[0].shape == (40, 40, 1)
    assert len(list(out.iterdir())) == 15


# --- bad input ------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (["--frames", "0:5"], "outside the baked range 1:72"),
    (["--frames", "70:73"], "outside the baked range 1:72"),
    (["--frames", "1.5:3"], "whole frames"),
    (["--frames", "5:3"], "after the last"),
    (["--frames", "abc"], "expected A:B"),
    (["-o", "{tmp}/no/such/dir"], "does not exist"),
    (["-o", "{tmp}/afile"], "is not a folder"),
    (["-o", "{tmp}/afile/sub"], "does not exist"),
])
def test_usage_errors_exit_2_with_one_line_and_write_nothing(tunnel, tmp_path, capsys, args, words):
    (tmp_path / "afile").write_text("x")
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    if "-o" not in args:
        args += ["-o", str(tmp_path / "m")]
    assert _run(tunnel, *args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("usdlayer: error: ") and words in err, err
    assert [p.name for p in tmp_path.iterdir()] == ["afile"]  # no folder, no file, no temp


@pytest.mark.skipif(sys.platform == "win32" or __import__("os").geteuid() == 0,
                    reason="root writes into read-only folders")
def test_unwritable_folder_exits_2(tunnel, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert _run(tunnel, "-o", ro, "--frames", "1:1") == 2
        assert "not writable" in capsys.readouterr().err
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


@pytest.mark.parametrize("make", ["input", "missing", "garbage"])
def test_not_a_bake_exits_1_with_one_line(tmp_path, capsys, make):
    src = {"input": SAMPLES / "ball_tunnel.usda", "missing": tmp_path / "nope.usdc",
           "garbage": tmp_path / "garbage.usda"}[make]
    if make == "garbage":
        src.write_text("#usda 1.0\nthis is not usd\n")
    out = tmp_path / "m"
    assert _run(src, "-o", out) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("usdlayer: error: ") and f"@{src}@" in err, err
    assert not out.exists()


def test_not_a_bake_from_the_shell_has_no_traceback(tmp_path):
    out = tmp_path / "m"
    res = subprocess.run([sys.executable, "-m", "usd_layered_ground", "maps", str(SAMPLES / "ball_tunnel.usda"),
                          "-o", str(out)], capture_output=True, text=True)
    assert res.returncode == 1 and res.stdout == ""
    assert res.stderr.count("\n") == 1 and "is not a usdlayer bake" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr and not out.exists()


def test_a_frame_that_cannot_be_read_keeps_the_earlier_frames_whole(tunnel, tmp_path, capsys):
    """A top tile whose points at frame 12 are cut short: frames 10 and 11 are written
    complete, nothing of 12 or after, and no temporary file stays."""
    broken = tmp_path / "broken.usda"
    Sdf.Layer.FindOrOpen(str(tunnel)).Export(str(broken))
    shutil.copy(SAMPLES / "ball_tunnel.usda", tmp_path / "ball_tunnel.usda")  # its sublayer
    layer = Sdf.Layer.FindOrOpen(str(broken))
    path = next(p for p in (f"/LayeredGround/Layer_000/Tile_{r:03d}_{c:03d}.points"
                            for r in range(3) for c in range(3))
                if layer.GetAttributeAtPath(p) is not None and 12.0 in layer.ListTimeSamplesForPath(p))
    layer.SetTimeSample(path, 12.0, layer.QueryTimeSample(path, 12.0)[:5])
    layer.Save()
    out = tmp_path / "m"
    assert _run(broken, "--frames", "10:14", "-o", out, "-q") == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"<{path}>" in err and "frame 12" in err, err
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{m}.{f:04d}.exr" for m in MAPS for f in (10, 11))
    assert _read(out / "depth_carved.0011.exr")[0].shape == (40, 40, 1)


def test_a_failed_write_leaves_no_partial_file(tunnel, tmp_path, capsys, monkeypatch):
    """The seventh file fails as it is moved into place: six complete files stay, no temporary."""
    real, calls = os.replace, []

    def replace(tmp, path):  # the atomic writer's rename (usd_layered_ground.files)
        calls.append(path)
        if len(calls) == 7:
            raise OSError(28, "No space left on device", str(path))
        real(tmp, path)

    monkeypatch.setattr(os, "replace", replace)
    out = tmp_path / "m"
    assert _run(tunnel, "--frames", "1:3", "-o", out, "-q") == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err, err
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted([f"{m}.0001.exr" for m in MAPS] + ["height.0002.exr"])
    for n in names:
        assert _read(out / n)[0].size > 0


def test_depths_of_a_hand_made_stack():
    """Columns: a tunnel under an intact top, a hole through every layer, a hole down to
    layer 1 over a cavity in layer 2, a dent in the bottom layer only."""
    op = np.array([[[1, 0, 0, 1]], [[0, 0, 1, 1]], [[1, 0, 0, 0]]], dtype=float)  # (layers, 1, 4)
    d_open, d_carved = maps_module.depths(iter(op), 0.5)
    np.testing.assert_array_equal(d_open, [[0.0, 1.5, 0.5, 0.0]])
    np.testing.assert_array_equal(d_carved, [[1.0, 1.5, 1.5, 1.5]])
