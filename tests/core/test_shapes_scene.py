"""Implicit gprims, open meshes, non-flat grounds and the embree backend, in bakes."""

from __future__ import annotations

import builtins
import warnings

import numpy as np
import pytest
import trimesh
from pxr import Gf, Usd, UsdGeom

from usd_layered_ground.core import shapes
from usd_layered_ground.errors import BakeError
from samples import authoring as A

from ..conftest import carved_faces, face_centres, read_layer, run_bake, tiles


def _inside(kind, p, r=0.12, h=0.2, size=0.2, axis=0):
    """Analytic inside tests written out by hand, in the prim's local frame."""
    if kind == "Cube":
        return np.all(np.abs(p) <= size / 2, axis=1)
    a = p[:, axis]
    rad = np.linalg.norm(np.delete(p, axis, axis=1), axis=1)
    if kind == "Cylinder":
        return (np.abs(a) <= h / 2) & (rad <= r)
    spine = np.clip(a, -h / 2, h / 2)  # Capsule: within r of its spine
    return rad ** 2 + (a - spine) ** 2 <= r * r


@pytest.mark.parametrize("kind,axis", [("Cube", "X"), ("Cylinder", "X"), ("Cylinder", "Z"),
                                       ("Capsule", "Y"), ("Capsule", "Z")])
def test_implicit_gprims_carve_exactly(tmp_path, kind, axis):
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=2)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
    g = getattr(UsdGeom, kind).Define(st, "/World/Shape")
    if kind == "Cube":
        g.CreateSizeAttr(0.2)
    else:
        g.CreateRadiusAttr(0.12)
        g.CreateHeightAttr(0.2)
        g.CreateAxisAttr(axis)
    xf = UsdGeom.Xformable(g)
    xf.AddTranslateOp().Set(Gf.Vec3d(0.03, -0.02, 0.01))
    xf.AddRotateZOp().Set(30.0)
    st.Save()
    out = tmp_path / "out.usda"
    report = run_bake(inp, out, cell_size=0.02, layer_count=8, layer_spacing=0.02, tile_size=16)
    assert report.colliders == ["/World/Shape"], "a static gprim pressed in is a collider"
    stage = Usd.Stage.Open(str(out))
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    total = 0
    for k in range(8):
        for m in tiles(stage, k):
            fc = face_centres(m)
            fc[:, 2] = -k * 0.02
            q = fc - [0.03, -0.02, 0.01]
            local = np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1], q[:, 2]], axis=1)
            expect = _inside(kind, local, axis="XYZ".index(axis))
            assert np.array_equal(carved_faces(m, 2.0), expect), f"{m.GetPath()}"
            total += int(expect.sum())
    assert total > 30


def test_open_mesh_warns_and_falls_back_to_winding_numbers(tmp_path):
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.15)
    keep = ball.triangles_center[:, 2] < 0.13  # cut a cap off the top: an open shell
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=2)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
    A.add_mesh(st, "/World/Bowl", ball.vertices, ball.faces[keep])
    st.Save()
    out = tmp_path / "out.usda"
    with pytest.warns(UserWarning, match=r"</World/Bowl> is not a closed"):
        report = run_bake(inp, out, cell_size=0.02, layer_count=6, layer_spacing=0.02, tile_size=16)
    stage = Usd.Stage.Open(str(out))
    wrong = total = 0
    for k in range(6):
        for m in tiles(stage, k):
            fc = face_centres(m)
            fc[:, 2] = -k * 0.02
            d = np.linalg.norm(fc, axis=1)
            got = carved_faces(m, 2.0)
            clear = np.abs(d - 0.15) > 0.02  # away from the surface and the hole's rim
            wrong += int((got != (d < 0.15))[clear].sum())
            total += int((d < 0.15).sum())
    assert total > 100 and wrong == 0
    assert report.frames[0].carved_faces_new > 0


def test_missing_embree_fails_loudly(monkeypatch):
    real_import = builtins.__import__

    def fake(name, *args, **kwargs):
        if name.startswith("embreex"):
            raise ImportError("no module named embreex")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(BakeError, match="pip install embreex"):
        shapes.require_embree()


