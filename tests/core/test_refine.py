"""Refinement of the stretched top layer (core/refine.py, output/refined.py; contract v6).

The figures these tests hold (``ball_drop_high_rim`` at frame 36, the rim's faces: every
vertex raised above rest, none carved):

- the largest angle between neighbouring top-layer face normals in the rim (faces fan-
  triangulated, as Hydra draws them) is 124 degrees on the carving grid (refine 1) and
  79 with refine 4: the bound is RIM_ANGLE_ON = 85 degrees, against more than
  RIM_ANGLE_OFF = 110 without;
- at a cost of 5.2x the bytes (6.1 MB against 1.17 MB): the bound is BYTES_RATIO = 6.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from pxr import Usd

from samples import authoring as A
from tests.conftest import ROOT, SAMPLES
from tests.goldens import GOLDEN, PARAMS
from usd_layered_ground import cli
from usd_layered_ground.core.grid import Grid
from usd_layered_ground.core.refine import FineTop, upsample
from usd_layered_ground.core.refined_mesh import (BOTTOM, LEFT, RIGHT, TOP, coarse_of, identify, is_refined_count,
                                                  lattice_heights, refined_topology)
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.errors import ParameterError
from usd_layered_ground.params import merge
from usd_layered_ground.usd import contract as C
from usd_layered_ground.usd.parameters import author_collider_api, author_ground_params
from usd_layered_ground.output.refined import seams_agree
from usd_layered_ground.tools.summary import refined_tiles

RIM_ANGLE_ON, RIM_ANGLE_OFF, BYTES_RATIO = 85.0, 110.0, 6.0
TILE = "/LayeredGround/Layer_000/Tile_{:03d}_{:03d}"


# --- the refined tile's mesh: hand-checkable ------------------------------------------
@pytest.mark.parametrize("fh, fw, f", [(2, 2, 2), (3, 5, 2), (4, 2, 4), (6, 6, 4)])
@pytest.mark.parametrize("sides", [0, BOTTOM, RIGHT | TOP, LEFT | BOTTOM, BOTTOM | RIGHT | TOP | LEFT])
def test_refined_topology_covers_the_tile_once_with_only_carving_grid_vertices_on_its_coarse_sides(fh, fw, f, sides):
    topo = refined_topology(fh, fw, f, sides)
    J, I = np.nonzero(topo.index >= 0)
    xy = np.zeros((topo.points, 2))
    xy[topo.index[J, I]] = np.stack([I / f, J / f], axis=1)  # in cells
    lines = {BOTTOM: xy[:, 1] == 0, TOP: xy[:, 1] == fh, LEFT: xy[:, 0] == 0, RIGHT: xy[:, 0] == fw}
    for bit, on in lines.items():
        n = fw if bit in (BOTTOM, TOP) else fh
        # a coarse side holds the carving grid's vertices only; a fine side every fine one
        assert on.sum() == (n * f + 1 if sides & bit else n + 1)
        if not sides & bit:
            assert np.all(xy[on] == np.round(xy[on]))
    faces = np.split(topo.indices, np.cumsum(topo.counts)[:-1])
    area = [0.5 * np.sum(xy[p, 0] * np.roll(xy[p, 1], -1) - np.roll(xy[p, 0], -1) * xy[p, 1]) for p in faces]
    assert min(area) > 0 and np.isclose(sum(area), fh * fw)  # counter-clockwise from above, no overlap
    edges = {}
    for p in faces:
        for a, b in zip(p, np.roll(p, -1)):
            edges[tuple(sorted((a, b)))] = edges.get(tuple(sorted((a, b))), 0) + 1
    assert max(edges.values()) == 2  # a closed, manifold mesh: no T-junction inside
    outer = [e for e, n in edges.items() if n == 1]
    assert len(outer) == sum(on.sum() - 1 for on in lines.values())  # the border's own edges, each once
    # every face lies in its parent carving-grid face; each parent has one
    for p, parent in zip(faces, topo.parents):
        j, i = divmod(int(parent), fw)
        c = xy[p].mean(axis=0)
        assert i <= c[0] <= i + 1 and j <= c[1] <= j + 1
    assert sorted(set(topo.parents.tolist())) == list(range(fh * fw))
    assert identify(fh, fw, topo.indices) is topo
    assert is_refined_count(topo.points, fh, fw, faces=False) and is_refined_count(len(topo.counts), fh, fw, faces=True)


def test_readers_get_the_carving_grid_back_from_a_refined_tile():
    topo = refined_topology(4, 3, 2, RIGHT)
    values = np.arange(topo.points, dtype=float)
    assert np.array_equal(coarse_of(values, 4, 3, faces=False, indices=topo.indices), topo.coarse.ravel())
    per_face = np.arange(12.0)[topo.parents]
    assert np.array_equal(coarse_of(per_face, 4, 3, faces=True, indices=topo.indices), np.arange(12.0))
    coarse = np.arange(20.0)
    assert coarse_of(coarse, 4, 3, faces=False, indices=None) is coarse  # the carving grid's own
    assert not is_refined_count(20, 4, 3, faces=False) and identify(4, 3, topo.indices[:-1]) is None


def test_upsample_keeps_the_carving_grid_values_and_lattice_heights_keep_the_border_straight():
    v = np.array([[0.0, 1.0, 3.0], [2.0, 5.0, 4.0]])
    up = upsample(v, 4)
    assert up.shape == (5, 9) and np.array_equal(up[::4, ::4], v)
    assert up[0, 2] == 0.5 and up[2, 0] == 1.0
    topo = refined_topology(2, 2, 2)
    h = np.zeros(topo.points)
    h[topo.coarse[0, 1]] = 2.0  # a border vertex of the carving grid, between two others at 0
    lat = lattice_heights(h, topo)
    assert lat[0, 1] == 1.0 and lat[0, 3] == 1.0  # left-out vertices on the straight edge


def test_bad_factors_and_clashing_parameters_are_refused():
    with pytest.raises(ValueError, match="refine factor"):
        FineTop(Grid(0, 0, 1, 1, 4, 4, 1, 1, 4), 3)
    with pytest.raises(ParameterError, match=r"from flag --refine = 3: must be 1 \(off\), 2 or 4"):
        merge(("flag --refine", {"refine": 3}))
    with pytest.raises(ParameterError, match=r"from flag --refine = 0: must be 1 \(off\), 2 or 4"):
        merge(("flag --refine", {"refine": 0}))
    with pytest.raises(ParameterError, match=r"refinement needs layeredGround:conserve false \(not true, from file\): "
                                             r"set refine = 1, or change that"):
        merge(("file", {"refine": 2, "conserve": True}))
    with pytest.raises(ParameterError, match=r"refinement needs layeredGround:holes 'opacity' \(not 'topology', "
                                             r"from flag --holes\)"):
        merge(("flag --holes", {"refine": 2, "holes": "topology"}))
    # every clash in one line: sand conserves, refills and settles
    with pytest.raises(ParameterError, match=r"conserve false \(not true, from preset sand\); layeredGround:refill 0 "
                                             r"\(not 0.5, from preset sand\); layeredGround:settleRate 0 \(not 12, "
                                             r"from preset sand\): set refine = 1, or change those"):
        merge(("flag --preset", {"preset": "sand", "refine": 2}))


# --- bakes ----------------------------------------------------------------------------
def _shot(path, *, refine: int, sink: int = 12):
    """A ball pressed in across the seam of a 2 x 2-tile ground (1 m, 64 faces, tile 32): its
    rim stretches two tiles, which refine, and changes the two others, which do not."""
    st = A.new_stage(str(path), up="Z", start=1, end=20, fps=24)
    ground = A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
    author_ground_params(ground.GetPrim(), {"resolution": 64, "tile_size": 32, "layer_count": 6, "displacement_scale": 4.0,
                                            "displacement_max": 8.0, "refine": refine})
    r = 0.125
    A.add_sphere(st, "/World/Ball", r, [(t, (0.16, 0.14, 0.3 + (r / 2 - 0.3) * min(1.0, (t - 1) / sink) ** 2))
                                        for t in range(1, 21)])
    author_collider_api(st.GetPrimAtPath("/World/Ball"))
    st.Save()


@pytest.fixture(scope="module")
def seam_bake(tmp_path_factory):
    d = tmp_path_factory.mktemp("refine")
    _shot(d / "shot.usda", refine=2)
    assert cli.main(["bake", str(d / "shot.usda"), str(d / "out.usdc"), "-qq"]) == 0
    return d / "out.usdc"


@pytest.fixture(scope="module")
def high_rim(tmp_path_factory):
    d = tmp_path_factory.mktemp("high_rim")
    shutil.copy(SAMPLES / "ball_drop_high_rim.usda", d / "s.usda")
    for f in ("1", "4"):
        assert cli.main(["bake", str(d / "s.usda"), str(d / f"r{f}.usdc"), "--refine", f, "-qq"]) == 0
    return d / "r1.usdc", d / "r4.usdc"


def test_a_refined_bake_validates_and_says_which_tiles_refined(seam_bake):
    assert cli.main(["validate", str(seam_bake)]) == 0
    bake = C.open_bake(seam_bake)
    assert bake.version == 6 and bake.param("refine") == 2
    assert [(r, c, f) for r, c, _, f in refined_tiles(bake)] == [(0, 1, 2), (1, 1, 2)]
    assert sorted((r, c) for r, c, _ in bake.tile_specs(0)) == [(0, 0), (0, 1), (1, 0), (1, 1)]


def _seam(stage, tile_a, tile_b, t, axis):
    """The vertices of two tiles on the line where they meet (axis 0: x = const, 1: y = const),
    in their layer's frame, sorted along it."""
    out = []
    for tile in (tile_a, tile_b):
        prim = stage.GetPrimAtPath(tile)
        p = np.asarray(prim.GetAttribute("points").Get(t), float) + prim.GetAttribute("xformOp:translate").Get()
        n = np.asarray(prim.GetAttribute("primvars:normals").Get(t))
        out.append((p, n))
    (pa, na), (pb, nb) = out
    line = pa[:, axis].min() if np.isclose(pa[:, axis].min(), pb[:, axis].max(), atol=1e-6) else pa[:, axis].max()
    sel = [np.isclose(p[:, axis], line, atol=1e-6) for p in (pa, pb)]
    order = [np.argsort(p[s][:, 1 - axis]) for p, s in zip((pa, pb), sel)]
    return [(p[s][o], n[s][o]) for (p, n), s, o in zip(((pa, na), (pb, nb)), sel, order)]


