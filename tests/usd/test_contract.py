"""The USD output contract v2: structure, sparse samples, rest and held keys, seams."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade

from samples import authoring as A

from ..conftest import ROOT, run_bake, tiles

FLOAT_ATTRS = ("primvars:displayOpacity", "primvars:normals", "points", "extent")


def same(a, b) -> bool:
    """Equal to float32 rounding: USD interpolates identical samples as
    (1 - u) a + u b, which can land one ulp away from a."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=2.5e-7, atol=1e-9))


def _stop_and_go(path, end=30):
    """A ball that sinks, rests for a while (a gap in samples), then slides on."""
    st = A.new_stage(str(path), up="Z", start=1, end=end)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
    keys = [(1, (-0.2, 0.0, 0.3)), (8, (-0.2, 0.0, 0.05)), (18, (-0.2, 0.0, 0.05)), (end, (0.25, 0.05, 0.02))]
    A.add_sphere(st, "/World/Ball", 0.12, keys)
    st.Save()


def test_structure_and_metadata(tmp_path):
    inp = tmp_path / "in.usda"
    _stop_and_go(inp)
    out = tmp_path / "sub" / "out.usda"
    out.parent.mkdir()
    run_bake(inp, out, cell_size=0.05, layer_count=3, tile_size=8)
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == ["../in.usda"], "the input is sublayered by a relative path"
    stage = Usd.Stage.Open(str(out))
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/LayeredGround")
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and stage.GetStartTimeCode() == 1
    assert stage.GetEndTimeCode() == 30 and stage.GetTimeCodesPerSecond() == 24
    ground = stage.GetPrimAtPath("/LayeredGround")
    # authored by name; HasAPI also needs the schema plugin registered
    assert "LayeredGroundAPI" in ground.GetMetadata("apiSchemas").GetAddedOrExplicitItems()
    assert ground.GetAttribute("layeredGround:layerCount").Get() == 3
    assert ground.GetCustomDataByKey("layeredGround:frameRange") == (1, 30)
    # the input's ground is hidden under the baked layers; the input file is untouched
    assert UsdGeom.Imageable(stage.GetPrimAtPath("/World/Ground")).ComputeVisibility() == "invisible"
    assert "LayeredGround" not in inp.read_text()
    # the rest class is abstract: composed into every layer, never drawn itself
    rest = stage.GetPrimAtPath("/LayeredGround/Rest")
    assert rest.IsAbstract() and rest not in list(stage.Traverse())
    assert not any(p.GetPath().HasPrefix("/LayeredGround/Rest") for p in stage.Traverse())
    shades = []
    for k in range(3):
        lp = stage.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}")
        assert list(lp.GetMetadata("inheritPaths").GetAddedOrExplicitItems()) == [Sdf.Path("/LayeredGround/Rest")]
        m = np.array(UsdGeom.Xformable(lp).ComputeLocalToWorldTransform(1.0))
        assert np.allclose(m[3, :3], [0, 0, -0.05 * k]), "layer k sits k spacings below the top"
        ts = tiles(stage, k)
        assert [m.GetPrim().GetName() for m in ts] == [f"Tile_{r:03d}_{c:03d}" for r in range(3) for c in range(3)]
        for m in ts:
            assert m.GetSubdivisionSchemeAttr().Get() == "none"
            pv = UsdGeom.PrimvarsAPI(m)
            assert pv.GetPrimvar("displayOpacity").GetInterpolation() == "uniform"
            assert pv.GetPrimvar("normals").GetInterpolation() == "vertex"
            assert pv.GetPrimvar("st").GetInterpolation() == "vertex"
            assert len(pv.GetPrimvar("displayOpacity").Get(1.0)) == len(m.GetFaceVertexCountsAttr().Get())
            if k:
                assert m.GetPointsAttr().GetNumTimeSamples() == 0, "points vary on the top layer only"
            mat, _ = UsdShade.MaterialBindingAPI(m).ComputeBoundMaterial()
            assert mat.GetPath() == Sdf.Path(f"/LayeredGround/Looks/Layer_{k:03d}")
        shader = UsdShade.Shader(stage.GetPrimAtPath(f"/LayeredGround/Looks/Layer_{k:03d}/PreviewSurface"))
        assert shader.GetInput("opacityThreshold").Get() > 0
        src = shader.GetInput("opacity").GetConnectedSources()[0][0].source.GetPrim()
        assert src.GetAttribute("inputs:varname").Get() == "displayOpacity"
        colour = UsdGeom.PrimvarsAPI(ts[0]).FindPrimvarWithInheritance("displayColor").Get()[0]
        assert tuple(colour) == tuple(shader.GetInput("diffuseColor").Get())
        shades.append(sum(colour))
    assert shades[0] > shades[1] > shades[2], "display colour darkens with depth"
    assert any(m.GetPointsAttr().GetNumTimeSamples() > 0 for m in tiles(stage, 0)), "the top layer moves"


