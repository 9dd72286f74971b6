"""Painted softness (issue 28, item 1): ``primvars:layeredGround:softness`` on the ground
mesh, or the image ``layeredGround:softnessField``.

Oracles: the same shot baked without softness (carving where the softness lets it is
that bake's, exactly; softness 1 everywhere is that bake, byte for byte), the rest
surface (a rigid vertex never moves), the layer count (an intermediate softness carves
layers k < ceil(s L): counted by hand), the bound of the rings' lift from the carved
depth, the same painting given as a primvar and as an image, and the serial bake (a
region split, a resumed bake, a re-bake with an empty edits layer).
"""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

from samples import authoring as A
from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.cli import main
from usd_layered_ground.params import ParamSources
from usd_layered_ground.baking import plan as regions
from usd_layered_ground.regions import merge as region_merge
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.usd import contract as C

from ..baking.test_resume import bake_stopped
from ..conftest import read_layer
from ..helpers import cli, one_error_line

L = 4
GRID = {"cell_size": 0.05, "layer_count": L, "tile_size": 8}
FLAGS = ["--cell-size", "0.05", "--layer-count", str(L), "--tile-size", "8", "-qq"]
END = 6
N = 21  #: vertices a side of the 1 x 1 ground mesh (20 quads), on the grid's vertices
XS = np.linspace(-0.5, 0.5, N)


def make(path, values=None, *, interp="vertex", times=None, st=False, balls=None, size=1.0, div=20,
         lift=False):
    """A ground of ``size`` with ``div`` quads a side, and a ball pressed deep into it (its
    bottom 0.17 below the surface: every one of the 4 layers; ``lift``: then lifted out again
    by frame 3 END, leaving its hole open); ``values``: the softness primvar's (``times``:
    {time: values} instead)."""
    st_ = A.new_stage(str(path), start=1, end=3 * END if lift else END)
    m = A.add_ground(st_, "/World/Ground", size=(size, size), divisions=div)
    for i, (x, y) in enumerate(balls or [(0.0, 0.0)]):
        keys = [(1, (x, y, 0.3)), (END, (x, y, 0.03))] + ([(2 * END, (x, y, 0.8))] if lift else [])
        A.add_sphere(st_, f"/World/Ball{i}", 0.2, keys)
    if values is not None or times:
        pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("layeredGround:softness", Sdf.ValueTypeNames.FloatArray, interp)
        if times:
            for t, v in times.items():
                pv.Set(Vt.FloatArray([float(x) for x in v]), t)
        else:
            pv.Set(Vt.FloatArray([float(x) for x in values]))
    if st:
        pts = np.asarray(m.GetPointsAttr().Get(), dtype=np.float64)
        uv = (pts[:, :2] + size / 2) / size
        UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, "vertex").Set(
            Vt.Vec2fArray.FromNumpy(uv.astype(np.float32)))
    st_.Save()
    return path


def bake(inp, out, **kw):
    Baker(BakeRequest(str(inp), str(out), ParamSources(above=[("test", {**GRID, **kw})]),
                      overwrite=True)).run()
    return out


def layers(path, t):
    st = Usd.Stage.Open(str(path))
    return [read_layer(st, k, t) for k in range(L)]


