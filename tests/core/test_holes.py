"""The hole forms (``--holes``): a carved face as opacity 0, as a face left out
of the tile's topology, or both in a variant set. The oracle is the opacity
form: read through USD, composed, the topology form keeps exactly the faces
whose displayOpacity is not 0, at every frame, in every tile of every layer,
and everything else a bake writes is the same."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from usd_layered_ground.cli import main
from usd_layered_ground.tools.info import info_text
from usd_layered_ground.tools.validate import validate_file

from ..conftest import SAMPLES, run_bake

GRID = dict(cell_size=0.05, layer_count=8, tile_size=8)
SHOT = SAMPLES / "ball_tunnel.usda"


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    d = tmp_path_factory.mktemp("holes")
    out = {}
    for form in ("opacity", "topology", "both"):
        (d / form).mkdir()
        inp = d / form / "ball_tunnel.usda"
        inp.write_bytes(SHOT.read_bytes())
        run_bake(inp, d / form / "out.usdc", holes=form, **GRID)
        out[form] = d / form / "out.usdc"
    return out


def _stage(path, variant=None) -> Usd.Stage:
    st = Usd.Stage.Open(str(path))
    if variant:
        st.GetPrimAtPath("/LayeredGround").GetVariantSet("holes").SetVariantSelection(variant)
    return st


def _tiles(st: Usd.Stage):
    for layer in st.GetPrimAtPath("/LayeredGround").GetChildren():
        if layer.GetName().startswith("Layer_"):
            for tile in layer.GetChildren():
                yield UsdGeom.Mesh(tile)


def _kept(mesh: UsdGeom.Mesh, rest: UsdGeom.Mesh, t) -> np.ndarray:
    """(F,) bool over the rest quads: the faces the tile's topology holds at t."""
    quads = np.asarray(rest.GetFaceVertexIndicesAttr().Get(), dtype=np.int64).reshape(-1, 4)
    held = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(t), dtype=np.int64).reshape(-1, 4)
    assert np.all(np.asarray(mesh.GetFaceVertexCountsAttr().Get(t)) == 4)
    first = {int(v): f for f, v in enumerate(quads[:, 0])}
    kept = np.zeros(len(quads), dtype=bool)
    for q in held:
        f = first[int(q[0])]
        assert np.array_equal(q, quads[f]), "a face that is no quad of the tile's grid"
        kept[f] = True
    return kept


@pytest.mark.parametrize("form,variant", [("topology", None), ("both", None), ("both", "topology")])
def test_the_topology_form_keeps_exactly_the_opaque_faces_at_every_frame(bakes, form, variant):
    ref, st = _stage(bakes["opacity"]), _stage(bakes[form], variant)
    frames = range(int(st.GetStartTimeCode()), int(st.GetEndTimeCode()) + 1)
    carved = 0
    for mesh in _tiles(st):
        path = mesh.GetPath()
        rest = UsdGeom.Mesh(st.GetPrimAtPath(f"/LayeredGround/Rest/{path.name}"))
        other = UsdGeom.Mesh(ref.GetPrimAtPath(path))
        opacity = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("displayOpacity")
        assert opacity.GetInterpolation() in ("uniform", "constant")
        still = not (mesh.GetFaceVertexIndicesAttr().GetNumTimeSamples() or mesh.GetPointsAttr().GetNumTimeSamples()
                     or UsdGeom.PrimvarsAPI(other).GetPrimvar("displayOpacity").GetAttr().GetNumTimeSamples()
                     or other.GetPointsAttr().GetNumTimeSamples())
        for t in frames[:1] if still else frames:  # (a tile sampled in neither bake reads one value at every frame)
            want = np.asarray(UsdGeom.PrimvarsAPI(other).GetPrimvar("displayOpacity").Get(t)) > 0
            got = _kept(mesh, rest, t)
            assert np.array_equal(got, want), f"{path} at t={t}"
            carved += int((~got).sum())
            if opacity.GetInterpolation() == "constant":
                assert list(opacity.Get(t)) == [1.0]
            assert list(mesh.GetHoleIndicesAttr().Get(t)) == []  # the faces are gone, not hidden
            # the shared data is the opacity form's
            assert np.array_equal(np.asarray(mesh.GetPointsAttr().Get(t)), np.asarray(other.GetPointsAttr().Get(t)))
            assert np.array_equal(np.asarray(mesh.GetNormalsAttr().Get(t) or []),
                                  np.asarray(other.GetNormalsAttr().Get(t) or []))
    assert carved > 0


def test_the_opacity_variant_of_both_is_the_opacity_form(bakes):
    ref, st = _stage(bakes["opacity"]), _stage(bakes["both"], "opacity")
    frames = range(int(st.GetStartTimeCode()), int(st.GetEndTimeCode()) + 1)
    for mesh in _tiles(st):
        other = ref.GetPrimAtPath(mesh.GetPath())
        for name in ("primvars:displayOpacity", "holeIndices", "faceVertexIndices", "points"):
            a, b = mesh.GetPrim().GetAttribute(name), other.GetAttribute(name)
            for t in frames:
                assert np.array_equal(np.asarray(a.Get(t)), np.asarray(b.Get(t))), (mesh.GetPath(), name, t)


