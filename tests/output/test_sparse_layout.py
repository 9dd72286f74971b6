"""The sparse layout (contract v7): rest tiles where a collider reaches, the rest cover over
the others. Oracles: the dense layout of the same bake (every tile, as before v7), the flat
rest surface's own height, normal and affine UVs, and the validator's checks tampered with."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from samples import authoring as A
from usd_layered_ground.baking.baker import BakeRequest, bake
from usd_layered_ground.core import cover
from usd_layered_ground.params import ParamSources
from usd_layered_ground.tools.validation import validate_path
from usd_layered_ground.usd import contract as C
from usd_layered_ground.usd import tokens

from ..conftest import read_layer
from ..helpers import cli, one_error_line, same_where_reached

PARAMS = {"cell_size": 0.02, "layer_count": 4, "tile_size": 8}


def _bake(inp, out, *, sparse=True, **params):
    p = ParamSources(above=[("test", {**PARAMS, **params})])
    return bake(BakeRequest(str(inp), str(out), p, stage_params=False, overwrite=True, sparse=sparse))


def _corner_shot(path, *, up="Z", mpu=1.0, hill=False):
    """A ball skims one corner of a 1.6 m ground: most tiles stay out of its reach."""
    st = A.new_stage(str(path), up=up, meters_per_unit=mpu, start=1, end=12)
    A.add_ground(st, "/World/Ground", size=(1.6, 1.6))
    A.add_sphere(st, "/World/Ball", 0.06, [(1, (-0.7, -0.45, 0.03)), (12, (-0.45, -0.7, 0.0))])
    st.Save()
    return path


@pytest.fixture(scope="module")
def corner(tmp_path_factory):
    d = tmp_path_factory.mktemp("corner")
    inp = _corner_shot(d / "in.usda")
    _bake(inp, d / "sparse.usdc")
    _bake(inp, d / "dense.usdc", sparse=False)
    return d


def test_a_corner_bake_lays_out_the_reached_tiles_and_covers_the_rest(corner):
    b = C.open_bake(corner / "sparse.usdc")
    dense = C.open_bake(corner / "dense.usdc")
    assert b.version == C.SPARSE_VERSION and dense.version == C.UNREFINED_VERSION and dense.cover is None
    g = b.grid
    reached = b.reached_tiles()
    assert 0 < len(reached) < g.tiles_u * g.tiles_v / 4
    # every tile the dense bake changes is a reached one; the far tiles are not even laid out
    changed = {(r, c) for k in range(g.layers) for r, c, _ in dense.tile_specs(k)}
    assert changed and changed <= set(reached)
    assert {(r, c) for r, c, _ in b.rest_specs()} == set(reached)
    assert same_where_reached(corner / "dense.usdc", corner / "sparse.usdc") == []
    # one block holds all 64 tiles of this 80 x 80-face ground: a mesh a layer
    stage = Usd.Stage.Open(str(corner / "sparse.usdc"))
    kids = [p.GetName() for p in stage.GetPrimAtPath(C.layer_path(2)).GetChildren()]
    assert kids.count("Cover_000_000") == 1 and len(kids) == len(reached) + 1


def test_the_flat_cover_is_exact(corner):
    """Heights, normals and UVs at every cover vertex, fans' centres included, are the flat rest
    surface's: its one height, the up normal and the affine UVs, to the float32 they are held in."""
    b = C.open_bake(corner / "sparse.usdc")
    g = b.grid
    assert b.cover.form == "coarse"
    layer = Sdf.Layer.FindOrOpen(str(corner / "sparse.usdc"))
    path = C.cover_path(0, 0)
    got = {n: np.asarray(layer.GetAttributeAtPath(f"{path}.{n}").default, dtype=np.float64)
           for n in (tokens.POINTS, tokens.NORMALS, tokens.ST, C.TILE_TRANSLATE)}
    mesh = cover.block_mesh(g, b.cover.reached, 0, g.tiles_v, 0, g.tiles_u, "coarse")
    inner = (mesh.vj2 % (2 * g.tile) != 0) & (mesh.vi2 % (2 * g.tile) != 0)
    assert inner.any(), "the fans' centres are there"
    pts = got[tokens.POINTS] + got[C.TILE_TRANSLATE]
    x, y = g.x0 + g.du * mesh.vi2 / 2, g.y0 + g.dv * mesh.vj2 / 2
    np.testing.assert_allclose(pts[:, 0], x, rtol=0, atol=1e-6)
    np.testing.assert_allclose(pts[:, 1], y, rtol=0, atol=1e-6)
    assert np.all(pts[:, 2] == 0.0)  # the ground's height, exactly
    assert np.all(got[tokens.NORMALS] == [0.0, 0.0, 1.0])
    st = np.stack([(x - g.x0) / (g.du * g.nu), (y - g.y0) / (g.dv * g.nv)], -1)
    np.testing.assert_array_equal(got[tokens.ST], st.astype(np.float32))
    counts = np.asarray(layer.GetAttributeAtPath(f"{path}.{tokens.COUNTS}").default)
    assert set(counts.tolist()) == {3, 4}  # quads away from the reached tiles, fans beside them


