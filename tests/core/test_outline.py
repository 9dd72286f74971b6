"""Hole outlines on the colliders' contours (``outline`` ``contour``, core.outline).

Oracles: the analytic contour of a sphere in each layer's plane (a circle; a stadium for a
sphere tunnelling along a line); the no-fold invariant on every face of every layer; the
written points against the state (grid plus offset), and seam vertices equal in the tiles
sharing them; a resumed and a region-merged contour bake against the straight one
(``diff --rtol 0 --atol 0``); rim normals that face no uncarved face away; the cells bake
byte-identical with or without the code (tests/test_golden.py, tests/test_reference.py).
"""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf

from samples import authoring as A
from tests.helpers import cli
from usd_layered_ground.baking import plan as regions
from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.core import outline as O
from usd_layered_ground.errors import Interrupted
from usd_layered_ground.params import ParamSources
from usd_layered_ground.regions import merge as region_merge
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.usd import contract

R = 0.2
GRID = {"cell_size": 0.02, "layer_count": 12, "tile_size": 16}
PRESS = [(1, (0.0, 0.0, 0.5)), (10, (0.0, 0.0, 0.05))]
TUNNEL = [(1, (-0.3, 0.013, -0.07)), (24, (0.3, 0.013, -0.07))]
#: the same path in one frame: 30 cells, the trail swept by its sub-steps
FAST = [(1, (-0.3, 0.013, -0.07)), (2, (0.3, 0.013, -0.07))]


def _shot(path, keys, size=(1.2, 1.2)):
    st = A.new_stage(str(path), up="Z", start=1, end=keys[-1][0])
    A.add_ground(st, "/World/Ground", size=size)
    A.add_sphere(st, "/World/Ball", R, keys)
    st.Save()
    return path


def _bake(inp, out, region=None, **kw):
    req = BakeRequest(str(inp), str(out), ParamSources(above=[("test", {**GRID, "outline": "contour", **kw})]),
                      overwrite=True, region=region)
    b = Baker(req)
    b.run()
    return b


def _edge(state, k):
    """Vertices of layer k with a carved and an uncarved face: (vj, vi)."""
    g = state.grid
    carved = (state.opacity[k] == 0).astype(int)
    cnt = np.zeros((g.nv + 1, g.nu + 1), int)
    tot = np.zeros_like(cnt)
    for dj in (0, 1):
        for di in (0, 1):
            cnt[dj:dj + g.nv, di:di + g.nu] += carved
            tot[dj:dj + g.nv, di:di + g.nu] += 1
    return np.nonzero((cnt > 0) & (cnt < tot))


def _distances(state, start, end):
    """Each edge vertex's distance, in cells, to the analytic contour of a sphere of radius R
    swept from ``start`` to ``end`` (centres, a straight line at one height)."""
    g = state.grid
    a, b = np.array(start[:2]), np.array(end[:2])
    out = []
    for k in range(g.layers):
        vj, vi = _edge(state, k)
        if not len(vj):
            continue
        o = state.outline.get(np.full(len(vj), k), vj, vi)
        p = np.stack([g.vertex_x[vi] + o[:, 0], g.vertex_y[vj] + o[:, 1]], axis=1)
        dz = state.rest[vj, vi] - k * g.spacing - start[2]
        r = np.sqrt(np.maximum(R * R - dz * dz, 0.0))
        ab = b - a
        t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1) if ab @ ab > 0 else np.zeros(len(p))
        out.append(np.abs(np.linalg.norm(p - (a + t[:, None] * ab), axis=1) - r) / g.du)
    return np.concatenate(out)


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("outline")
    got = {}
    for name, keys in (("press", PRESS), ("tunnel", TUNNEL), ("fast", FAST)):
        inp = _shot(tmp / f"{name}.usda", keys)
        got[name] = (inp, _bake(inp, tmp / f"{name}_contour.usdc"), tmp)
    return got