def test_topology_samples_are_as_sparse_as_opacity_samples(bakes):
    """faceVertexIndices gets a sample exactly where holeIndices does: when the tile's carving changes."""
    la = Sdf.Layer.OpenAsAnonymous(str(bakes["opacity"]))
    lt = Sdf.Layer.OpenAsAnonymous(str(bakes["topology"]))
    n = 0
    for k in range(GRID["layer_count"]):
        for spec in la.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}").nameChildren:
            holes = la.ListTimeSamplesForPath(spec.path.AppendProperty("holeIndices"))
            topo = lt.ListTimeSamplesForPath(spec.path.AppendProperty("faceVertexIndices"))
            assert holes == topo, spec.path
            n += len(topo)
    assert n > 0


def test_every_form_validates_and_reads_back_the_same(bakes, tmp_path):
    texts = {}
    for form, path in bakes.items():
        assert validate_file(path) == [], form
        texts[form] = info_text(path).split("faces open:", 1)[1]
        assert main(["preview", str(path), "--frame", "40", "--top", "-o", str(tmp_path / f"{form}.png")]) == 0
    assert texts["opacity"] == texts["topology"] == texts["both"]
    import OpenImageIO as oiio

    px = {f: oiio.ImageBuf(str(tmp_path / f"{f}.png")).get_pixels() for f in bakes}
    assert np.array_equal(px["opacity"], px["topology"]) and np.array_equal(px["opacity"], px["both"])


def test_both_selects_topology_and_its_layers_specialize_the_rest_class(bakes):
    st = _stage(bakes["both"])
    ground = st.GetPrimAtPath("/LayeredGround")
    vset = ground.GetVariantSet("holes")
    assert vset.GetVariantNames() == ["opacity", "topology"] and vset.GetVariantSelection() == "topology"
    sdf = Sdf.Layer.OpenAsAnonymous(str(bakes["both"]))
    layer = sdf.GetPrimAtPath("/LayeredGround/Layer_000")
    assert list(layer.specializesList.prependedItems) == [Sdf.Path("/LayeredGround/Rest")]
    assert not layer.inheritPathList.prependedItems


def test_the_input_ground_is_hidden_and_a_guide_but_active(bakes):
    st = _stage(bakes["topology"])
    ground = st.GetPrimAtPath("/World/Ground")
    assert ground.IsActive()
    img = UsdGeom.Imageable(ground)
    assert img.ComputeVisibility() == UsdGeom.Tokens.invisible
    assert img.ComputePurpose() == UsdGeom.Tokens.guide


def test_validate_names_a_face_that_is_no_grid_quad_and_variants_that_disagree(bakes, tmp_path):
    bad = tmp_path / "both" / "out.usdc"
    bad.parent.mkdir()
    (bad.parent / "ball_tunnel.usda").write_bytes(SHOT.read_bytes())
    bad.write_bytes(bakes["both"].read_bytes())
    layer = Sdf.Layer.FindOrOpen(str(bad))
    holder = layer.GetPrimAtPath("/LayeredGround{holes=topology}Layer_000")
    path = next(p for p in (tile.path.AppendProperty("faceVertexIndices") for tile in holder.nameChildren)
                if layer.ListTimeSamplesForPath(p))
    t = layer.ListTimeSamplesForPath(path)[-1]
    v = np.asarray(layer.QueryTimeSample(path, t)).copy()
    v[:4] = v[4:8]  # face 0 becomes a copy of the next one
    layer.SetTimeSample(path, t, v.tolist())
    layer.Save()
    problems = validate_file(bad)
    assert any("faceVertexIndices> at t=" in p and "is not the next quad" in p for p in problems), problems
    assert any("in variant holes=topology but" in p for p in problems), problems


def test_an_unknown_hole_form_is_a_usage_error(tmp_path, capsys):
    inp = tmp_path / "in.usda"
    inp.write_bytes(SHOT.read_bytes())
    with pytest.raises(SystemExit) as exit_:
        main(["bake", str(inp), str(tmp_path / "o.usdc"), "--holes", "alpha", "-qq"])
    assert exit_.value.code == 2
    assert "--holes" in capsys.readouterr().err
    assert not (tmp_path / "o.usdc").exists()


def test_maps_of_every_form_are_the_same(bakes, tmp_path):
    import OpenImageIO as oiio

    for form, path in bakes.items():
        assert main(["maps", str(path), "--frames", "40:44", "-o", str(tmp_path / form), "-q"]) == 0
    names = sorted(p.name for p in (tmp_path / "opacity").iterdir())
    assert len(names) == 25
    for name in names:
        ref = oiio.ImageBuf(str(tmp_path / "opacity" / name)).get_pixels(oiio.FLOAT)
        for form in ("topology", "both"):
            got = oiio.ImageBuf(str(tmp_path / form / name)).get_pixels(oiio.FLOAT)
            assert np.array_equal(ref, got), (form, name)