def test_the_cover_composes_as_the_rest_state_of_every_layer(corner):
    """Through Usd (the independent reader of tests.conftest): every layer, cover included, is the
    dense bake's at the last frame."""
    a, b = Usd.Stage.Open(str(corner / "dense.usdc")), Usd.Stage.Open(str(corner / "sparse.usdc"))
    for k in range(4):
        ha, ca, na = read_layer(a, k, 12)
        hb, cb, nb = read_layer(b, k, 12)
        np.testing.assert_allclose(hb, ha, rtol=0, atol=1e-6)
        assert np.array_equal(ca, cb) and np.array_equal(na, nb)


def test_info_and_validate_know_the_cover(corner):
    code, _ = cli("validate", corner / "sparse.usdc")
    assert code == 0
    from usd_layered_ground.tools.info import info_text

    text = info_text(corner / "sparse.usdc")
    n = len(C.open_bake(corner / "sparse.usdc").reached_tiles())
    assert f"layout: sparse, {n} of 100 tiles reached; the other {100 - n} under the rest cover, 1 block a layer " \
           f"(coarse: a quad a tile)" in text


def _tampered(src, dst, edit):
    layer = Sdf.Layer.FindOrOpen(str(src))
    copy = Sdf.Layer.CreateAnonymous(".usdc")
    copy.TransferContent(layer)
    edit(copy)
    copy.Export(str(dst))
    return validate_path(dst).problems


def test_validate_finds_a_moved_seam_vertex_a_cover_face_gone_and_a_block_too_many(corner, tmp_path):
    b = C.open_bake(corner / "sparse.usdc")
    src = corner / "sparse.usdc"
    # a reached top-layer tile below a covered one: give it a sample that lifts a seam vertex
    sides = cover.fine_sides(~b.cover.reached)
    r, c = next((r, c) for r, c in b.reached_tiles() if sides[r, c] & cover.TOP)
    path = Sdf.Path(C.tile_path(0, r, c)).AppendProperty(tokens.POINTS)

    def move(layer):
        pts = np.asarray(layer.GetAttributeAtPath(f"{C.rest_tile_path(r, c)}.{tokens.POINTS}").default).copy()
        pts[-1, 2] += 0.01  # the tile's last vertex: on its top side
        spec = Sdf.CreatePrimInLayer(layer, C.tile_path(0, r, c))
        if spec.attributes.get(tokens.POINTS) is None:
            Sdf.AttributeSpec(spec, tokens.POINTS, Sdf.ValueTypeNames.Point3fArray)
        layer.SetTimeSample(path, 5.0, Vt.Vec3fArray.FromNumpy(pts))

    problems = _tampered(src, tmp_path / "moved.usdc", move)
    assert any("on a cover seam moved: its height is not the cover's" in p for p in problems), problems

    def drop_face(layer):
        a = layer.GetAttributeAtPath(f"{C.cover_path(0, 0)}.{tokens.COUNTS}")
        a.default = Vt.IntArray(list(a.default)[:-1])

    problems = _tampered(src, tmp_path / "face.usdc", drop_face)
    assert any("its faces are not the untouched tiles' cover" in p for p in problems), problems

    def extra(layer):
        Sdf.CopySpec(layer, C.cover_path(0, 0), layer, C.cover_path(0, 1))

    problems = _tampered(src, tmp_path / "extra.usdc", extra)
    assert any("Cover_000_001>: a cover block over no untouched tile" in p for p in problems), problems


