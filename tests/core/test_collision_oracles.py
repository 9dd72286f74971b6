"""Carving checked against oracles computed independently of the bake:
analytic spheres, trimesh's inside test, and hand-built paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from pxr import Gf, Usd, UsdGeom

from samples import authoring as A

from ..conftest import carved_faces, face_centres, run_bake, tiles


def _lerp_keys(keys, t):
    """Piecewise-linear interpolation of (time, vec) keys: USD's own rule."""
    times = [k[0] for k in keys]
    if t <= times[0]:
        return np.array(keys[0][1], float)
    for (ta, a), (tb, b) in zip(keys, keys[1:]):
        if ta <= t <= tb:
            u = (t - ta) / (tb - ta)
            return np.array(a, float) + u * (np.array(b, float) - np.array(a, float))
    return np.array(keys[-1][1], float)


def _check_sphere_oracle(out, report, centre_at, radius, layers, *, up, rest):
    """At every frame and layer, carved == faces whose centre was inside at some sample <= t.

    Face centres come from the output's own points, with the up coordinate set to
    the layer's rest height (the top layer is displaced, but collides at rest).
    """
    stage = Usd.Stage.Open(str(out))
    cell = report.grid.cell
    checked = 0
    for k in range(layers):
        for mesh in tiles(stage, k):
            fc = face_centres(mesh)
            fc[:, up] = rest - k * report.grid.spacing
            ever = np.zeros(len(fc), dtype=bool)
            ambiguous = np.zeros(len(fc), dtype=bool)
            for fr in report.frames:
                for ts in fr.sample_times["/World/Ball" if "/World/Ball" in fr.sample_times else next(iter(fr.sample_times))]:
                    d = np.linalg.norm(fc - centre_at(ts), axis=1)
                    ever |= d <= radius
                    ambiguous |= np.abs(d - radius) < 1e-5 * cell
                got = carved_faces(mesh, fr.time)
                bad = (got != ever) & ~ambiguous
                assert not bad.any(), (
                    f"{mesh.GetPath()} at t={fr.time}: {int(bad.sum())} faces differ from the oracle")
                checked += int(ever.sum())
    assert checked > 0, "the oracle carved nothing: the test would prove nothing"


def test_sphere_oracle_y_up_metres(tmp_path):
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Y", start=1, end=12)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
    # ground terms (x, y, height); the ball slides diagonally while sinking
    keys = [(1, (-0.3, 0.1, 0.25)), (6, (0.0, -0.05, 0.05)), (12, (0.25, 0.2, 0.0))]
    A.add_sphere(st, "/World/Ball", 0.15, keys)
    st.Save()
    out = tmp_path / "out.usda"
    report = run_bake(inp, out, cell_size=0.025, layer_count=8, tile_size=16)
    stage_keys = [(t, tuple(A.to_stage(st, *p))) for t, p in keys]
    assert any(len(f.sample_times["/World/Ball"]) > 1 for f in report.frames), "expected sub-steps"
    _check_sphere_oracle(out, report, lambda t: _lerp_keys(stage_keys, t), 0.15, 8, up=1, rest=0.0)


def test_sphere_oracle_z_up_centimetres_animated_rotated_scaled_parent(tmp_path):
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Z", meters_per_unit=0.01, start=1, end=10)
    A.add_ground(st, "/World/Ground", size=(200.0, 200.0), height=5.0)
    rig = UsdGeom.Xform.Define(st, "/World/Rig")
    tr, rot, sc = rig.AddTranslateOp(), rig.AddRotateZOp(), rig.AddScaleOp()
    for t in range(1, 11):
        tr.Set(Gf.Vec3d(-20 + 4 * t, 10.0, 5.0), t)
        rot.Set(9.0 * t, t)
        sc.Set(Gf.Vec3d(1.5), t)
    ball = UsdGeom.Sphere.Define(st, "/World/Rig/Ball")
    ball.CreateRadiusAttr(20.0)
    ball.AddTranslateOp().Set(Gf.Vec3d(30.0, 0.0, -4.0))
    st.Save()

    def centre(t):
        # Oracle of the hierarchy, by hand: world = T(t) R(t) S (local offset).
        a = math.radians(9.0 * t)
        local = np.array([30.0, 0.0, -4.0]) * 1.5
        rotated = np.array([math.cos(a) * local[0] - math.sin(a) * local[1],
                            math.sin(a) * local[0] + math.cos(a) * local[1], local[2]])
        return rotated + np.array([-20 + 4 * t, 10.0, 5.0])

    out = tmp_path / "out.usdc"
    # 4 cm cells, 3 cm layer spacing: given with unit suffixes on a centimetre stage.
    report = run_bake(inp, out, cell_size="4cm", layer_spacing="0.03m", layer_count=10, tile_size=16)
    assert report.grid.du == pytest.approx(4.0) and report.grid.spacing == pytest.approx(3.0)
    _check_sphere_oracle(out, report, centre, 30.0, 10, up=2, rest=5.0)