def test_every_frame_round_trips_without_blending_across_gaps(tmp_path):
    inp = tmp_path / "in.usda"
    _stop_and_go(inp)
    out = tmp_path / "out.usdc"
    report = run_bake(inp, out, cell_size=0.04, layer_count=4, tile_size=8)
    stage = Usd.Stage.Open(str(out))
    nu = report.grid.nu
    # Rebuild each frame's carved set from the report's own per-frame counts.
    totals = np.cumsum([f.carved_faces_new for f in report.frames])
    gaps_seen = 0
    for fi, fr in enumerate(report.frames):
        t = fr.time
        holes = sum(len(m.GetHoleIndicesAttr().Get(t) or []) for k in range(4) for m in tiles(stage, k))
        assert holes == totals[fi], f"Get({t}) does not return frame {t}'s carving"
    for k in range(4):
        for m in tiles(stage, k):
            for name in FLOAT_ATTRS:
                attr = m.GetPrim().GetAttribute(name)
                times = attr.GetTimeSamples()
                for a, b in zip(times, times[1:]):
                    if b - a > 1:
                        gaps_seen += 1
                        # a change after a gap carries a held key at b - 1 ...
                        assert b - 1 in times or same(attr.Get(a), attr.Get(b))
                    # ... so every integer frame inside (a, b) reads exactly the value at a
                    for t in np.arange(a + 1, b):
                        assert same(attr.Get(t), attr.Get(a)), \
                            f"{attr.GetPath()} blends across the gap {a}..{b} at t={t}"
    assert gaps_seen > 0, "the scenario must produce gaps between samples"
    assert nu == 25