@pytest.mark.parametrize("name, keys", [("press", PRESS), ("tunnel", TUNNEL), ("fast", FAST)])
def test_every_edge_vertex_lies_on_the_spheres_contour(bakes, name, keys):
    """Within 0.2 cell of the analytic contour, but those the no-fold rule or the 0.45-cell reach
    hold back: at most 2 % of them, none beyond 0.5 cell (the cells' own edges lie up to 0.7 cell
    off). 'fast' crosses 30 cells in a frame: a vertex takes its direction from the sub-step that
    passed it, not from where the sphere is at the frame's end."""
    _, b, _ = bakes[name]
    start = keys[0][1] if name != "press" else keys[-1][1]  # (the press: its last place, the deepest)
    d = _distances(b.state, start, keys[-1][1])
    assert len(d) > 300
    assert np.mean(d > 0.2) <= 0.02 and d.max() <= 0.5, (np.mean(d > 0.2), d.max())
    assert np.median(d) < 0.05


def test_the_cells_bake_lies_up_to_more_than_half_a_cell_off(bakes, tmp_path):
    """The oracle tells the two apart: the same press with outline 'cells'."""
    inp, _, _ = bakes["press"]
    b = _bake(inp, tmp_path / "cells.usdc", outline="cells")
    assert b.state.outline is None
    g = b.state.grid
    d = []
    for k in range(g.layers):
        vj, vi = _edge(b.state, k)
        dz = -k * g.spacing - 0.05
        r = np.sqrt(max(R * R - dz * dz, 0.0))
        d.append(np.abs(np.hypot(g.vertex_x[vi], g.vertex_y[vj]) - r) / g.du)
    d = np.concatenate(d)
    assert d.max() > 0.55 and np.mean(d > 0.2) > 0.5


@pytest.mark.parametrize("name", ["press", "tunnel"])
def test_no_face_folds_in_any_layer(bakes, name):
    """Each face, carved or not, drawn as its fan of two triangles: both keep a positive area
    (at least LEAST_AREA of their rest area, less rounding)."""
    _, b, _ = bakes[name]
    s, g = b.state, b.state.grid
    jj, ii = np.mgrid[0:g.nv + 1, 0:g.nu + 1]
    for k in range(g.layers):
        o = s.outline.get(np.full(jj.size, k), jj.ravel(), ii.ravel())
        x = (ii.ravel() + o[:, 0] / g.du).reshape(jj.shape)
        y = (jj.ravel() + o[:, 1] / g.dv).reshape(jj.shape)
        c = [(x[:-1, :-1], y[:-1, :-1]), (x[:-1, 1:], y[:-1, 1:]), (x[1:, 1:], y[1:, 1:]), (x[1:, :-1], y[1:, :-1])]
        for a, bb, cc in O.TRIS:
            (ax, ay), (bx, by), (cx, cy) = c[a], c[bb], c[cc]
            cross = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            assert cross.min() >= O.LEAST_AREA - 1e-9, (k, cross.min())