def same(a, b):
    d = diff_files(str(a), str(b), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


def stamp(path):
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    prim = layer.GetPrimAtPath("/LayeredGround")
    return prim.customData["layeredGround"]["contractVersion"], set(prim.properties.keys())


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """The shot without softness, and its bake."""
    d = tmp_path_factory.mktemp("plain")
    return bake(make(d / "in.usda"), d / "out.usdc")


def test_a_rigid_half_is_never_carved_nor_moved_and_the_soft_half_is_the_plain_bake(plain, tmp_path):
    vals = [0.0 if x < 0 else 1.0 for y in XS for x in XS]  # rigid where x < 0
    out = bake(make(tmp_path / "in.usda", vals), tmp_path / "out.usdc")
    fx = XS[:-1] + 0.025  # face centres
    rigid_faces = np.broadcast_to(fx < 0, (N - 1, N - 1))  # a face touching a rigid vertex
    rigid_vertices = np.broadcast_to(XS < 0, (N, N))
    moved_before = carved_before = False
    for t in range(1, END + 1):
        for k, ((h0, c0, _), (h1, c1, _)) in enumerate(zip(layers(plain, t), layers(out, t))):
            carved_before |= bool(c0[rigid_faces].any())
            assert not c1[rigid_faces].any(), (t, k)  # nothing carved under softness 0
            assert np.array_equal(c1[~rigid_faces], c0[~rigid_faces]), (t, k)  # softness 1: as without
            if k == 0:
                moved_before |= bool(np.any(h0[rigid_vertices] != 0.0))
                assert np.all(h1[rigid_vertices] == 0.0), t  # nothing raised: the rest surface
    assert carved_before and moved_before, "without softness the ball carves and raises the rigid half"
    version, props = stamp(out)
    assert version == 8 and "layeredGround:softnessField" not in props  # a primvar: no parameter


def test_softness_one_everywhere_is_the_bake_without_it(plain, tmp_path):
    import OpenImageIO as oiio

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    ones = bake(make(tmp_path / "a" / "in.usda", [1.0] * N * N), tmp_path / "a" / "out.usdc")
    same(plain, ones)
    image = tmp_path / "b" / "ones.exr"
    out = oiio.ImageOutput.create(str(image))
    out.open(str(image), oiio.ImageSpec(5, 5, 1, oiio.FLOAT))
    out.write_image(np.ones((5, 5, 1), np.float32))
    out.close()
    make(tmp_path / "b" / "in.usda")
    same(plain, bake(tmp_path / "b" / "in.usda", tmp_path / "b" / "out.usdc", softness_field=str(image)))
    assert stamp(ones)[0] == stamp(plain)[0] == 5


@pytest.mark.parametrize("s, kept", [(0.25, 1), (0.3, 2), (0.5, 2), (0.75, 3)])
def test_an_intermediate_softness_carves_the_layers_above_ceil_s_L_and_the_rise_follows_the_carved_depth(
        plain, tmp_path, s, kept):
    """Constant softness s on 4 layers: layers k < ceil(4 s) carve as without softness (0.25: 1,
    0.3 (1.2 as float32's 0.30000001): 2, 0.5: 2, 0.75: 3), the others stay whole; the penetration
    depth of the rings' lift is at most ``kept`` spacings, so no vertex rises above ring 2's
    0.3 x kept x 0.05 x displacementScale 2 (it would without softness: depth 0.17)."""
    out = bake(make(tmp_path / "in.usda", [s], interp="constant"), tmp_path / "out.usdc")
    bound = 0.3 * kept * 0.05 * 2.0
    for t in range(1, END + 1):
        for k, ((_, c0, _), (h1, c1, _)) in enumerate(zip(layers(plain, t), layers(out, t))):
            if k < kept:
                assert np.array_equal(c1, c0), (t, k)
            else:
                assert not c1.any(), (t, k)
        assert float(np.max(layers(out, t)[0][0])) <= bound * (1 + 1e-6), t
    assert layers(plain, END)[L - 1][1].any(), "without softness the ball carves every layer"
    if kept < 3:  # (3 layers' cap, 0.09, is above the plain bake's highest rise)
        assert float(np.max(layers(plain, END)[0][0])) > bound * 1.01


def test_a_uniform_and_a_facevarying_painting_are_the_vertex_one(tmp_path):
    """A rigid left half painted per face (uniform) and per face-vertex: the bake of the same
    softness per vertex (each face takes its vertices' least)."""
    left = [0.0 if x < 0 else 1.0 for y in XS for x in XS]
    faces = [0.0 if x < 0 else 1.0 for y in XS[:-1] for x in XS[:-1]]
    corners = [v for f in faces for v in (f,) * 4]
    outs = []
    for name, vals, interp in (("v", left, "vertex"), ("u", faces, "uniform"), ("f", corners, "faceVarying")):
        (tmp_path / name).mkdir()
        outs.append(bake(make(tmp_path / name / "in.usda", vals, interp=interp), tmp_path / name / "out.usdc"))
    for t in (3, END):
        v = layers(outs[0], t)
        for other in outs[1:]:
            for (h0, c0, n0), (h1, c1, n1) in zip(v, layers(other, t)):
                assert np.array_equal(c0, c1) and np.array_equal(h0, h1), (other, t)


def _paint(xs, ys):
    """A painting of steps: rigid, a quarter, a half, soft."""
    return np.select([xs < -0.2, xs < 0.0, ys < 0.0], [0.0, 0.25, 0.5], 1.0)


def test_an_image_paints_as_the_same_primvar_with_or_without_st(tmp_path):
    import OpenImageIO as oiio

    X, Y = np.meshgrid(XS, XS)  # vertex (j, i) at (XS[i], XS[j])
    s = _paint(X, Y)
    image = tmp_path / "soft.tif"
    out = oiio.ImageOutput.create(str(image))
    out.open(str(image), oiio.ImageSpec(N, N, 1, oiio.FLOAT))
    out.write_image(s[::-1, :, None].astype(np.float32))  # row 0: the far edge (+y)
    out.close()
    outs = {}
    for name, st in (("primvar", False), ("image", False), ("st", True)):
        (tmp_path / name).mkdir()
        inp = make(tmp_path / name / "in.usda", s.ravel() if name == "primvar" else None, st=st)
        kw = {} if name == "primvar" else {"softness_field": str(image)}
        outs[name] = bake(inp, tmp_path / name / "out.usdc", **kw)
    assert stamp(outs["image"])[1] >= {"layeredGround:softnessField", "layeredGround:softnessChannel"}
    for t in (4, 5, END):
        ref = layers(outs["primvar"], t)
        assert ref[0][1].any()
        for name in ("image", "st"):
            for k, ((h0, c0, n0), (h1, c1, n1)) in enumerate(zip(ref, layers(outs[name], t))):
                assert np.array_equal(c0, c1) and np.array_equal(h0, h1) and np.array_equal(n0, n1), (name, t, k)


def test_time_sampled_softness_is_read_at_each_frame(plain, tmp_path):
    """Soft to frame 3, rigid from frame 4: the plain bake to frame 3, then nothing changes."""
    ones, zeros = [1.0] * N * N, [0.0] * N * N
    out = bake(make(tmp_path / "in.usda", times={1: ones, 3: ones, 4: zeros, END: zeros}), tmp_path / "out.usdc")
    for t in (1, 2, 3):
        for (h0, c0, n0), (h1, c1, n1) in zip(layers(plain, t), layers(out, t)):
            assert np.array_equal(c0, c1) and np.array_equal(h0, h1), t
    at3 = layers(out, 3)
    for t in (4, END):
        for (h0, c0, _), (h1, c1, _) in zip(at3, layers(out, t)):
            assert np.array_equal(c0, c1) and np.array_equal(h0, h1), t
    assert not np.array_equal(layers(plain, END)[1][1], at3[1][1]), "the plain bake carves on after frame 3"


@pytest.mark.parametrize("case, needle", [
    ("high", "holds 1.5 (element 3)"),
    ("negative", "holds -0.25 (element 0)"),
    ("length", "holds 5 values"),
    ("both", "has both primvars:layeredGround:softness and"),
    ("unreadable", "softnessField"),
    ("image-range", "holds 2 at pixel column 0, row 0"),
    ("timed", "at time 4 holds 7"),
])
def test_bad_softness_is_one_line_and_exit_2(tmp_path, case, needle):
    inp, extra = tmp_path / "in.usda", []
    vals = {"high": [0, 0, 0, 1.5] + [1.0] * (N * N - 4), "negative": [-0.25] + [1.0] * (N * N - 1),
            "length": [0.5] * 5, "both": [0.5] * N * N}.get(case)
    if case == "timed":
        make(inp, times={1: [0.5] * N * N, 4: [7.0] * N * N})
    else:
        make(inp, vals)
    if case in ("both", "unreadable"):
        bad = tmp_path / "not_an_image.exr"
        bad.write_text("no pixels here\n")
        extra = [bad]
    if case == "image-range":
        import OpenImageIO as oiio

        image = tmp_path / "hot.exr"
        out = oiio.ImageOutput.create(str(image))
        out.open(str(image), oiio.ImageSpec(2, 2, 1, oiio.FLOAT))
        out.write_image(np.full((2, 2, 1), 2.0, np.float32))
        out.close()
        extra = [image]
    if extra:
        (tmp_path / "p.toml").write_text(f'softness_field = "{extra[0]}"\n')
        extra = ["--params", tmp_path / "p.toml"]
    out = tmp_path / "out.usdc"
    code, err = cli("bake", inp, out, *FLAGS[:-1], "-q", *extra)
    line = one_error_line(err)
    assert code == 2 and needle in line, line
    if case not in ("unreadable", "image-range"):
        assert "</World/Ground>" in line, line
    assert not out.exists() and not list(tmp_path.glob("*.partial.*"))


def test_a_region_split_with_softness_merges_to_the_serial_bake(tmp_path):
    """Two balls far apart on a 4 x 4 ground painted in steps (one across a half-soft and a rigid
    part, one on a quarter-soft part), baked as 2 regions and merged."""
    xs = np.linspace(-2, 2, 9)
    X, Y = np.meshgrid(xs, xs)
    vals = np.select([X < -1.0, X < 0.0, Y < 0.0], [0.5, 0.0, 0.25], 1.0).ravel()
    inp = make(tmp_path / "in.usda", vals, balls=[(-1.0, 1.4), (1.4, -1.4)], size=4.0, div=8)
    serial = bake(inp, tmp_path / "serial.usdc")
    out = tmp_path / "split.usdc"
    for k in (1, 2):
        b = Baker(BakeRequest(str(inp), str(regions.region_path(out, k, 2)), ParamSources(above=[("test", GRID)]),
                              overwrite=True, region=(k, 2)))
        assert len(b.colliders) == 1 and b.window.nu < b.grid.nu  # a ball each, over a window of the ground
        b.run()
        assert b.state.carvable is not None
    region_merge.merge(out)
    same(serial, out)
    assert stamp(out)[0] == 8


def test_a_stopped_bake_with_softness_resumes_to_the_uninterrupted_one(tmp_path):
    vals = [0.0 if x < 0 else 0.5 for y in XS for x in XS]
    (tmp_path / "ref").mkdir()
    ref = bake(make(tmp_path / "ref" / "in.usda", vals), tmp_path / "ref" / "out.usdc", save_every=2)
    inp = make(tmp_path / "in.usda", vals)
    out = tmp_path / "out.usdc"
    req = BakeRequest(str(inp), str(out), ParamSources(above=[("test", {**GRID, "save_every": 2})]),
                      overwrite=True)
    bake_stopped(req, 3)
    b = Baker(BakeRequest(str(inp), str(out), ParamSources(above=[("test", {**GRID, "save_every": 2})]),
                          overwrite=True, resume=True))
    report = b.run()
    assert report.resumed_at == 3
    same(ref, out)
    assert b.input.softness._weights == {}  # a static painting, sampled once: its columns are let go


def test_an_empty_edits_layer_rebakes_a_painted_bake_to_itself(tmp_path):
    vals = [0.0 if x < 0 else 0.5 for y in XS for x in XS]
    inp = make(tmp_path / "in.usda", vals)
    assert main(["bake", str(inp), str(tmp_path / "out.usdc"), *FLAGS]) == 0
    assert main(["bake", str(inp), str(tmp_path / "orig.usdc"), *FLAGS]) == 0
    empty = tmp_path / "empty.usda"
    empty.write_text("#usda 1.0\n(\n    subLayers = [@out.usdc@]\n)\n")
    assert main(["bake", str(inp), str(tmp_path / "out.usdc"), *FLAGS, "--edits", str(empty)]) == 0
    same(tmp_path / "orig.usdc", tmp_path / "out.usdc")


@pytest.mark.parametrize("kw", [{"preset": "sand"}, {"refine": 2}], ids=["sand", "refine"])
def test_a_rigid_half_holds_under_settling_refill_conserve_and_refinement(tmp_path, kw):
    """Sand (conserve mode, refill, settling) and a refined top layer: at every frame no face
    touching a rigid vertex is carved in any layer, no rigid vertex has moved (the fine top
    layer's between rigid vertices neither), while the soft half is carved and raised."""
    from usd_layered_ground.core.refine import upsample

    vals = [0.0 if x < 0 else 1.0 for y in XS for x in XS]
    inp = make(tmp_path / "in.usda", vals, lift=True)  # the hole left open: its walls slump
    b = Baker(BakeRequest(str(inp), str(tmp_path / "out.usdc"), ParamSources(above=[("test", {**GRID, **kw})]),
                          overwrite=True))
    rigid_faces = np.broadcast_to(XS[:-1] + 0.025 < 0, (N - 1, N - 1))
    rigid = np.broadcast_to(XS < 0, (N, N))
    seen, fine_tiles = [], [0]

    def check(done, total, t):
        s = b.state
        assert np.all(s.opacity[:, rigid_faces] == 255), t
        assert np.all(s.displacement[rigid] == 0.0), t
        if s.fine is not None:
            T, f = s.grid.tile, s.fine.f
            for (r, c), fine in s.fine.tiles.items():
                j0, j1, i0, i1 = s.grid.tile_faces(r, c)
                held = upsample(rigid[j0:j1 + 1, i0:i1 + 1].astype(float), f) == 1.0
                assert np.all(fine[held] == 0.0), (t, r, c)
            fine_tiles.append(len(s.fine.tiles))
        seen.append(int(np.count_nonzero(s.opacity == 0)))

    report = b.run(check)
    assert seen[-1] > 0 and np.any(b.state.displacement[~rigid] > 0)
    if "preset" in kw:
        assert sum(f.settled_volume_new for f in report.frames) > 0
    if "refine" in kw:
        assert max(fine_tiles) > 0


def _digest(path):
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    return layer.GetPrimAtPath("/LayeredGround").customData["layeredGround"].get("softness")


def _image(path, s):
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(N, N, 1, oiio.FLOAT))
    out.write_image(np.asarray(s, dtype=np.float32)[::-1, :, None])
    out.close()