@pytest.mark.parametrize("a, b, axis, count", [((0, 1), (0, 0), 0, 33),   # refined | unrefined: the carving grid's
                                               ((1, 1), (0, 1), 1, 65)])  # refined | refined: every fine vertex
def test_seams_are_the_same_vertices_on_both_sides(seam_bake, a, b, axis, count):
    bake = C.open_bake(seam_bake)
    assert list(seams_agree(bake)) == []
    stage = Usd.Stage.Open(str(seam_bake))
    (pa, na), (pb, nb) = _seam(stage, TILE.format(*a), TILE.format(*b), 20.0, axis)
    assert len(pa) == len(pb) == count  # no T-junction
    assert np.allclose(pa[:, :2], pb[:, :2], rtol=0, atol=1e-6)
    assert np.array_equal(pa[:, 2], pb[:, 2]) and np.array_equal(na, nb)  # heights and normals bit for bit
    assert np.ptp(pb[:, 2]) > 0  # the seam carries the rim: a real test


def test_get_at_every_frame_is_that_frames_mesh(seam_bake):
    stage = Usd.Stage.Open(str(seam_bake))
    layer = stage.GetRootLayer()
    prim = stage.GetPrimAtPath(TILE.format(1, 1))
    points = prim.GetAttribute("points")
    lengths = set()
    for t in range(1, 21):
        pts, counts, idx = (np.asarray(prim.GetAttribute(n).Get(t)) for n in
                            ("points", "faceVertexCounts", "faceVertexIndices"))
        assert idx.max() + 1 == len(pts) == len(prim.GetAttribute("primvars:normals").Get(t)) \
            == len(prim.GetAttribute("primvars:st").Get(t))
        assert counts.sum() == len(idx) and len(prim.GetAttribute("primvars:displayOpacity").Get(t)) == len(counts)
        times = [s for s in layer.ListTimeSamplesForPath(points.GetPath()) if s <= t]
        if times:  # exact: the sample at or before t, never a blend
            assert np.array_equal(pts, np.asarray(layer.QueryTimeSample(points.GetPath(), times[-1])))
        lengths.add(len(pts))
        topo = identify(32, 32, idx)
        assert (topo is not None) == (t >= 13) and (len(pts) == 33 * 33) == (topo is None)
        assert topo is None or (topo.f, topo.sides) == (2, BOTTOM)  # its neighbour below refined too
    assert len(lengths) == 2