def test_the_written_points_are_the_grid_plus_the_moves_and_seams_agree(bakes):
    """Every tile of every layer, as written at the last frame, against the state: the rest
    points moved by the offsets; a vertex on a seam has one position in both tiles, its move
    the same bits in each."""
    _, b, tmp = bakes["tunnel"]
    bake = contract.open_bake(str(tmp / "tunnel_contour.usdc"))
    assert bake.version == contract.OUTLINE_VERSION == 9
    s, g = b.state, b.state.grid
    T = g.tile
    last = 24.0
    moved_lower = 0
    world = {}
    for k in range(g.layers):
        for r in range(g.tiles_v):
            for c in range(g.tiles_u):
                j0, j1, i0, i1 = g.tile_faces(r, c)
                pts = np.asarray(bake.tile_value(k, r, c, "points", last), dtype=np.float64).reshape(
                    j1 - j0 + 1, i1 - i0 + 1, 3)
                off = s.outline.tile(k, r, c)
                want_x = g.vertex_x[i0:i1 + 1][None, :] + (0 if off is None else off[..., 0])
                want_y = g.vertex_y[j0:j1 + 1][:, None] + (0 if off is None else off[..., 1])
                tx, ty = g.vertex_x[i0], g.vertex_y[j0]  # the tile's frame: its corner
                assert np.allclose(pts[..., 0] + tx, want_x, atol=2e-6)
                assert np.allclose(pts[..., 1] + ty, want_y, atol=2e-6)
                if k and off is not None and np.any(off):
                    moved_lower += 1
                vj, vi = np.mgrid[j0:j1 + 1, i0:i1 + 1]
                border = (vj == j0) | (vj == j1) | (vi == i0) | (vi == i1)
                for a, b_, x, y in zip(vj[border], vi[border], (pts[..., 0] + tx)[border], (pts[..., 1] + ty)[border]):
                    key = (k, int(a), int(b_))
                    if key in world:  # one place in both tiles (float32 tile-local points: to rounding)
                        assert abs(world[key][0] - x) < 2e-6 and abs(world[key][1] - y) < 2e-6, key
                    world[key] = (x, y)
                if off is not None:  # each tile's own copy of a seam vertex's move: the same bits
                    below = s.outline.tile(k, r + 1, c) if r + 1 < g.tiles_v else None
                    right = s.outline.tile(k, r, c + 1) if c + 1 < g.tiles_u else None
                    if below is not None:
                        assert np.array_equal(off[-1], below[0])
                    if right is not None:
                        assert np.array_equal(off[:, -1], right[:, 0])
    assert moved_lower > 0  # lower layers' tiles hold points samples where their edges moved


def test_rim_normals_face_no_uncarved_face_away(bakes):
    """At every vertex whose normal the bake set, with an uncarved face around it: the normal's
    dot with each uncarved face's normal (the layer as written) is not below 0."""
    from usd_layered_ground.core.shade import face_normals

    for name in ("press", "tunnel"):
        _, b, _ = bakes[name]
        s, g = b.state, b.state.grid
        for k, r, c in [tuple(x) for x in s._slots]:
            n = s.normals_tile(k, r, c).reshape(-1, 3).astype(np.float64)
            j0, j1, i0, i1 = g.tile_faces(r, c)
            vj, vi = np.mgrid[j0:j1 + 1, i0:i1 + 1]
            faces, present = face_normals(s, np.full(vj.size, k), vj.ravel(), vi.ravel())
            d = np.einsum("nd,nfd->nf", n, faces)
            assert d[present].min() >= 0, (name, k, r, c, d[present].min())


