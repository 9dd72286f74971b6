"""``--collider`` takes a group; detection looks through instance proxies and
into PointInstancers; purpose picks proxy or render geometry."""

from __future__ import annotations

import pytest
from pxr import Gf, Kind, Sdf, Usd, UsdGeom

from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.errors import SceneError
from usd_layered_ground.shot.colliders import find_colliders
from usd_layered_ground.shot.read import layer_volume, read_input
from samples import authoring as A

from ..conftest import run_bake
from .test_skel import GRID, skinned_stage

SMALL = dict(cell_size=0.05, layer_count=3, layer_spacing=0.02, tile_size=8)


def _names(path, **kw):
    return [c.path for c in read_input(str(path), **kw).colliders]


def _find(path, purpose):
    got = read_input(str(path))
    return [c.path for c in find_colliders(got.scene, None, got.frames, layer_volume(got.ground, got.grid),
                                           purpose=purpose)]


def _asset(folder):
    """A chess-piece-like component: its geometry in a payload, a detailed
    render cube, a proxy cube beside it and a guide sphere."""
    geo = Usd.Stage.CreateNew(str(folder / "piece_geo.usda"))
    UsdGeom.SetStageUpAxis(geo, UsdGeom.Tokens.z)
    root = UsdGeom.Xform.Define(geo, "/Piece")
    geo.SetDefaultPrim(root.GetPrim())
    for name, purpose, size in (("Render", "render", 0.16), ("Proxy", "proxy", 0.2), ("Guide", "guide", 0.3)):
        scope = UsdGeom.Xform.Define(geo, f"/Piece/Geo/{name}")
        scope.CreatePurposeAttr().Set(purpose)
        cube = UsdGeom.Cube.Define(geo, f"/Piece/Geo/{name}/Shape")
        cube.GetSizeAttr().Set(size)
    geo.Save()
    asset = Usd.Stage.CreateNew(str(folder / "piece.usda"))
    UsdGeom.SetStageUpAxis(asset, UsdGeom.Tokens.z)
    root = UsdGeom.Xform.Define(asset, "/Piece")
    Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)
    root.GetPrim().GetPayloads().AddPayload("piece_geo.usda")
    asset.SetDefaultPrim(root.GetPrim())
    asset.Save()


def _board(path, *, instanceable: bool):
    """Two animated references of the piece, sinking into a 1 x 1 ground."""
    _asset(path.parent)
    st = A.new_stage(str(path), start=1, end=6)
    A.add_ground(st, "/World/Ground", size=(1, 1))
    for name, x in (("Rook", -0.2), ("Pawn", 0.2)):
        prim = st.DefinePrim(f"/World/{name}", "Xform")
        prim.GetReferences().AddReference("piece.usda")
        prim.SetInstanceable(instanceable)
        A.animate_translate(prim, [(1, (x, 0.0, 0.2)), (6, (x + 0.05, 0.1, 0.03))])
    st.Save()
    return path