def test_the_fine_top_layer_is_the_rules_at_its_vertices_not_the_carving_grids_interpolated(tmp_path):
    from usd_layered_ground.api import read_input  # noqa: F401  (the package, as a bake uses it)
    from usd_layered_ground.baking.baker import BakeRequest, Baker
    from usd_layered_ground.params import ParamSources

    shutil.copy(SAMPLES / "ball_drop_high_rim.usda", tmp_path / "s.usda")
    baker = Baker(BakeRequest(str(tmp_path / "s.usda"), str(tmp_path / "o.usdc"), ParamSources()))
    baker.run()
    state = baker.state
    fine = state.fine.tiles[(1, 1)]
    coarse = upsample(state.displacement[64:129, 64:129], 4)
    assert np.abs(fine - coarse).max() > 0.1 * np.abs(coarse).max()
    # the ball falls at the tile's centre: the fine rules keep the mirror symmetries
    assert np.allclose(fine, fine[::-1], atol=1e-12) and np.allclose(fine, fine[:, ::-1], atol=1e-12)
    assert np.allclose(fine, fine.T, atol=1e-12)


def _rim_angle(path, t: float = 36, tile=TILE.format(1, 1)) -> float:
    """The largest angle, degrees, between the normals of two fan triangles sharing an edge, over
    the tile's rim faces: not carved, every vertex above rest."""
    stage = Usd.Stage.Open(str(path))
    prim = stage.GetPrimAtPath(tile)
    pts = np.asarray(prim.GetAttribute("points").Get(t), float)
    counts, idx, op = (np.asarray(prim.GetAttribute(n).Get(t)) for n in
                       ("faceVertexCounts", "faceVertexIndices", "primvars:displayOpacity"))
    tris = [(p[0], p[k], p[k + 1]) for p, o in zip(np.split(idx, np.cumsum(counts)[:-1]), op)
            if o > 0 and np.all(pts[p, 2] > 0) for k in range(1, len(p) - 1)]
    tris = np.array(tris)
    n = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    n /= np.linalg.norm(n, axis=1)[:, None]
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    key, tid = e[:, 0] * len(pts) + e[:, 1], np.tile(np.arange(len(tris)), 3)
    order = np.argsort(key, kind="stable")
    key, tid = key[order], tid[order]
    same = key[1:] == key[:-1]
    cos = np.clip((n[tid[:-1][same]] * n[tid[1:][same]]).sum(axis=1), -1, 1)
    return float(np.degrees(np.arccos(cos)).max())