def test_an_edit_of_a_covered_tile_is_refused_in_one_line(tmp_path):
    inp, out = _corner_shot(tmp_path / "in.usda"), tmp_path / "out.usdc"
    flags = ("--cell-size", "0.02", "--layer-count", "4", "--tile-size", "8")
    assert cli("bake", inp, out, *flags)[0] == 0
    b = C.open_bake(out)
    r, c = next(rc for rc in b.tiles() if b.covered(*rc))
    edits = tmp_path / "edits.usda"
    layer = Sdf.Layer.CreateNew(str(edits))
    layer.subLayerPaths.append("out.usdc")
    spec = Sdf.CreatePrimInLayer(layer, C.tile_path(0, r, c))
    a = Sdf.AttributeSpec(spec, tokens.OPACITY, Sdf.ValueTypeNames.FloatArray)
    layer.SetTimeSample(a.path, 5.0, Vt.FloatArray([1.0] * 64))
    layer.Save()
    code, err = cli("bake", inp, out, "--edits", edits, *flags)
    assert code == 2
    assert f"edits tile {r}, {c}, which no collider reaches" in one_error_line(err)


@pytest.mark.parametrize("up, mpu, hill", [("Y", 0.01, False), ("Z", 1.0, True)])
def test_a_y_up_centimetre_stage_and_a_hill_lay_out_as_the_dense_bake(tmp_path, up, mpu, hill):
    """On a Y-up stage the cover turns with the tiles; on a rest surface that is not flat (a
    height field) it is written in full, every face of every untouched tile."""
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up=up, meters_per_unit=mpu, start=1, end=8)
    scale = 1.0 / mpu
    A.add_ground(st, "/World/Ground", size=(1.6 * scale, 1.6 * scale))
    A.add_sphere(st, "/World/Ball", 0.06 * scale, [(1, (-0.7 * scale, -0.45 * scale, 0.03 * scale)),
                                                   (8, (-0.5 * scale, -0.6 * scale, 0.0))])
    if hill:
        import OpenImageIO as oiio

        from usd_layered_ground.usd.parameters import author_ground_params

        u = np.linspace(-1, 1, 33)
        img = (0.03 * np.exp(-(u[None] ** 2 + u[:, None] ** 2) / 0.4)).astype(np.float32)
        out = oiio.ImageOutput.create(str(tmp_path / "hill.exr"))
        out.open(str(tmp_path / "hill.exr"), oiio.ImageSpec(33, 33, 1, oiio.FLOAT))
        out.write_image(img)
        out.close()
        author_ground_params(st.GetPrimAtPath("/World/Ground"), {"rest_surface": "heightField",
                                                                 "rest_height_field": "hill.exr"})
    st.Save()
    params = {"cell_size": 0.02 * scale, "layer_count": 3, "layer_spacing": 0.02 * scale, "tile_size": 8}
    p = ParamSources(above=[("test", params)])
    for name, sparse in (("sparse.usdc", True), ("dense.usdc", False)):
        bake(BakeRequest(str(inp), str(tmp_path / name), p, stage_params=hill,  # (the height field is on the ground)
                         overwrite=True,
                         sparse=sparse))
    b = C.open_bake(tmp_path / "sparse.usdc")
    assert b.cover is not None and b.cover.form == ("full" if hill else "coarse")
    assert same_where_reached(tmp_path / "dense.usdc", tmp_path / "sparse.usdc") == []
    assert validate_path(tmp_path / "sparse.usdc").problems == []