def test_non_flat_ground_gives_every_layer_its_rest_surface(tmp_path):
    bump = lambda x, y: 0.1 * np.exp(-((x - 0.2) ** 2 + y ** 2) / 0.05)  # noqa: E731
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=3)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0), divisions=40, heights=bump)
    A.add_sphere(st, "/World/Ball", 0.1, [(1, (-0.2, 0.0, 0.2)), (3, (-0.2, 0.0, 0.04))])
    st.Save()
    out = tmp_path / "out.usda"
    report = run_bake(inp, out, ground="/World/Ground", cell_size=0.025, layer_count=4, layer_spacing=0.02, tile_size=16)
    g = report.grid
    stage = Usd.Stage.Open(str(out))
    X, Y = np.meshgrid(g.vertex_x, g.vertex_y)
    expect = bump(X, Y)
    h3, _, n3 = read_layer(stage, 3, 3.0)
    # the ground mesh is piecewise linear over 40 quads: sampled within its own chord error
    assert np.allclose(h3 + 3 * 0.02, expect, atol=2e-3)
    slope = n3[..., 0] > 0.05  # right of the top the ground falls away: normals lean to +x
    assert slope[(X > 0.25) & (X < 0.4) & (np.abs(Y) < 0.05)].all()
    h0, carved, _ = read_layer(stage, 0, 3.0)
    assert carved.any()


def test_deeper_collider_raises_a_higher_rim_up_to_the_maximum(tmp_path):
    heights = {}
    for depth in (0.02, 0.04, 0.08):
        inp = tmp_path / f"in{depth}.usda"
        st = A.new_stage(str(inp), start=1, end=2)
        A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
        A.add_sphere(st, "/World/Ball", 0.15, [(1, (0, 0, 0.15 - depth)), (2, (0, 0, 0.15 - depth))])
        st.Save()
        out = tmp_path / f"out{depth}.usda"
        run_bake(inp, out, cell_size=0.02, layer_count=10, layer_spacing=0.02, tile_size=16, displacement_max=2.0)
        h, _, _ = read_layer(Usd.Stage.Open(str(out)), 0, 2.0)
        heights[depth] = float(np.nanmax(h))
    assert 0 < heights[0.02] < heights[0.04] <= 2.0 * 0.02 + 1e-9
    assert heights[0.08] == pytest.approx(2.0 * 0.02, abs=1e-3) or heights[0.08] <= 2.0 * 0.02 + 1e-9
    assert max(heights.values()) <= 2.0 * 0.02 + 1e-9, "never above displacement_max x spacing"