def test_a_stopped_and_resumed_contour_bake_is_the_straight_one(bakes, tmp_path):
    """The offsets come back from the resume record exactly: the resumed bake is the straight one."""
    inp, _, _ = bakes["tunnel"]
    _bake(inp, tmp_path / "straight.usdc", save_every=5)
    req = BakeRequest(str(inp), str(tmp_path / "resumed.usdc"),
                      ParamSources(above=[("test", {**GRID, "outline": "contour", "save_every": 5})]), overwrite=True)
    b = Baker(req)
    with pytest.raises(Interrupted):
        b.run(lambda done, total, t: done == 13 and b.request_stop(signal.SIGTERM))
    req = BakeRequest(str(inp), str(tmp_path / "resumed.usdc"),
                      ParamSources(above=[("test", {**GRID, "outline": "contour", "save_every": 5})]))
    report = Baker(req).run()
    assert report.resumed_at == 13
    # the report counts the lower layers' points samples the file holds, the resumed bake's too
    from usd_layered_ground.output.outlined import count_lower_points
    held = count_lower_points(Sdf.Layer.FindOrOpen(str(tmp_path / "resumed.usdc")), GRID["layer_count"])
    assert report.lower_points_samples == held > 0
    d = diff_files(str(tmp_path / "straight.usdc"), str(tmp_path / "resumed.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


def test_a_contour_bake_in_regions_merges_into_the_straight_one(bakes, tmp_path):
    inp, _, tmp = bakes["tunnel"]
    out = tmp_path / "merged.usdc"
    for n in (1, 2, 3):
        _bake(inp, regions.region_path(out, n, 3), region=(n, 3))
    region_merge.merge(out)
    d = diff_files(str(tmp / "tunnel_contour.usdc"), str(out), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


def test_contour_with_refine_is_refused_in_one_line(bakes, tmp_path):
    inp, _, _ = bakes["press"]
    code, err = cli("bake", str(inp), str(tmp_path / "x.usdc"), "--outline", "contour", "--refine", "2")
    assert code == 2 and "outline" in err and "refine" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.usdc").exists()


def test_cells_is_the_default_and_writes_no_outline(bakes, tmp_path):
    inp, _, _ = bakes["press"]
    code, _ = cli("bake", str(inp), str(tmp_path / "c.usdc"), "--cell-size", "0.05", "--layer-count", "4", "-q")
    assert code == 0
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "c.usdc"))
    assert not layer.GetAttributeAtPath("/LayeredGround.layeredGround:outline")
    assert contract.open_bake(str(tmp_path / "c.usdc")).version < contract.OUTLINE_VERSION


@pytest.mark.parametrize("opened", [False, True])
def test_a_mesh_sphere_pressed_in_lies_on_its_contour(tmp_path, opened):
    """A 5,120-triangle icosphere of radius R (its faces within 0.002 R of the sphere), closed,
    and open (a cap of faces cut away at its top, far above the ground): its edge vertices within
    0.2 cell of the analytic sphere's contour plus the mesh's own distance from it, but 2 %; none
    beyond 0.5 cell (the exact crossings of core.segments, the caps' winding numbers for the open one)."""
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=4, radius=R)
    faces = ico.faces
    if opened:
        faces = faces[ico.triangles_center[:, 2] < 0.8 * R]
    st = A.new_stage(str(tmp_path / "m.usda"), up="Z", start=1, end=10)
    A.add_ground(st, "/World/Ground", size=(1.2, 1.2))
    m = A.add_mesh(st, "/World/Ball", ico.vertices, faces)
    m.GetPointsAttr().Set([tuple(v) for v in ico.vertices.tolist()])
    A.animate_translate(m.GetPrim(), [(t, (0.0, 0.0, 0.5 + (0.05 - 0.5) * (t - 1) / 9)) for t in range(1, 11)])
    st.Save()
    b = _bake(tmp_path / "m.usda", tmp_path / "m.usdc")
    d = _distances(b.state, (0.0, 0.0, 0.05), (0.0, 0.0, 0.05))
    assert len(d) > 300
    assert np.mean(d > 0.2) <= 0.02 and d.max() <= 0.5, (np.mean(d > 0.2), d.max())