def test_a_bake_over_a_sparse_bake_deactivates_what_its_layout_lacks(tmp_path, corner):
    """The shot sublayers the corner bake; its ball now skims the opposite corner: the earlier
    rest tiles the new layout covers are deactivated in every layer, and the result composes as
    a bake of the clean shot."""
    shot = tmp_path / "again.usda"
    st = A.new_stage(str(shot), start=1, end=12)
    st.GetRootLayer().subLayerPaths.append(str(corner / "sparse.usdc"))
    ball = st.OverridePrim("/World/Ball")
    UsdGeom.Xformable(ball).ClearXformOpOrder()
    A.animate_translate(ball, [(1, (0.7, 0.45, 0.03)), (12, (0.45, 0.7, 0.0))])
    st.Save()
    with pytest.warns(UserWarning):
        _bake(shot, tmp_path / "again.usdc")
    clean = tmp_path / "clean.usda"
    st = A.new_stage(str(clean), start=1, end=12)
    A.add_ground(st, "/World/Ground", size=(1.6, 1.6))
    A.add_sphere(st, "/World/Ball", 0.06, [(1, (0.7, 0.45, 0.03)), (12, (0.45, 0.7, 0.0))])
    st.Save()
    _bake(clean, tmp_path / "clean.usdc")
    a, b = Usd.Stage.Open(str(tmp_path / "clean.usdc")), Usd.Stage.Open(str(tmp_path / "again.usdc"))
    for k in (0, 3):
        ha, ca, na = read_layer(a, k, 12)
        hb, cb, nb = read_layer(b, k, 12)
        np.testing.assert_allclose(hb, ha, rtol=0, atol=1e-6)
        assert np.array_equal(ca, cb)
    old = C.open_bake(corner / "sparse.usdc").reached_tiles()
    new = set(C.open_bake(tmp_path / "again.usdc").reached_tiles())
    gone = [rc for rc in old if rc not in new]
    assert gone and all(not b.GetPrimAtPath(C.tile_path(k, *rc)).IsActive() for rc in gone for k in range(4))


def test_a_sparse_bake_stopped_and_resumed_is_the_bake_uninterrupted(tmp_path, corner):
    import signal

    from usd_layered_ground.baking.baker import Baker
    from usd_layered_ground.errors import Interrupted
    from usd_layered_ground.tools.diff import diff_files

    out = tmp_path / "out.usdc"
    p = ParamSources(above=[("test", dict(PARAMS, save_every=2))])
    baker = Baker(BakeRequest(str(corner / "in.usda"), str(out), p, stage_params=False, overwrite=True))
    with pytest.raises(Interrupted):
        baker.run(lambda done, total, t: done == 6 and baker.request_stop(signal.SIGTERM))
    assert C.open_bake(out.with_name("out.partial.usdc")).cover is not None  # its layout: the sparse one
    bake(BakeRequest(str(corner / "in.usda"), str(out), p, stage_params=False, overwrite=True, resume=True))
    whole = tmp_path / "whole.usdc"
    bake(BakeRequest(str(corner / "in.usda"), str(whole), p, stage_params=False, overwrite=True))
    d = diff_files(str(whole), str(out), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


def test_region_files_hold_the_serial_layout_and_merge_into_the_serial_bake(tmp_path):
    """Two balls in opposite corners: each region file of a 2- and a 3-region split lays out the
    serial bake's reached tiles (a function of the input, not of the split), and the merge is
    the serial bake, bit for bit."""
    from usd_layered_ground.baking.plan import region_path
    from usd_layered_ground.tools.diff import diff_files

    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=8)
    A.add_ground(st, "/World/Ground", size=(1.6, 1.6))
    A.add_sphere(st, "/World/A", 0.06, [(1, (-0.7, -0.45, 0.03)), (8, (-0.5, -0.6, 0.0))])
    A.add_sphere(st, "/World/B", 0.06, [(1, (0.7, 0.45, 0.03)), (8, (0.5, 0.6, 0.0))])
    st.Save()
    flags = ("--cell-size", "0.02", "--layer-count", "3", "--tile-size", "8")
    serial = tmp_path / "serial.usdc"
    assert cli("bake", inp, serial, *flags)[0] == 0
    want = C.open_bake(serial).reached_tiles()
    assert C.open_bake(serial).cover is not None
    for n in (2, 3):
        out = tmp_path / f"split{n}.usdc"
        for k in range(1, n + 1):
            assert cli("bake", inp, out, *flags, "--region", f"{k}/{n}")[0] == 0
            assert C.open_bake(region_path(out, k, n)).reached_tiles() == want
        assert cli("merge", out)[0] == 0
        d = diff_files(str(serial), str(out), rtol=0, atol=0)
        assert d.count == 0, "\n".join(d.lines)