def test_instanceable_references_collide_as_the_same_references_not_instanced(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    inst = _board(tmp_path / "a" / "shot.usda", instanceable=True)
    plain = _board(tmp_path / "b" / "shot.usda", instanceable=False)
    want = ["/World/Rook/Geo/Proxy/Shape", "/World/Pawn/Geo/Proxy/Shape"]  # the instance proxies' paths
    assert _names(inst) == _names(plain) == want
    ra = run_bake(inst, tmp_path / "a" / "out.usdc", **SMALL)
    run_bake(plain, tmp_path / "b" / "out.usdc", **SMALL)
    assert sum(f.carved_faces_new for f in ra.frames) > 0
    d = diff_files(str(tmp_path / "a" / "out.usdc"), str(tmp_path / "b" / "out.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


def test_purpose_proxy_if_present_or_render_and_never_guide(tmp_path):
    inp = _board(tmp_path / "shot.usda", instanceable=True)
    assert _find(inp, "proxy-if-present") == ["/World/Rook/Geo/Proxy/Shape", "/World/Pawn/Geo/Proxy/Shape"]
    assert _find(inp, "render") == ["/World/Rook/Geo/Render/Shape", "/World/Pawn/Geo/Render/Shape"]
    # a model without proxy geometry: its render geometry collides (per model)
    st = Usd.Stage.Open(str(inp))
    st.GetPrimAtPath("/World/Pawn").SetInstanceable(False)
    st.GetPrimAtPath("/World/Pawn/Geo/Proxy").SetActive(False)
    st.Save()
    assert _find(inp, "proxy-if-present") == ["/World/Rook/Geo/Proxy/Shape", "/World/Pawn/Geo/Render/Shape"]
    # as a group named with --collider, the same rule
    assert _names(inp, colliders=["/World/Rook", "/World/Pawn"]) == [
        "/World/Rook/Geo/Proxy/Shape", "/World/Pawn/Geo/Render/Shape"]
    # guide geometry never, even as the only geometry of a group
    assert "Guide" not in " ".join(_find(inp, "render"))
    with pytest.raises(SceneError, match=r"--collider </World/Rook/Geo/Guide> is a Xform with no "
                                         r"collidable gprim under it"):
        read_input(str(inp), colliders=["/World/Rook/Geo/Guide"])


def test_a_skelroot_names_its_skinned_meshes(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a, b = tmp_path / "a" / "shot.usda", tmp_path / "b" / "shot.usda"
    skinned_stage(a)
    skinned_stage(b)
    assert _names(a, colliders=["/World/Char"]) == ["/World/Char/Body"]
    run_bake(a, tmp_path / "a" / "o.usdc", colliders=["/World/Char"], **GRID)
    run_bake(b, tmp_path / "b" / "o.usdc", colliders=["/World/Char/Body"], **GRID)
    d = diff_files(str(tmp_path / "a" / "o.usdc"), str(tmp_path / "b" / "o.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)
    with pytest.raises(SceneError, match=r"--collider </World> is a Xform that holds the ground "
                                         r"</World/Ground>"):
        read_input(str(a), colliders=["/World"])


def _herd(path):
    """A PointInstancer of two prototypes (an Xform holding a scaled mesh,
    and a sphere), three instances sinking into the ground. The prototypes
    sit at the origin, inside the layers: they are not colliders themselves."""
    st = A.new_stage(str(path), start=1, end=5)
    A.add_ground(st, "/World/Ground", size=(1, 1))
    pi = UsdGeom.PointInstancer.Define(st, "/World/Herd")
    UsdGeom.Xformable(pi).AddRotateZOp().Set(10.0)
    rock = UsdGeom.Xform.Define(st, "/World/Herd/Protos/Rock")
    rock.AddTranslateOp().Set(Gf.Vec3d(0.02, 0, 0))
    stone = UsdGeom.Cube.Define(st, "/World/Herd/Protos/Rock/Stone")
    stone.GetSizeAttr().Set(0.12)
    stone.AddScaleOp().Set(Gf.Vec3f(1.5, 1, 0.8))
    ball = UsdGeom.Sphere.Define(st, "/World/Herd/Protos/Ball")
    ball.GetRadiusAttr().Set(0.08)
    pi.CreatePrototypesRel().SetTargets([rock.GetPath(), ball.GetPath()])
    pi.CreateProtoIndicesAttr().Set([0, 1, 0])
    for t, h in ((1, 0.2), (5, 0.0)):
        pi.CreatePositionsAttr().Set([Gf.Vec3f(-0.25, 0, h), Gf.Vec3f(0, 0.2, h), Gf.Vec3f(0.25, -0.1, h)], t)
    st.Save()
    return st


def _explicit(src, dst):
    """The herd without the PointInstancer: one Xform per instance, its
    transform the instance's (prototype root included) at each frame."""
    dst.write_bytes(src.read_bytes())
    st = Usd.Stage.Open(str(dst))
    pi = UsdGeom.PointInstancer(st.GetPrimAtPath("/World/Herd"))
    protos = pi.GetPrototypesRel().GetTargets()
    layer = st.GetRootLayer()
    for i, k in enumerate(pi.GetProtoIndicesAttr().Get()):
        path = Sdf.Path(f"/World/Copy_{i}")
        Sdf.CopySpec(layer, protos[k], layer, path)
        xf = UsdGeom.Xformable(st.GetPrimAtPath(path))
        xf.ClearXformOpOrder()
        op = xf.AddTransformOp()
        for t in range(1, 6):
            inst = pi.ComputeInstanceTransformsAtTime(t, t)[i]
            op.Set(inst * UsdGeom.XformCache(t).GetLocalToWorldTransform(pi.GetPrim()), t)
    st.RemovePrim("/World/Herd")
    st.Save()


def test_point_instancer_instances_collide_each_at_its_transform(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a, b = tmp_path / "a" / "shot.usda", tmp_path / "b" / "shot.usda"
    _herd(a)
    _explicit(a, b)
    assert _names(a) == ["/World/Herd.instance[0]/Stone", "/World/Herd.instance[1]",
                         "/World/Herd.instance[2]/Stone"]
    assert _names(b) == ["/World/Copy_0/Stone", "/World/Copy_1", "/World/Copy_2/Stone"]
    assert _names(a, colliders=["/World/Herd"]) == _names(a)
    ra = run_bake(a, tmp_path / "a" / "o.usdc", max_substeps=1, **SMALL)
    run_bake(b, tmp_path / "b" / "o.usdc", max_substeps=1, **SMALL)
    assert all(sum(len(f.sample_times.get(n, [])) for f in ra.frames) == 5 for n in ra.colliders)
    assert sum(f.carved_faces_new for f in ra.frames) > 0
    d = diff_files(str(tmp_path / "a" / "o.usdc"), str(tmp_path / "b" / "o.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


def _skinned_crowd(path, char, *, instanceable: bool):
    """Two references of a skinned character, placed apart."""
    st = A.new_stage(str(path), start=1, end=6)
    A.add_ground(st, "/World/Ground", size=(1, 1))
    for name, x in (("A", -0.1), ("B", 0.15)):
        prim = st.DefinePrim(f"/World/{name}")  # typed by the reference: a SkelRoot
        prim.GetReferences().AddReference(char.name, "/World/Char")
        prim.SetInstanceable(instanceable)
        UsdGeom.Xformable(prim).AddTranslateOp(opSuffix="place").Set(Gf.Vec3d(x, 0.05, 0))
    st.Save()
    return path


def test_instanced_skelroots_skin_each_instance_where_it_stands(tmp_path):
    char = tmp_path / "char.usda"
    skinned_stage(char)
    inst = _skinned_crowd(tmp_path / "inst.usda", char, instanceable=True)
    plain = _skinned_crowd(tmp_path / "plain.usda", char, instanceable=False)
    a, b = read_input(str(inst)).colliders, read_input(str(plain)).colliders
    assert [c.path for c in a] == [c.path for c in b] == ["/World/A/Body", "/World/B/Body"]
    for t in (1.0, 2.5, 4.0):
        pa = [c.pose(t).ground_vertices for c in a]
        pb = [c.pose(t).ground_vertices for c in b]
        for x, y in zip(pa, pb):
            assert (x == y).all()
        assert abs((pa[1] - pa[0])[:, 0].mean() - 0.25) < 1e-9  # each where it stands


def test_an_unknown_purpose_rule_is_a_parameter_error(tmp_path):
    from usd_layered_ground.errors import ParameterError

    inp = _board(tmp_path / "shot.usda", instanceable=True)
    with pytest.raises(ParameterError, match=r"collider purpose 'guide': must be one of proxy-if-present, render"):
        _find(inp, "guide")