def test_refinement_takes_the_blockiness_out_of_a_high_rim_at_a_stated_cost(high_rim):
    off, on = high_rim
    angle_off, angle_on = _rim_angle(off), _rim_angle(on)
    assert angle_off > RIM_ANGLE_OFF and angle_on < RIM_ANGLE_ON, (angle_off, angle_on)
    assert on.stat().st_size < BYTES_RATIO * off.stat().st_size
    assert cli.main(["validate", str(on)]) == 0


def test_refine_off_is_the_bake_of_before(tmp_path):
    from usd_layered_ground.baking.baker import BakeRequest, bake
    from usd_layered_ground.params import ParamSources

    shutil.copy(ROOT / "samples" / "ball_drop.usda", tmp_path / "ball_drop.usda")
    out = tmp_path / "ball_drop.usdc"
    bake(BakeRequest(str(tmp_path / "ball_drop.usda"), str(out),
                     ParamSources(above=[("golden", {**PARAMS, "refine": 1})]), overwrite=True))
    assert diff_files(str(GOLDEN / "ball_drop.usdc"), str(out), rtol=0, atol=0).count == 0
    assert C.open_bake(out).version == 5 and C.open_bake(out).param("refine") is None


def test_readers_read_a_refined_bake_on_the_carving_grid(seam_bake, tmp_path, capsys):
    assert cli.main(["info", str(seam_bake)]) == 0
    assert "refined: 2 top-layer tiles (2x finer" in capsys.readouterr().out
    assert cli.main(["maps", str(seam_bake), "-o", str(tmp_path / "maps"), "--frames", "20:20"]) == 0
    assert cli.main(["preview", str(seam_bake), "--frame", "20", "--slice", "y=0.14", "-o",
                     str(tmp_path / "s.png")]) == 0
    bake = C.open_bake(seam_bake)
    assert bake.tile_points(0, 1, 1, 20).shape == (33, 33, 3) and bake.tile_opacity(0, 1, 1, 20).shape == (32, 32)