def _peanut(subdivisions=3):
    """A concave, watertight peanut: an icosphere stretched along x and pinched."""
    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = ico.vertices.copy()
    v[:, 0] *= 2.0
    pinch = 1.0 - 0.55 * np.exp(-(v[:, 0] / 0.6) ** 2)
    v[:, 1:] *= pinch[:, None]
    return trimesh.Trimesh(v * 0.2, ico.faces, process=False)


def test_static_concave_mesh_matches_trimesh_contains(tmp_path):
    pea = _peanut()
    assert pea.is_watertight and not pea.is_convex
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Z", start=1, end=2)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
    mesh = A.add_mesh(st, "/World/Peanut", pea.vertices, pea.faces)
    UsdGeom.Xformable(mesh).AddTranslateOp().Set(Gf.Vec3d(0.05, -0.02, 0.0))
    st.Save()
    out = tmp_path / "out.usda"
    # No --collider: a static mesh reaching into the ground must be detected.
    report = run_bake(inp, out, cell_size=0.02, layer_count=6, layer_spacing=0.02, tile_size=32)
    assert report.colliders == ["/World/Peanut"]
    cell = report.grid.cell
    stage = Usd.Stage.Open(str(out))
    moved = trimesh.Trimesh(pea.vertices + [0.05, -0.02, 0.0], pea.faces, process=False)
    deep_in = deep_out = 0
    for k in range(6):
        for m in tiles(stage, k):
            fc = face_centres(m)
            fc[:, 2] = -k * report.grid.spacing  # rest height: the top layer is displaced
            near = np.all(np.abs(fc[:, :2]) < 0.5, axis=1) & (np.abs(fc[:, 0]) < 0.5)
            inside = moved.contains(fc)
            _, dist, _ = trimesh.proximity.closest_point(moved, fc)
            got = carved_faces(m, 1.0)
            must = inside & (dist > 0.5 * cell)
            must_not = ~inside & (dist > 0.5 * cell)
            assert np.all(got[must]), f"{m.GetPath()}: faces deep inside the mesh not carved"
            assert not np.any(got[must_not & near]), f"{m.GetPath()}: faces outside carved"
            deep_in += int(must.sum())
            deep_out += int(must_not.sum())
    assert deep_in > 50 and deep_out > 50


def test_fast_ball_leaves_no_gaps(tmp_path):
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Z", start=1, end=4)
    A.add_ground(st, "/World/Ground", size=(4.0, 1.0))
    # 0.02 cells; the ball crosses 1.2 m = 60 cells per frame, centred at layer 3's depth.
    keys = [(1, (-1.8, 0.0, -0.06)), (4, (1.8, 0.0, -0.06))]
    A.add_sphere(st, "/World/Ball", 0.05, keys)
    st.Save()
    out = tmp_path / "out.usdc"
    report = run_bake(inp, out, cell_size=0.02, layer_count=6, layer_spacing=0.02, tile_size=64)
    assert max(len(f.sample_times["/World/Ball"]) for f in report.frames) >= 60 / 0.5 / 2
    stage = Usd.Stage.Open(str(out))
    # Along the row through the path, layer 3 (h = -0.06) is carved end to end.
    carved_x = []
    for m in tiles(stage, 3):
        fc = face_centres(m)
        fc[:, 2] = -3 * report.grid.spacing
        row = np.abs(fc[:, 1] - 0.01) < 1e-6
        got = carved_faces(m, 4.0)
        carved_x += fc[row & got, 0].tolist()
    xs = np.sort(np.array(carved_x))
    assert xs.min() < -1.75 and xs.max() > 1.75
    assert np.max(np.diff(xs)) <= 2 * 0.02 + 1e-9, "gap of more than one cell in the tunnel"