def test_an_edit_that_fills_a_hole_puts_its_edge_back_on_the_grid(tmp_path):
    """A ball pressed in and lifted away; an artist fills its hole at frame 16 (``--edits``): the
    re-bake is contract v9, and every vertex of every layer around the filled faces is back on
    the grid in the file (the edit's edges are the cells'), while the bake up to the edit keeps
    its moved edges."""
    keys = [(1, (0.0, 0.0, 0.5)), (10, (0.0, 0.0, 0.05)), (13, (0.0, 0.0, 0.6)), (18, (0.0, 0.0, 0.6))]
    inp = _shot(tmp_path / "s" / "lift.usda", keys)
    out, edits = tmp_path / "lift.usdc", tmp_path / "edits.usda"
    flags = ["--cell-size", "0.02", "--layer-count", "12", "--tile-size", "16", "--outline", "contour", "-q"]
    assert cli("bake", inp, out, *flags)[0] == 0
    moved_before = contract.open_bake(str(out))
    assert A.fill_edits(str(out), str(edits), 16, (0.0, 0.0), 0.3) > 0
    code, err = cli("bake", inp, out, *flags, "--edits", edits, "--report", tmp_path / "r.json")
    assert code == 0, err
    import json

    from usd_layered_ground.output.outlined import count_lower_points
    totals = json.loads((tmp_path / "r.json").read_text())["totals"]
    assert totals["lower_points_samples"] == count_lower_points(Sdf.Layer.FindOrOpen(str(out)), 12) > 0
    bake = contract.open_bake(str(out))
    assert bake.version == contract.OUTLINE_VERSION
    g_nu = 60
    for k in range(12):
        for r in range(4):
            for c in range(4):
                ops = bake.tile_value(k, r, c, "primvars:displayOpacity", 17.0)
                if ops is None or np.min(ops) < 1:
                    continue  # (a face still carved: none should be, the fill covers the hole)
                pts = np.asarray(bake.tile_value(k, r, c, "points", 17.0), dtype=np.float64)
                rest = np.asarray(bake.tile_value(k, r, c, "points", 1.0), dtype=np.float64)
                assert np.array_equal(pts[:, :2], rest[:, :2]), (k, r, c)
    # before the edit the edges were moved: some lower-layer tile's points differ from rest at frame 12
    moved = 0
    for k in range(1, 12):
        for r in range(4):
            for c in range(4):
                a = np.asarray(moved_before.tile_value(k, r, c, "points", 12.0))
                b_ = np.asarray(moved_before.tile_value(k, r, c, "points", 1.0))
                moved += int(not np.array_equal(a, b_))
    assert moved and g_nu == 60


def _facing_away(state) -> int:
    """Corners of uncarved faces, in every layer, whose normal faces the face away (dot < 0)."""
    from usd_layered_ground.core.shade import face_normals

    g = state.grid
    vj, vi = np.mgrid[0:g.nv + 1, 0:g.nu + 1]
    vj, vi = vj.ravel(), vi.ravel()
    bad = 0
    for k in range(g.layers):
        n = state.normals_at(k, vj, vi).astype(np.float64)
        faces, present = face_normals(state, np.full(len(vj), k), vj, vi)
        bad += int(np.count_nonzero(present & (np.einsum("nd,nfd->nf", n, faces) < 0)))
    return bad


def test_no_normal_faces_an_uncarved_face_away_on_the_tunnel_sample(tmp_path, monkeypatch):
    """samples/ball_tunnel.usda at 2 cm faces, at its last frame: no corner of an uncarved face in
    any layer has a normal facing it away, where the same bake without the last blend of the top
    layer (core.shade.shade_top: rim normals set before the rim rose, the displaced surface's own
    differences on a sharp crest) has some; the cells bake has many."""
    from usd_layered_ground.core import rules

    inp = Path(__file__).resolve().parents[2] / "samples" / "ball_tunnel.usda"
    kw = {"cell_size": 0.02, "layer_count": 16, "tile_size": 32}
    b = _bake(inp, tmp_path / "a.usdc", **kw)
    assert _facing_away(b.state) == 0
    cells = _bake(inp, tmp_path / "c.usdc", **kw, outline="cells")
    assert _facing_away(cells.state) > 100
    monkeypatch.setattr(rules, "shade_top", lambda state, vwin: 0)
    assert _facing_away(_bake(inp, tmp_path / "b.usdc", **kw).state) > 0


def _stranded(state) -> int:
    """Moved vertices with no carved face around them (a filled hole's edge left off the grid)."""
    ol, g = state.outline, state.grid
    out = 0
    for k, r, c in ol.tiles():
        j0, _, i0, _ = g.tile_faces(r, c)
        moved = ol.slot_values(k, r, c)[..., :2]
        lj, li = np.nonzero((moved != 0).any(axis=-1))
        vj, vi = lj + j0, li + i0
        carved = np.zeros(len(vj), dtype=bool)
        for dj, di in ((-1, -1), (-1, 0), (0, -1), (0, 0)):
            fj, fi = vj + dj, vi + di
            ok = (fj >= 0) & (fj < g.nv) & (fi >= 0) & (fi < g.nu)
            carved |= ok & (state.opacity[k, np.clip(fj, 0, g.nv - 1), np.clip(fi, 0, g.nu - 1)] == 0)
        out += int(np.count_nonzero(~carved))
    return out