def test_seams_match_between_tiles(tmp_path):
    inp = tmp_path / "in.usda"
    _stop_and_go(inp)
    out = tmp_path / "out.usda"
    run_bake(inp, out, cell_size=0.05, layer_count=2, tile_size=8)
    stage = Usd.Stage.Open(str(out))
    layer = Sdf.Layer.FindOrOpen(str(out))
    for k in range(2):
        m = {str(x.GetPrim().GetName()): x for x in tiles(stage, k)}
        # where both tiles hold a sample, the seam values are identical to the bit
        a_times = set(layer.ListTimeSamplesForPath(f"/LayeredGround/Layer_{k:03d}/Tile_001_000.primvars:normals"))
        b_times = set(layer.ListTimeSamplesForPath(f"/LayeredGround/Layer_{k:03d}/Tile_001_001.primvars:normals"))
        for t in sorted(a_times & b_times):
            na = np.asarray(UsdGeom.PrimvarsAPI(m["Tile_001_000"]).GetPrimvar("normals").Get(t)).reshape(9, 9, 3)
            nb = np.asarray(UsdGeom.PrimvarsAPI(m["Tile_001_001"]).GetPrimvar("normals").Get(t)).reshape(9, 9, 3)
            assert np.array_equal(na[:, -1], nb[:, 0])
        def world(mesh, t):
            """(9, 9, 3) float64 world-space points: v4 tiles are in their own frame."""
            x = np.asarray(UsdGeom.Xformable(mesh).ComputeLocalToWorldTransform(t))
            return (np.asarray(mesh.GetPointsAttr().Get(t), np.float64) @ x[:3, :3] + x[3, :3]).reshape(9, 9, 3)

        for t in (1.0, 15.0, 30.0):
            a, b = m["Tile_001_000"], m["Tile_001_001"]
            pa, pb = world(a, t), world(b, t)
            na = np.asarray(UsdGeom.PrimvarsAPI(a).GetPrimvar("normals").Get(t)).reshape(9, 9, 3)
            nb = np.asarray(UsdGeom.PrimvarsAPI(b).GetPrimvar("normals").Get(t)).reshape(9, 9, 3)
            # heights to the bit (a tile's translate has no up component); x and y within
            # the float32 rounding of a tile-local coordinate
            assert np.array_equal(pa[:, -1, 2], pb[:, 0, 2]) and same(na[:, -1], nb[:, 0])
            np.testing.assert_allclose(pa[:, -1], pb[:, 0], rtol=0, atol=1e-7)
            pc = world(m["Tile_000_001"], t)
            assert np.array_equal(pc[-1, :, 2], pb[0, :, 2])
            np.testing.assert_allclose(pc[-1], pb[0], rtol=0, atol=1e-7)


def test_output_reopens_in_a_fresh_process(tmp_path):
    inp = tmp_path / "in.usda"
    _stop_and_go(inp)
    out = tmp_path / "out.usdc"
    run_bake(inp, out, cell_size=0.05, layer_count=2, tile_size=8)
    code = ("import sys; from pxr import Usd; s = Usd.Stage.Open(sys.argv[1]); "
            "m = s.GetPrimAtPath('/LayeredGround/Layer_001/Tile_001_001'); "
            "print(len(m.GetAttribute('holeIndices').Get(30)))")
    res = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True, check=True)
    assert int(res.stdout) > 0