def test_maps_and_the_previews_readers_see_the_dense_bakes_ground(corner):
    """maps' per-frame maps and preview's layer readers of the sparse bake are the dense bake's
    (to the float32 rounding of the cover's frame in the heights)."""
    from usd_layered_ground.tools import maps, preview

    a, b = C.open_bake(corner / "dense.usdc"), C.open_bake(corner / "sparse.usdc")
    ra, rb = maps.rest_heights(a), maps.rest_heights(b)
    np.testing.assert_allclose(rb, ra, rtol=0, atol=1e-6)
    for t in (1.0, 7.0, 12.0):
        fa, fb = maps.frame_maps(a, t, ra), maps.frame_maps(b, t, rb)
        assert fa.keys() == fb.keys()
        for name in fa:
            np.testing.assert_allclose(fb[name], fa[name], rtol=0, atol=1e-6, err_msg=f"{name} at {t}")
        for k in (0, 3):
            np.testing.assert_allclose(preview.layer_heights(b, k, t), preview.layer_heights(a, k, t), rtol=0, atol=1e-6)
            assert np.array_equal(preview.layer_opacity(b, k, t), preview.layer_opacity(a, k, t))
        np.testing.assert_array_equal(maps.layer_normals(b, 0, t), maps.layer_normals(a, 0, t))


def _edit_attr(path, name, value, t=None):
    def edit(layer):
        a = layer.GetAttributeAtPath(f"{path}.{name}")
        if t is None:
            a.default = value
        else:
            layer.SetTimeSample(a.path, t, value)
    return edit


def _cover_record(**change):
    def edit(layer):
        prim = layer.GetPrimAtPath(C.GROUND_PATH)
        data = dict(prim.customData)
        inner = dict(data[C.CUSTOM_DATA_KEY])
        for k, v in change.items():
            if v is None:
                inner.pop(k, None)
            else:
                inner[k] = v
        prim.customData = {**data, C.CUSTOM_DATA_KEY: inner}
    return edit


@pytest.mark.parametrize("case, says", [
    ("lifted", "on a cover seam moved: its height is not the cover's"),
    ("sampled", "time-sampled; the rest cover is static"),
    ("rest seam", "at rest: vertex"),
    ("no st", "primvars:st>: missing, but the bake's uvs is true"),
    ("transparent", "not the constant [1]: the rest cover is opaque"),
    ("over", "nothing may be authored over it"),
    ("uneven", "a coarse cover lies on a flat rest surface, at one height"),
    ("no record", "is stamped contract v7 but has no layeredGround:cover customData"),
    ("stamped v5", "holds a rest cover (layeredGround:cover) but is stamped contract v5"),
])
def test_validate_finds_a_cover_that_is_not_the_rest_surface(corner, tmp_path, case, says):
    src = corner / "sparse.usdc"
    b = C.open_bake(src)
    block = C.cover_path(0, 0)
    sides = cover.fine_sides(~b.cover.reached)
    r, c = next((r, c) for r, c in b.reached_tiles() if sides[r, c] & cover.TOP and (r, c) not in
                {(rr, cc) for rr, cc, _ in b.tile_specs(0)})
    held = Sdf.Layer.FindOrOpen(str(src))  # (a spec lives while its layer does)
    pts = np.asarray(held.GetAttributeAtPath(f"{block}.points").default).copy()
    raised = pts.copy()
    raised[-1, 2] += 0.003

    def rest_seam(layer):
        a = layer.GetAttributeAtPath(f"{C.rest_tile_path(r, c)}.points")
        p = np.asarray(a.default).copy()
        p[-1, 2] += 0.003
        a.default = Vt.Vec3fArray.FromNumpy(p)

    def over(layer):
        spec = Sdf.CreatePrimInLayer(layer, f"{C.layer_path(0)}/Cover_000_000")
        a = Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
        a.default = Vt.Vec3fArray.FromNumpy(pts)

    edit = {"lifted": _edit_attr(block, C.TILE_TRANSLATE, Gf.Vec3d(*(np.asarray(b.cover.offset(0, 0)) + [0, 0, 0.001]))),
            "sampled": _edit_attr(block, "points", Vt.Vec3fArray.FromNumpy(raised), t=5.0),
            "rest seam": rest_seam,
            "no st": lambda layer: layer.GetPrimAtPath(block).RemoveProperty(
                layer.GetAttributeAtPath(f"{block}.{tokens.ST}")),
            "transparent": _edit_attr(block, tokens.OPACITY, Vt.FloatArray([0.0])),
            "over": over,
            "uneven": _edit_attr(block, "points", Vt.Vec3fArray.FromNumpy(raised)),
            "no record": _cover_record(cover=None),
            "stamped v5": _cover_record(contractVersion=5)}[case]
    problems = _tampered(src, tmp_path / "bad.usdc", edit)
    assert any(says in p for p in problems), problems