@pytest.mark.parametrize("now", ["other", "none"])
def test_edits_refuse_a_bake_painted_otherwise_in_one_line(tmp_path, capsys, now):
    """The painting is among the bake's settings: a re-bake over an input whose primvar
    holds other values, or none, is refused (exit 2, one line naming the ground), and OUT
    is left as it was."""
    vals = [0.0 if x < 0 else 0.5 for y in XS for x in XS]
    inp = make(tmp_path / "in.usda", vals)
    out = tmp_path / "out.usdc"
    assert main(["bake", str(inp), str(out), *FLAGS]) == 0
    assert _digest(out)
    before = out.read_bytes()
    make(tmp_path / "in.usda", [0.25 if x < 0 else 0.5 for y in XS for x in XS] if now == "other" else None)
    empty = tmp_path / "empty.usda"
    empty.write_text("#usda 1.0\n(\n    subLayers = [@out.usdc@]\n)\n")
    capsys.readouterr()
    assert main(["bake", str(inp), str(out), *FLAGS, "--edits", str(empty)]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "softness of its ground </World/Ground>" in line
    assert ("was painted otherwise" if now == "other" else "is not now") in line
    assert out.read_bytes() == before


def test_resume_refuses_a_softness_image_painted_otherwise(tmp_path):
    """An image's pixels are in the digest: a stopped bake whose softness image was painted
    anew is not continued (its partial file kept), and --restart bakes the new painting."""
    from usd_layered_ground.errors import ResumeError

    X, Y = np.meshgrid(XS, XS)
    image = tmp_path / "soft.tif"
    _image(image, _paint(X, Y))
    inp = make(tmp_path / "in.usda")
    out = tmp_path / "out.usdc"
    kw = {**GRID, "save_every": 2, "softness_field": str(image)}
    bake_stopped(BakeRequest(str(inp), str(out), ParamSources(above=[("test", kw)]), overwrite=True), 3)
    _image(image, np.where(X < 0, 0.0, 1.0))
    with pytest.raises(ResumeError, match="softness"):
        Baker(BakeRequest(str(inp), str(out), ParamSources(above=[("test", kw)]), overwrite=True,
                          resume=True)).run()
    Baker(BakeRequest(str(inp), str(out), ParamSources(above=[("test", kw)]), overwrite=True,
                      restart=True)).run()
    (tmp_path / "ref").mkdir()
    ref = bake(make(tmp_path / "ref" / "in.usda"), tmp_path / "ref" / "out.usdc", save_every=2,
               softness_field=str(image))
    assert _digest(ref) == _digest(out) is not None
    same(ref, out)


def test_a_vertex_beyond_the_ground_mesh_takes_softness_one(tmp_path):
    """The rectangle reaches 0.5 beyond a mesh painted rigid throughout: a ball pressed across
    the mesh's edge (x = 0.5) carves only beyond it, where no triangle is (softness 1), and
    nothing on the mesh."""
    inp = make(tmp_path / "in.usda", [0.0] * (N * N), balls=[(0.55, 0.0)])
    out = bake(inp, tmp_path / "out.usdc", rectangle=(-1.0, -1.0, 1.0, 1.0))
    g = C.open_bake(str(out)).grid
    xf = g.x0 + (np.arange(g.nu) + 0.5) * g.du
    carved = np.stack([h[1] for h in layers(out, END)])  # (layers, nv, nu)
    assert carved[:, :, xf > 0.5].any()  # beyond the mesh: soft
    assert not carved[:, :, xf < 0.5].any()  # on it: rigid


def test_a_collider_in_layers_softness_keeps_whole_still_holds_its_hole(tmp_path):
    """Soft to frame 3, rigid from frame 4, the ball sinking on to frame 6 and resting there:
    the hole it carved while the ground was soft stays open under it while fresh matter falls
    (its hits in the layers kept whole still say where it is), as it does with no softness."""
    ones, zeros = [1.0] * (N * N), [0.0] * (N * N)
    st_ = A.new_stage(str(tmp_path / "in.usda"), start=1, end=18)
    m = A.add_ground(st_, "/World/Ground", size=(1.0, 1.0), divisions=20)
    A.add_sphere(st_, "/World/Ball0", 0.2, [(1, (0.0, 0.0, 0.3)), (END, (0.0, 0.0, 0.03))])
    pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("layeredGround:softness", Sdf.ValueTypeNames.FloatArray, "vertex")
    pv.Set(Vt.FloatArray(ones[:-1] + [0.999]), 1)  # (below 1 somewhere: the painting is used)
    pv.Set(Vt.FloatArray(zeros), 4)
    st_.Save()
    out = bake(tmp_path / "in.usda", tmp_path / "out.usdc", accumulation_rate=48.0)
    at3 = np.stack([h[1] for h in layers(out, 3)])
    assert at3.any()
    for t in (6, 12, 18):
        assert np.array_equal(np.stack([h[1] for h in layers(out, t)]), at3), t