def test_sparse_output_only_tiles_under_the_ball(tmp_path):
    """256 x 256 faces, 16 layers, 48 frames: only tiles under the ball get samples,
    or any spec in their layer at all."""
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Z", start=1, end=48)
    A.add_ground(st, "/World/Ground", size=(2.56, 2.56))
    keys = [(t, (-0.5, 0.4, 0.3 - 0.3 * min(1.0, (t - 1) / 20))) for t in range(1, 49)]
    A.add_sphere(st, "/World/Ball", 0.1, keys)
    st.Save()
    out = tmp_path / "out.usdc"
    run_bake(inp, out, cell_size=0.01, layer_count=16, tile_size=64)
    layer = Sdf.Layer.FindOrOpen(str(out))
    # The ball covers x in [-0.6, -0.4] and y in [0.3, 0.5]: faces 68..88 and 158..178,
    # grown by one face: tile column 1 and tile row 2 only.
    under = {(2, 1)}
    touched, untouched = 0, 0
    for k in range(16):
        for r in range(4):
            for c in range(4):
                path = f"/LayeredGround/Layer_{k:03d}/Tile_{r:03d}_{c:03d}.primvars:displayOpacity"
                n = layer.GetNumTimeSamplesForPath(path)
                holes = layer.GetNumTimeSamplesForPath(path.replace("primvars:displayOpacity", "holeIndices"))
                if (r, c) in under and k <= 10:
                    touched += n > 1
                else:
                    assert n == 0 and holes == 0, f"{path} has {n} samples; none expected"
                    spec = layer.GetPrimAtPath(path.split(".")[0])
                    assert spec is None or any(layer.GetNumTimeSamplesForPath(a.path) for a in spec.attributes), \
                        "a tile that never changed has no spec in its layer"
                    untouched += 1
    assert touched >= 5 and untouched >= 15 * 16
    assert sum(len(layer.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}").nameChildren) for k in range(16)) < 40


def test_every_frame_composes_to_the_ground_state(tmp_path, monkeypatch):
    """Through the rest class, the layer offsets, rest keys and held keys, Usd's
    Get(t) of every tile of every layer gives that frame's state: opacity,
    holes, normals and world-space points, at every frame (two colliders, one
    of them first touching long after the first frame)."""
    from usd_layered_ground.output import writer as W

    inp = tmp_path / "in.usda"
    _stop_and_go(inp)
    st = Usd.Stage.Open(str(inp))
    A.add_sphere(st, "/World/Late", 0.08, [(1, (0.3, 0.3, 0.5)), (14, (0.3, 0.3, 0.5)), (22, (0.3, 0.3, 0.0)),
                                            (30, (0.3, -0.3, 0.0))])
    st.Save()
    seen = {}
    original = W.Writer.write_frame

    def snapshot(self, t, dirty):
        original(self, t, dirty)
        g, state = self.grid, self.state
        seen[t] = {(k, r, c): (state.opacity[k, j0:j1, i0:i1].copy(),
                               state.normals_tile(k, r, c).copy(),
                               state.rest[j0:j1 + 1, i0:i1 + 1] + (state.displacement[j0:j1 + 1, i0:i1 + 1]
                                                                  if k == 0 else -k * g.spacing))
                   for k in range(g.layers) for r in range(g.tiles_v) for c in range(g.tiles_u)
                   for j0, j1, i0, i1 in [g.tile_faces(r, c)]}

    monkeypatch.setattr(W.Writer, "write_frame", snapshot)
    out = tmp_path / "out.usdc"
    report = run_bake(inp, out, cell_size=0.05, layer_count=4, tile_size=8)
    assert len(seen) == 30 and report.grid.tiles_u == 3
    stage = Usd.Stage.Open(str(out))
    layer = Sdf.Layer.FindOrOpen(str(out))
    specs = sum(len(layer.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}").nameChildren) for k in range(4))
    assert 0 < specs < 4 * 9, "some tiles never change and have no spec in their layer"
    for t, tiles_at_t in seen.items():
        for (k, r, c), (op, normals, height) in tiles_at_t.items():
            mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}/Tile_{r:03d}_{c:03d}"))
            pv = UsdGeom.PrimvarsAPI(mesh)
            where = f"{mesh.GetPath()} at {t}"
            assert same(pv.GetPrimvar("displayOpacity").Get(t), op.ravel() / 255.0), where
            np.testing.assert_array_equal(np.asarray(mesh.GetHoleIndicesAttr().Get(t)),
                                          np.flatnonzero(op.ravel() == 0), err_msg=where)
            assert same(pv.GetPrimvar("normals").Get(t), normals.reshape(-1, 3)), where
            m = np.array(mesh.ComputeLocalToWorldTransform(t))
            z = (np.asarray(mesh.GetPointsAttr().Get(t), np.float64) @ m[:3, :3] + m[3, :3])[:, 2]
            np.testing.assert_allclose(z, height.ravel(), atol=1e-6, err_msg=where)


# --- usd.contract: the names, and open_bake -------------------------------------------------
def test_names_round_trip():
    from usd_layered_ground.usd import contract as C

    for k in (0, 7, 999, 1234):
        assert C.parse_layer_name(C.layer_name(k)) == k
    for r, c in ((0, 0), (3, 12), (999, 1000)):
        assert C.parse_tile_name(C.tile_name(r, c)) == (r, c)
        for kind in ("displacement", "locked"):
            assert C.parse_resume_attr_name(C.resume_attr_name(kind, r, c)) == (kind, r, c)
    assert C.layer_name(2) == "Layer_002" and C.tile_name(1, 10) == "Tile_001_010"
    assert C.tile_path(2, 1, 0) == "/LayeredGround/Layer_002/Tile_001_000"
    assert C.rest_tile_path(1, 0) == "/LayeredGround/Rest/Tile_001_000"
    assert C.material_path(3) == "/LayeredGround/Looks/Layer_003"
    assert C.metadata_key(C.FRAME_RANGE) == "layeredGround:frameRange"
    # the names are frozen: the bake the v3 code made (tests/reference/v3) holds them
    frozen = Sdf.Layer.FindOrOpen(str(ROOT / "tests" / "reference" / "v3" / "ball_drop-mud.usdc"))
    meta = frozen.GetPrimAtPath(C.GROUND_PATH).customData[C.CUSTOM_DATA_KEY]
    grid = meta["grid"]
    tiles_u, tiles_v = -(-grid["nu"] // grid["tile"]), -(-grid["nv"] // grid["tile"])
    assert all(frozen.GetPrimAtPath(C.rest_tile_path(r, c)) for r in range(tiles_v) for c in range(tiles_u))
    layers = [p for p in frozen.GetPrimAtPath(C.GROUND_PATH).nameChildren if C.parse_layer_name(p.name) is not None]
    assert layers and all(frozen.GetPrimAtPath(C.material_path(C.parse_layer_name(p.name))) for p in layers)
    assert all(C.parse_tile_name(t.name) is not None for p in layers for t in p.nameChildren)
    assert C.metadata_key(C.FRAME_RANGE).split(":", 1)[1] in meta
    for other in ("Layer_", "Layer_01", "Layer_001x", "Rest", "Looks", "Tile_001", "Tile_001_002_003"):
        assert C.parse_layer_name(other) is None and C.parse_tile_name(other) is None
    assert C.layer_offset(0, 0.05) == 0.0 and C.layer_offset(3, 0.05) == -3 * 0.05
    assert C.CONTRACT_VERSION in C.READ_VERSIONS


def test_open_bake_reads_what_the_writer_wrote(tmp_path):
    from usd_layered_ground.usd import contract as C

    inp = tmp_path / "in.usda"
    _stop_and_go(inp)
    out = tmp_path / "out.usdc"
    report = run_bake(inp, out, cell_size=0.05, layer_count=3, tile_size=8)
    bake = C.open_bake(out)
    assert bake.grid == report.grid and bake.layers == 3 and bake.up == "Z"
    assert bake.version == C.UNREFINED_VERSION and bake.has_rest and bake.frame_range == (1.0, 30.0)
    assert bake.ground_prim == "/World/Ground" and bake.meters_per_unit == 1.0
    assert bake.tiles() == [(r, c) for r in range(3) for c in range(3)]
    assert bake.displacement_max_height == 3.0 * 0.05  # the default displacement_max, in spacings
    stage = Usd.Stage.Open(str(out))
    changed = {(k, r, c) for k in range(3) for r, c, _ in bake.tile_specs(k)}
    assert changed and len(changed) < 3 * 9
    for k in range(3):
        assert bake.layer_offset(k) == C.layer_offset(k, bake.grid.spacing)
        assert np.allclose(bake.layer_color(k), stage.GetAttributeAtPath(
            f"{C.layer_path(k)}.primvars:displayColor").Get()[0])
        for r, c in bake.tiles():
            if (k, r, c) not in changed:  # at rest: the rest class's values
                assert str(bake.tile_attr(k, r, c, "points").GetPrimPath()) == C.rest_tile_path(r, c)
            # composed by Usd or read from the root layer alone, the same values
            for name in ("holeIndices", "primvars:displayOpacity", "points"):
                attr = stage.GetAttributeAtPath(f"{C.tile_path(k, r, c)}.{name}")
                for t in (1.0, 12.0, 12.5, 30.0):
                    got = np.asarray(bake.tile_value(k, r, c, name, t), np.float64)
                    assert same(got, attr.Get(t)), f"{attr.GetPath()} at {t}"


@pytest.mark.parametrize("edit, why", [
    (lambda layer: layer.pseudoRoot.nameChildren.__delitem__("LayeredGround"),
     "its root layer has no </LayeredGround> prim"),
    (lambda layer: layer.GetPrimAtPath("/LayeredGround").ClearInfo("customData"),
     "</LayeredGround> lacks the layeredGround:grid and layeredGround:frameRange customData"),
    (lambda layer: layer.GetPrimAtPath("/LayeredGround").nameChildren.__delitem__("Layer_000"),
     "</LayeredGround> has no </LayeredGround/Layer_000>"),
])
def test_open_bake_names_what_makes_a_file_no_bake(tmp_path, edit, why):
    from usd_layered_ground.errors import InputError
    from usd_layered_ground.usd import contract as C

    inp = tmp_path / "in.usda"
    _stop_and_go(inp, end=4)
    out = tmp_path / "out.usda"
    run_bake(inp, out, cell_size=0.1, layer_count=2, tile_size=8)
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    edit(layer)
    broken = tmp_path / "broken.usda"
    layer.Export(str(broken))
    with pytest.raises(InputError) as info:
        C.open_bake(broken)
    assert str(info.value) == f"@{broken}@ is not a usdlayer bake: {why}"
    with pytest.raises(InputError, match=r"^cannot open @.*nope\.usdc@: no such file$"):
        C.open_bake(tmp_path / "nope.usdc")


def test_open_bake_refuses_a_newer_contract(tmp_path):
    from usd_layered_ground.errors import InputError
    from usd_layered_ground.usd import contract as C

    inp = tmp_path / "in.usda"
    _stop_and_go(inp, end=4)
    out = tmp_path / "out.usda"
    run_bake(inp, out, cell_size=0.1, layer_count=2, tile_size=8)
    layer = Sdf.Layer.FindOrOpen(str(out))
    ground = layer.GetPrimAtPath("/LayeredGround")
    data = dict(ground.customData)
    data["layeredGround"] = {**data["layeredGround"], "contractVersion": C.CONTRACT_VERSION + 1}
    ground.SetInfo("customData", data)
    layer.Save()
    with pytest.raises(InputError, match=rf"contract v{C.CONTRACT_VERSION + 1}; this usdlayer reads v1 to "
                                         rf"v{C.CONTRACT_VERSION}$"):
        C.open_bake(out)


def test_value_at_interpolates_float_arrays_exactly_as_usd_does():
    """Between two samples, Bake.value_at gives Usd's own value, element for element,
    and two equal samples give that value back."""
    import numpy as np
    from pxr import Sdf, Usd, Vt

    from usd_layered_ground.usd.contract import Bake

    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    attr = stage.DefinePrim("/P").CreateAttribute("x", Sdf.ValueTypeNames.FloatArray)
    rng = np.random.default_rng(3)
    v0, v1 = rng.random(2000).astype(np.float32), rng.random(2000).astype(np.float32)
    for t, v in ((1, v0), (4, v1), (6, v1), (9, v1)):
        attr.Set(Vt.FloatArray.FromNumpy(v), t)
    bake = Bake.__new__(Bake)
    bake.layer = layer
    for t in (1.3, 2.0, 2.77, 3.9, 5.5, 7.25):
        assert np.array_equal(np.asarray(bake.value_at("/P.x", t)), np.asarray(attr.Get(t))), t
    assert np.array_equal(np.asarray(bake.value_at("/P.x", 7.25)), v1)
    normals = stage.GetPrimAtPath("/P").CreateAttribute("n", Sdf.ValueTypeNames.Normal3fArray)
    n0, n1 = rng.random((500, 3)).astype(np.float32), rng.random((500, 3)).astype(np.float32)
    normals.Set(Vt.Vec3fArray.FromNumpy(n0), 1)
    normals.Set(Vt.Vec3fArray.FromNumpy(n1), 4)
    for t in (1.3, 2.0, 2.77, 3.9):
        assert np.array_equal(np.asarray(bake.value_at("/P.n", t)), np.asarray(normals.Get(t))), t