def test_a_damaged_cover_record_is_one_line_in_every_reader(corner, tmp_path):
    bad = tmp_path / "bad.usdc"
    layer = Sdf.Layer.CreateAnonymous(".usdc")
    layer.TransferContent(Sdf.Layer.FindOrOpen(str(corner / "sparse.usdc")))
    _cover_record(cover={"form": "full", "block": 64})(layer)
    layer.Export(str(bad))
    for args in (("preview", bad, "--frame", "5", "--top", "-o", tmp_path / "p.png"),
                 ("maps", bad, "-o", tmp_path / "maps")):
        code, err = cli(*args)
        assert code == 1 and "a full cover of its block has" in one_error_line(err), (args, code, err)
    problems = validate_path(bad).problems  # the block's faces, and no follow-on seam lines
    assert [p for p in problems if "Cover_000_000" in p or "cover seam" in p] == [
        f"<{C.cover_path(0, 0)}>: its faces are not the untouched tiles' cover (core.cover.block_mesh, form full): "
        f"76 tiles, 4864 faces expected"], problems


def test_a_sculpt_beside_the_cover_is_refused_naming_the_edits_and_out_stays(tmp_path):
    """Lifting a vertex one row inside a reached tile's seam with the cover changes the seam
    vertex's normal, which the covered tile shares: refused, exit 2, OUT as it was."""
    from tests.helpers import digest

    inp, out = _corner_shot(tmp_path / "in.usda"), tmp_path / "out.usdc"
    flags = ("--cell-size", "0.02", "--layer-count", "4", "--tile-size", "8")
    assert cli("bake", inp, out, *flags)[0] == 0
    b = C.open_bake(out)
    sides = cover.fine_sides(~b.cover.reached)
    r, c = next((r, c) for r, c in b.reached_tiles() if sides[r, c] & cover.TOP)
    held = Sdf.Layer.OpenAsAnonymous(str(out))  # (not cached: the re-bake rewrites OUT)
    pts = np.asarray(held.GetAttributeAtPath(f"{C.rest_tile_path(r, c)}.points").default).copy()
    del held
    pts[-9 - 5, 2] += 0.01  # the row below the top one (9 vertices a row), a middle vertex
    edits = tmp_path / "edits.usda"
    layer = Sdf.Layer.CreateNew(str(edits))
    layer.subLayerPaths.append("out.usdc")
    a = Sdf.AttributeSpec(Sdf.CreatePrimInLayer(layer, C.tile_path(0, r, c)), "points", Sdf.ValueTypeNames.Point3fArray)
    layer.SetTimeSample(a.path, 5.0, Vt.Vec3fArray.FromNumpy(pts))
    layer.Save()
    before = digest(out)
    code, err = cli("bake", inp, out, "--edits", edits, *flags, "-q")
    line = one_error_line(err)
    assert code == 2 and f"the edits @{edits}@ at frame 5 change <" in line and "which no collider reaches" in line, err
    assert digest(out) == before


def test_diff_says_first_that_two_bakes_lay_out_other_tiles(corner):
    from usd_layered_ground.tools.diff import diff_files

    n = len(C.open_bake(corner / "sparse.usdc").reached_tiles())
    d = diff_files(str(corner / "dense.usdc"), str(corner / "sparse.usdc"), rtol=0, atol=0)
    assert d.lines[0] == (f"the layouts differ: A lays out 100 of 100 tiles, B {n} of 100 tiles (a rest cover, "
                          f"coarse, over the others); {100 - n} only in A, 0 only in B (contract v7 lays out the "
                          f"tiles the colliders reach)")
    assert diff_files(str(corner / "sparse.usdc"), str(corner / "sparse.usdc"), rtol=0, atol=0).count == 0