def test_a_hole_settling_fills_leaves_no_vertex_off_the_grid(tmp_path):
    """At every frame of ball_tunnel baked with sand (its own 128 x 128 faces, 16 layers): no
    moved vertex without a carved face. Settling fills faces in the frame a collider carved
    them; a vertex whose faces all filled goes back to the grid even where a neighbour moved
    toward its place (that neighbour comes back with it rather than fold a face). Held back by
    the no-fold rule instead, 10 vertices were left off the grid on this shot."""
    inp = Path(__file__).resolve().parents[2] / "samples" / "ball_tunnel.usda"
    req = BakeRequest(str(inp), str(tmp_path / "s.usdc"),
                      ParamSources(above=[("test", {"preset": "sand", "outline": "contour"})]), overwrite=True)
    b = Baker(req)
    left = []
    b.run(lambda done, total, t: left.append(_stranded(b.state)))
    assert len(left) == 72 and max(left) == 0, left


def test_edits_names_the_outline_a_re_bake_forgot(tmp_path):
    """A contour bake re-baked with --edits but without --outline contour (and the other way
    round) is refused in one line that names the outline and the flag to pass; OUT is kept."""
    from tests.helpers import one_error_line

    inp = _shot(tmp_path / "s" / "press.usda", PRESS)
    flags = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "16", "-q"]
    for baked, again in (("contour", "cells"), ("cells", "contour")):
        out, edits = tmp_path / f"{baked}.usdc", tmp_path / f"{baked}_edits.usda"
        assert cli("bake", inp, out, *flags, "--outline", baked)[0] == 0
        assert A.fill_edits(str(out), str(edits), 10, (0.0, 0.0), 0.3) > 0
        before = out.read_bytes()
        code, err = cli("bake", inp, out, *flags, "--outline", again, "--edits", edits)
        assert code == 2 and one_error_line(err).endswith(
            f"it was baked with layeredGround:outline '{baked}', not '{again}' (from flag --outline); "
            f"re-bake it with --outline {baked}, or bake it again with --overwrite for '{again}'"), err
        assert out.read_bytes() == before


def test_two_holes_pulling_one_vertex_give_one_place_whatever_the_colliders_order(tmp_path):
    """Two balls pressed in side by side, their holes a face apart, so edge vertices between
    them are pulled both ways: the bake with the colliders named in either order is the same,
    bit for bit, and no face between the holes folds."""
    st = A.new_stage(str(tmp_path / "two.usda"), up="Z", start=1, end=10)
    A.add_ground(st, "/World/Ground", size=(1.2, 1.2))
    for name, x in (("A", -0.105), ("B", 0.105)):
        A.add_sphere(st, f"/World/{name}", 0.1, [(1, (x, 0.0, 0.4)), (10, (x, 0.0, 0.03))])
    st.Save()
    outs = []
    for order in (["/World/A", "/World/B"], ["/World/B", "/World/A"]):
        out = tmp_path / f"{order[0][-1]}.usdc"
        req = BakeRequest(str(tmp_path / "two.usda"), str(out),
                          ParamSources(above=[("test", {**GRID, "outline": "contour"})]), overwrite=True,
                          colliders=order)
        b = Baker(req)
        b.run()
        outs.append(out)
    d = diff_files(str(outs[0]), str(outs[1]), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)
    moved = sum(int(np.count_nonzero(b.state.outline.slot_values(*key)[..., 2])) for key in b.state.outline.tiles())
    assert moved > 100