def test_deforming_mesh_carves_where_its_points_are(tmp_path):
    box = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Z", start=1, end=5)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
    by_time = {t: box.vertices + [-0.3 + 0.15 * (t - 1), 0.0, 0.02 - 0.02 * t] for t in range(1, 6)}
    A.add_mesh(st, "/World/Blob", box.vertices, box.faces, points_by_time=by_time)
    st.Save()
    out = tmp_path / "out.usda"
    report = run_bake(inp, out, cell_size=0.025, layer_count=4, layer_spacing=0.025, tile_size=16)
    stage = Usd.Stage.Open(str(out))
    for k in range(4):
        for m in tiles(stage, k):
            fc = face_centres(m)
            fc[:, 2] = -k * report.grid.spacing
            ever = np.zeros(len(fc), dtype=bool)
            for fr in report.frames:
                for ts in fr.sample_times["/World/Blob"]:
                    # points interpolate linearly between samples, as USD does
                    a, b = math.floor(ts), math.ceil(ts)
                    u = ts - a
                    v = by_time[a] * (1 - u) + by_time[b] * u if a != b else by_time[a]
                    lo, hi = v.min(0), v.max(0)
                    inside = np.all((fc >= lo - 1e-9) & (fc <= hi + 1e-9), axis=1)
                    edge = np.any(np.isclose(fc, lo, atol=1e-7) | np.isclose(fc, hi, atol=1e-7), axis=1)
                    ever |= inside & ~edge
                got = carved_faces(m, fr.time)
                assert np.all(got[ever]), f"{m.GetPath()} t={fr.time}: box interior not carved"
    assert sum(f.carved_faces_new for f in report.frames[1:]) > 0, "the moving mesh carved nothing new"


def test_deforming_concave_mesh_matches_trimesh_contains(tmp_path):
    """Deforming meshes take the scanline path: checked against trimesh frame by frame."""
    pea = _peanut()
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Z", start=1, end=3)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
    frames = {t: pea.vertices * [1.0, 1.0 + 0.03 * t, 1.0] + [0.004 * t, 0.0, 0.01 - 0.004 * t] for t in (1, 2, 3)}
    A.add_mesh(st, "/World/Peanut", pea.vertices, pea.faces, points_by_time=frames)
    st.Save()
    out = tmp_path / "out.usda"
    report = run_bake(inp, out, cell_size=0.02, layer_count=6, layer_spacing=0.02, tile_size=32)
    assert all(len(f.sample_times["/World/Peanut"]) == 1 for f in report.frames), "slow enough: no sub-steps"
    stage = Usd.Stage.Open(str(out))
    cell = report.grid.cell
    checked = 0
    for k in range(6):
        for m in tiles(stage, k):
            fc = face_centres(m)
            fc[:, 2] = -k * report.grid.spacing
            ever = np.zeros(len(fc), dtype=bool)
            never = np.ones(len(fc), dtype=bool)
            for t in (1, 2, 3):
                moved = trimesh.Trimesh(frames[t], pea.faces, process=False)
                inside = moved.contains(fc)
                _, dist, _ = trimesh.proximity.closest_point(moved, fc)
                sure = dist > 0.5 * cell
                ever |= inside & sure
                never &= ~inside & sure
                got = carved_faces(m, float(t))
                assert np.all(got[ever]), f"{m.GetPath()} t={t}: faces inside the mesh not carved"
                assert not np.any(got[never]), f"{m.GetPath()} t={t}: faces outside the mesh carved"
                checked += int((inside & sure).sum())
    assert checked > 100


def test_mesh_rim_normals_face_the_mesh(tmp_path):
    """A mesh's rim normal is minus its nearest triangle's normal: on a fine
    icosphere, within a facet of minus the sphere's own normal."""
    from ..conftest import read_layer
    from usd_layered_ground.core.rim import rim_vertices_stack

    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.15)
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Z", start=1, end=2)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
    A.add_mesh(st, "/World/Ball", ball.vertices, ball.faces)
    st.Save()
    out = tmp_path / "out.usda"
    report = run_bake(inp, out, cell_size=0.02, layer_count=6, layer_spacing=0.02, tile_size=16)
    g = report.grid
    stage = Usd.Stage.Open(str(out))
    for k in (2, 4):
        _, carved, n = read_layer(stage, k, 2.0)
        jj, ii = np.nonzero(rim_vertices_stack(carved[None])[0])
        p = np.stack([g.vertex_x[ii], g.vertex_y[jj], np.full(len(ii), -k * g.spacing)], axis=1)
        expect = -p / np.linalg.norm(p, axis=1, keepdims=True)
        assert len(jj) > 10
        assert np.all(np.einsum("ij,ij->i", n[jj, ii], expect) > 0.98), f"layer {k}"