def test_a_refined_bake_stopped_and_resumed_is_the_uninterrupted_bake(tmp_path):
    """The fine top layer and the refined tiles' carving-grid normals are in the resume record."""
    import signal

    from usd_layered_ground.baking.baker import BakeRequest, Baker
    from usd_layered_ground.errors import Interrupted
    from usd_layered_ground.params import ParamSources

    _shot(tmp_path / "shot.usda", refine=2, sink=19)  # still sinking at the last frame

    def req(out):
        return BakeRequest(str(tmp_path / "shot.usda"), str(tmp_path / out),
                           ParamSources(above=[("test", {"save_every": 4})]), overwrite=True)

    Baker(req("straight.usdc")).run()
    refined = sorted(t for *_, t, _ in refined_tiles(C.open_bake(tmp_path / "straight.usdc")))
    assert refined == [19.0, 20.0], refined  # one tile refines at frame 19, its neighbour at 20
    for stop in (17, 19):  # before a tile refines; after one, before its neighbour does
        b = Baker(req(f"resumed{stop}.usdc"))
        with pytest.raises(Interrupted):
            b.run(lambda done, total, t: done == stop and b.request_stop(signal.SIGTERM))
        report = Baker(req(f"resumed{stop}.usdc")).run()
        assert report.resumed_at == stop
        d = diff_files(str(tmp_path / "straight.usdc"), str(tmp_path / f"resumed{stop}.usdc"), rtol=0, atol=0)
        assert d.count == 0, "\n".join(d.lines)


def test_edits_of_a_refined_bake(seam_bake, tmp_path, capsys):
    shot = seam_bake.parent / "shot.usda"
    edits = seam_bake.parent / "edits.usda"
    layer = Usd.Stage.CreateNew(str(edits))
    layer.GetRootLayer().subLayerPaths.append("out.usdc")
    layer.GetRootLayer().Save()
    assert cli.main(["bake", str(shot), str(seam_bake), "--edits", str(edits), "-qq"]) == 2
    assert "is a refined bake (refine > 1): --edits cannot re-bake it" in capsys.readouterr().err
    assert cli.main(["bake", str(shot), str(seam_bake), "--edits", str(edits), "--refine", "1", "-qq"]) == 2
    assert "is a refined bake" in capsys.readouterr().err  # whatever the flags: OUT is what counts
    # a DCC that writes a refined tile's values back unchanged edits nothing
    stage = Usd.Stage.Open(str(edits))
    prim = stage.GetPrimAtPath(TILE.format(1, 1))
    pts = prim.GetAttribute("points")
    pts.Set(pts.Get(20), 20)
    stage.GetRootLayer().Save()
    assert cli.main(["edits", str(seam_bake), str(edits)]) == 0
    moved = np.array(pts.Get(20))
    moved[5, 2] += 0.01
    pts.Set(moved, 20)
    stage.GetRootLayer().Save()
    assert cli.main(["edits", str(seam_bake), str(edits)]) == 2
    assert "edits a refined tile at frame 20" in capsys.readouterr().err