def test_mesh_closest_point_and_normal_match_trimesh():
    ico = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    shape = shapes.MeshShape(ico.vertices, ico.faces)
    rng = np.random.default_rng(3)
    d = rng.normal(size=(400, 3))
    p = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.3, 0.7, size=(400, 1))
    q, n = shape.closest(p)
    want_q, want_d, tri = trimesh.proximity.closest_point(ico, p)
    np.testing.assert_allclose(np.linalg.norm(q - p, axis=1), want_d, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    # the normal is the nearest face's (up to a tie between faces sharing the point)
    agree = np.einsum("ij,ij->i", n, ico.face_normals[tri])
    assert np.all(agree > 0.9) and np.mean(agree > 1 - 1e-9) > 0.95


def test_folded_face_of_a_deforming_mesh_takes_the_query_direction():
    """A later sample of a deforming mesh is not checked for zero-area faces; one
    that is nearest still gives a unit normal, pointing from the mesh to the point."""
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0],  # folded flat onto a line
                  [10, 10, 10], [11, 10, 10], [10, 11, 10]], dtype=np.float64)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    shape = shapes.MeshShape(v, f, topology=shapes.Topology(False, False), deforming=True)
    q, n = shape.closest(np.array([[1.0, 1.0, 0.0]]))
    np.testing.assert_allclose(q, [[1.0, 0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(n, [[0.0, 1.0, 0.0]], atol=1e-12)


def _trimesh_topology(v, f):
    tm = trimesh.Trimesh(v, f, process=False, validate=False)
    closed = bool(tm.is_watertight and tm.is_winding_consistent)
    return shapes.Topology(closed, bool(closed and tm.volume < 0))


def test_mesh_topology_agrees_with_trimesh():
    cap = trimesh.creation.capsule(height=0.3, radius=0.2, count=[24, 24])
    ico = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    box = trimesh.creation.box(extents=(1, 2, 3))
    one_flipped = ico.faces.copy()
    one_flipped[5] = one_flipped[5, ::-1]
    cases = {
        "capsule": (cap.vertices, cap.faces),
        "inward": (cap.vertices, cap.faces[:, ::-1]),
        "far from the origin": (box.vertices + 1e4, box.faces),
        "open": (ico.vertices, ico.faces[3:]),
        "one face flipped": (ico.vertices, one_flipped),
        "a face twice": (ico.vertices, np.vstack([ico.faces, ico.faces[:1]])),
        "two closed parts": (np.vstack([box.vertices, box.vertices + 5]), np.vstack([box.faces, box.faces + 8])),
    }
    got = {name: shapes.mesh_topology(v, f) for name, (v, f) in cases.items()}
    assert got == {name: _trimesh_topology(v, f) for name, (v, f) in cases.items()}
    assert got["capsule"] == shapes.Topology(True, False) and got["inward"] == shapes.Topology(True, True)
    assert got["open"].watertight is False and got["one face flipped"].watertight is False


@pytest.mark.parametrize("case", ["rotated", "disc", "aligned", "rectangle given"])
def test_a_ground_that_covers_part_of_its_rectangle_is_named(tmp_path, case):
    """The layered ground fills the axis-aligned rectangle of the ground's bound. A ground
    rotated 30 degrees about the up axis covers 4 / 2.732^2 = 54 % of it, a 32-gon disc
    (an inscribed polygon) 16 sin(2 pi / 32) / 4 = 78 %: both are named
    with their share; an aligned ground, or one given its rectangle, is not."""
    from pxr import Sdf, Vt

    from usd_layered_ground.params import ParamSources
    from usd_layered_ground.shot.read import read_input

    st = A.new_stage(str(tmp_path / "in.usda"), up="Z", start=1, end=2)
    parent = UsdGeom.Xform.Define(st, "/World/Set")
    if case == "rotated":
        parent.AddRotateZOp().Set(30.0)
    if case == "disc":
        a = np.arange(32) * 2 * np.pi / 32
        mesh = UsdGeom.Mesh.Define(st, "/World/Set/Ground")
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.c_[np.cos(a), np.sin(a), np.zeros(32)].astype(np.float32)))
        mesh.CreateFaceVertexCountsAttr([32])
        mesh.CreateFaceVertexIndicesAttr(list(range(32)))
    else:
        A.add_ground(st, "/World/Set/Ground", size=(2.0, 2.0))
    if case == "rectangle given":
        st.GetPrimAtPath("/World/Set/Ground").CreateAttribute(
            "layeredGround:rectangle", Sdf.ValueTypeNames.Double4).Set(Gf.Vec4d(-0.7, -0.7, 0.7, 0.7))
    A.add_sphere(st, "/World/Ball", 0.2, [(1, (0, 0, 0.1)), (2, (0.1, 0, 0.1))])
    st.Save()
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        got_input = read_input(str(tmp_path / "in.usda"), ParamSources(above=[("test", {"cell_size": 0.1, "layer_count": 2})]))
    if case == "rectangle given":  # (the rotated ground's inner square, 1.4 m a side)
        assert got_input.grid.nu == got_input.grid.nv == 14
    named = [str(w.message) for w in got if "covers" in str(w.message)]
    share = {"rotated": 4 / (2 * np.cos(np.pi / 6) + 2 * np.sin(np.pi / 6)) ** 2,
             "disc": (32 / 2) * np.sin(2 * np.pi / 32) / 4}.get(case)
    if share is None:
        assert named == []
    else:
        assert len(named) == 1, named
        assert f"the ground </World/Set/Ground> covers {100 * share:.0f} % of the" in named[0]
        assert "layeredGround:rectangle" in named[0]


@pytest.mark.parametrize("cell, named", [(0.02, True), ("2cm", False), (0.5, False)])
def test_a_metre_length_on_a_centimetre_stage_is_named_before_the_grid(tmp_path, cell, named):
    """On a stage of metersPerUnit 0.01, --cell-size 0.02 is 0.2 mm: a 2 m ground becomes
    10000 x 10000 faces. read_input allocates nothing the size of the grid, and warns."""
    from usd_layered_ground.params import ParamSources
    from usd_layered_ground.shot.read import read_input

    st = A.new_stage(str(tmp_path / "cm.usda"), up="Z", start=1, end=2)
    UsdGeom.SetStageMetersPerUnit(st, 0.01)
    A.add_ground(st, "/World/Ground", size=(200.0, 200.0))
    A.add_sphere(st, "/World/Ball", 20, [(1, (0, 0, 10)), (2, (30, 0, 10))])
    st.Save()
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        inp = read_input(str(tmp_path / "cm.usda"), ParamSources(above=[("flag", {"cell_size": cell, "layer_count": 2})]))
    said = [str(w.message) for w in got if "mm on this stage" in str(w.message)]
    assert inp.grid.nu == {0.02: 10000, "2cm": 100, 0.5: 400}[cell]
    if named:
        assert len(said) == 1, said
        assert "= 0.02 stage units is 0.2 mm on this stage (metersPerUnit 0.01), a grid of 10000 x 10000 " \
               "faces" in said[0] and "give 2cm" in said[0]
    else:
        assert said == []


def _ground_sampled(tmp_path, name, moved_at=None):
    """A ground a DCC exported with its points and translate sampled at every frame, the
    same values every time (or its translate moved from ``moved_at`` on)."""
    inp = tmp_path / name
    st = A.new_stage(str(inp), start=1, end=6)
    g = A.add_ground(st, "/World/Ground", size=(2.0, 2.0))
    pts = g.GetPointsAttr().Get()
    g.GetPointsAttr().Clear()
    op = UsdGeom.Xformable(g).AddTranslateOp()
    for t in range(1, 7):
        g.GetPointsAttr().Set(pts, t)
        op.Set(Gf.Vec3d(0.0, 0.0, 0.05 if moved_at is not None and t >= moved_at else 0.0), t)
    A.add_sphere(st, "/World/Ball", 0.1, [(1, (-0.3, 0.3, 0.03)), (6, (0.0, 0.3, 0.03))])
    st.Save()
    return inp


def test_a_ground_sampled_at_every_frame_with_one_value_is_static(tmp_path):
    """It is found, and bakes as the same ground authored once: identical output."""
    from usd_layered_ground.tools.diff import diff_files

    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()  # one input name: the bakes sublayer it
    sampled = _ground_sampled(tmp_path, "a/shot.usda")
    once = tmp_path / "b/shot.usda"
    st = A.new_stage(str(once), start=1, end=6)
    A.add_ground(st, "/World/Ground", size=(2.0, 2.0))
    A.add_sphere(st, "/World/Ball", 0.1, [(1, (-0.3, 0.3, 0.03)), (6, (0.0, 0.3, 0.03))])
    st.Save()
    for ground in (None, "/World/Ground"):  # found by itself, and named
        run_bake(sampled, tmp_path / "a/out.usdc", ground=ground, cell_size=0.02, layer_count=4)
        run_bake(once, tmp_path / "b/out.usdc", ground=ground, cell_size=0.02, layer_count=4)
        d = diff_files(str(tmp_path / "a/out.usdc"), str(tmp_path / "b/out.usdc"), rtol=0, atol=0)
        assert d.count == 0, "\n".join(d.lines)
    baked = Usd.Stage.Open(str(tmp_path / "a/out.usdc"))
    assert sum(carved_faces(m, 6).sum() for m in tiles(baked, 0)) > 0


def test_a_ground_that_moves_is_refused_naming_the_attribute_and_time(tmp_path):
    from usd_layered_ground.errors import SceneError

    moving = _ground_sampled(tmp_path, "moving.usda", moved_at=4)
    with pytest.raises(SceneError, match=r"--ground </World/Ground> is animated \(</World/Ground"
                                         r"\.xformOp:translate> changes after time 3 \(its sample at 4 differs\)\); the ground must be "
                                         r"static"):
        run_bake(moving, tmp_path / "m.usdc", ground="/World/Ground", cell_size=0.02, layer_count=4)


def test_a_rigid_mesh_whose_faces_change_takes_its_new_shape(tmp_path):
    """Still points, faceVertexIndices sampled: box A's faces until frame 4, box B's from
    then on (a TD pass: box B never carved, the first frame's shape was kept)."""
    from pxr import Vt

    h = 0.05
    V = np.array([[-h, -h, -h], [h, -h, -h], [h, h, -h], [-h, h, -h], [-h, -h, h], [h, -h, h], [h, h, h], [-h, h, h]])
    F = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5],
                  [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=6)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0), center=(0.0037, 0.0063))  # no face centre on an edge
    m = A.add_mesh(st, "/World/M", np.concatenate([V + [-0.3, 0.3, 0], V + [0.3, 0.3, 0]]), F)
    m.GetFaceVertexIndicesAttr().Set(Vt.IntArray(F.ravel().tolist()), 1)
    m.GetFaceVertexIndicesAttr().Set(Vt.IntArray((F + 8).ravel().tolist()), 4)
    st.Save()
    run_bake(inp, tmp_path / "o.usdc", cell_size=0.02, layer_count=4)
    out = Usd.Stage.Open(str(tmp_path / "o.usdc"))

    def carved_under(x, t):
        n = 0
        for mesh in tiles(out, 0):
            c = face_centres(mesh, t)
            n += int((carved_faces(mesh, t) & (np.abs(c[:, 0] - x) < h) & (np.abs(c[:, 1] - 0.3) < h)).sum())
        return n

    assert carved_under(-0.3, 3) == 25 and carved_under(0.3, 3) == 0  # 5 x 5 faces of 2 cm under box A
    assert carved_under(0.3, 6) == 25 and carved_under(-0.3, 6) == 25  # box B from frame 4; A's hole stays