def test_validate_names_a_seam_that_disagrees_and_a_mesh_that_is_no_refined_tile(seam_bake, tmp_path):
    from pxr import Sdf, Vt

    from usd_layered_ground.tools.validate import validate_file

    shutil.copy(seam_bake.parent / "shot.usda", tmp_path / "shot.usda")
    problems = {}
    for name, tile, attr in (("heights", (1, 1), "points"), ("mesh", (0, 1), "faceVertexIndices")):
        bad = tmp_path / f"{name}.usdc"
        shutil.copy(seam_bake, bad)
        layer = Sdf.Layer.FindOrOpen(str(bad))
        path = Sdf.Path(TILE.format(*tile)).AppendProperty(attr)
        t = layer.ListTimeSamplesForPath(path)[-1]
        value = np.array(np.asarray(layer.QueryTimeSample(path, t)))
        if attr == "points":
            value[0, 2] += 0.001  # its corner, on the seams with three neighbours
        else:
            value[[0, 1]] = value[[1, 0]]
        layer.SetTimeSample(path, t, (Vt.Vec3fArray if attr == "points" else Vt.IntArray).FromNumpy(value))
        layer.Save()
        problems[name] = (t, validate_file(str(bad)))
    t, got = problems["heights"]
    assert any(f"Tile_001_001> at t={t:g}: on its bottom seam with </LayeredGround/Layer_000/Tile_000_001>, "
               "its heights differ" in p for p in got), got
    t, got = problems["mesh"]
    assert any(f"Tile_000_001.faceVertexIndices> at t={t:g}: faces of" in p and "no refined top-layer tile" in p
               for p in got), got


def test_a_refined_bake_bakes_whole(tmp_path, capsys):
    _shot(tmp_path / "shot.usda", refine=2)
    assert cli.main(["bake", str(tmp_path / "shot.usda"), str(tmp_path / "o.usdc"), "--region", "1/2", "-qq"]) == 2
    assert "--region 1/2: a refined bake (refine 2) bakes whole" in capsys.readouterr().err
    # refused before any Dask cluster starts, naming where refine came from
    assert cli.main(["bake", str(tmp_path / "shot.usda"), str(tmp_path / "o.usdc"), "--workers", "2", "-qq"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--workers 2: a refined bake bakes whole" in err and "refine" in err
    assert not (tmp_path / "o.usdc").exists()
    # an unrefined bake re-baked by a shot that refines: the flag to give is named
    assert cli.main(["bake", str(tmp_path / "shot.usda"), str(tmp_path / "o.usdc"), "--refine", "1", "-qq"]) == 0
    edits = tmp_path / "edits.usda"
    edits.write_text('#usda 1.0\n(\n    subLayers = [@o.usdc@]\n)\n')
    assert cli.main(["bake", str(tmp_path / "shot.usda"), str(tmp_path / "o.usdc"), "--edits", str(edits), "-qq"]) == 2
    assert "was baked with refine 1, but" in capsys.readouterr().err


def test_a_large_grounds_refined_bake_over_its_colliders_reach_is_the_whole_grounds(tmp_path, monkeypatch):
    """Past LARGE_GROUND_CELLS the serial bake's state covers the tiles its colliders reach;
    a refined tile at that window's edge reads the ground past it as at rest, as the whole
    ground's bake does."""
    from usd_layered_ground.baking import plan as regions
    from usd_layered_ground.baking.baker import BakeRequest, Baker
    from usd_layered_ground.params import ParamSources

    st = A.new_stage(str(tmp_path / "corner.usda"), up="Z", start=1, end=12)
    A.add_ground(st, "/World/Ground", size=(8.0, 8.0))
    A.add_sphere(st, "/World/B0", 0.25, [(1, (-2.5, -2.0, 0.5)), (12, (-2.45, -2.0, 0.1))])
    st.Save()

    def req(out):
        return BakeRequest(str(tmp_path / "corner.usda"), str(tmp_path / out), ParamSources(above=[(
            "test", {"cell_size": 0.05, "layer_count": 4, "tile_size": 8, "refine": 2, "displacement_scale": 6.0,
                     "displacement_max": 6.0})]), overwrite=True)

    Baker(req("whole.usdc")).run()
    monkeypatch.setattr(regions, "LARGE_GROUND_CELLS", 1)
    b = Baker(req("reach.usdc"))
    assert b.state.grid.nu * b.state.grid.nv < 0.2 * b.grid.nu * b.grid.nv
    b.run()
    assert len(refined_tiles(C.open_bake(tmp_path / "reach.usdc"))) >= 2
    d = diff_files(str(tmp_path / "whole.usdc"), str(tmp_path / "reach.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)
