"""The layeredGround USD schema: its generated files, registration, a bake's
record of every value, ``usdlayer init``, colliders and the samples.

``LayeredGroundAPI`` and ``LayeredGroundColliderAPI`` are codeless API schemas
rendered from the parameter model by ``python schemas/generate.py``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from pxr import Plug, Sdf, Usd

from schemas import generate as schema_gen
from usd_layered_ground import cli
from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.errors import ParameterError, SceneError
from usd_layered_ground.params import (COLLIDER_SPECS, SPECS, Params, ParamSources, load_preset,
                                       merge)
from samples import authoring as A
from samples import copy_sample
from usd_layered_ground.usd import parameters as param_io
from usd_layered_ground.usd import contract, plugin, tokens

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "schemas" / "layeredGround"
README = ROOT / "README.md"
SAMPLES = ROOT / "samples"
SMALL = {"layer_count": 4, "cell_size": 0.1, "tile_size": 8}


def _shot(path, *, api=None, grounds=(("/World/Ground", (0.0, 0.0)),), end=4):
    """A 1 m ground (or several) and a ball falling into the first one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    st = A.new_stage(str(path), start=1, end=end)
    for g, centre in grounds:
        A.add_ground(st, g, size=(1, 1), center=centre)
    cx, cy = grounds[0][1]
    A.add_sphere(st, "/World/Ball", 0.1, [(1, (cx, cy, 0.15)), (end, (cx, cy, 0.0))])
    if api is not None:
        param_io.author_ground_params(st.GetPrimAtPath(grounds[0][0]), api)
    st.Save()
    return path


def _baker(inp, tmp_path, **kw) -> Baker:
    return Baker(BakeRequest(str(inp), str(tmp_path / "never.usdc"), ParamSources(), **kw))


# ----------------------------------------------------------------------
# The files


def test_generated_files_are_current():
    """schema.usda from SPECS, generatedSchema.usda and plugInfo.json from
    usdGenSchema, and the package's copies, all as a fresh generation makes them."""
    assert schema_gen.stale_files() == [], f"run: {schema_gen.COMMAND}"


def test_one_copy_of_the_plugin():
    """The package's folder is the only copy; the checkout's schemas/layeredGround
    (the README's PXR_PLUGINPATH_NAME path) links to it, and the wheel ships it."""
    assert SOURCE.is_symlink() and SOURCE.resolve() == plugin.SCHEMA_DIR.resolve()
    assert plugin.SCHEMA_DIR.resolve().parent.parent == ROOT / "usd_layered_ground"
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    shipped = {name for pattern in data["usd_layered_ground"]
               for name in (p.name for p in (ROOT / "usd_layered_ground").glob(pattern))}
    assert {"plugInfo.json", "generatedSchema.usda"} <= shipped


def test_plug_info_loads_from_its_own_folder():
    for folder in (SOURCE, plugin.SCHEMA_DIR):
        text = (folder / "plugInfo.json").read_text()
        info = json.loads("\n".join(ln for ln in text.splitlines() if not ln.startswith("#")))
        (p,) = info["Plugins"]
        assert "@PLUG_INFO" not in text
        assert (p["LibraryPath"], p["ResourcePath"], p["Root"], p["Type"]) == ("", ".", ".", "resource")
        assert p["Name"] == tokens.PLUGIN_NAME


def test_schema_declares_every_parameter_with_doc_and_display_name():
    layer = Sdf.Layer.OpenAsAnonymous(str(SOURCE / "schema.usda"))
    assert layer.GetPrimAtPath("/GLOBAL").customData["skipCodeGeneration"] is True
    for api, specs in ((tokens.GROUND_API, SPECS), (tokens.COLLIDER_API, COLLIDER_SPECS)):
        cls = layer.GetPrimAtPath(f"/{api}")
        assert cls.customData["apiSchemaType"] == "singleApply"
        assert {p.name for p in cls.properties} == {s.usd for s in specs}
        for s in specs:
            prop = cls.properties[s.usd]
            assert s.usd.startswith("layeredGround:")
            assert prop.documentation == s.doc and prop.GetInfo("displayName") == s.display
            assert s.text in s.doc and s.valid and s.doc.endswith(".")  # meaning, then the range


def test_registered_schema_is_the_parameter_model():
    """The package registered the plugin on import: USD's registry holds every
    parameter, with the doc (units and range) and fallback of the model."""
    assert plugin.register() and plugin.register()  # idempotent
    assert Plug.Registry().GetPluginWithName(tokens.PLUGIN_NAME) is not None
    reg = Usd.SchemaRegistry()
    for api, specs in ((tokens.GROUND_API, SPECS), (tokens.COLLIDER_API, COLLIDER_SPECS)):
        d = reg.FindAppliedAPIPrimDefinition(api)
        assert d is not None and set(d.GetPropertyNames()) == {s.usd for s in specs}
        for s in specs:
            assert d.GetPropertyDefinition(s.usd).GetDocumentation() == s.doc
            if s.kind == "path":
                assert d.GetPropertyDefinition(s.usd).IsRelationship()
                continue
            fallback = d.GetAttributeFallbackValue(s.usd)
            expected = {"length": 0.0, "rect": (0.0,) * 4}.get(s.kind) if s.default is None else s.default
            if s.kind == "asset":
                fallback = fallback.path
            elif s.kind in ("floats", "ints", "rect"):
                fallback, expected = list(fallback), list(expected)
            assert fallback == pytest.approx(expected) if s.kind == "floats" else fallback == expected, s.usd


def test_help_and_readme_render_the_schema_docs():
    layer = Sdf.Layer.OpenAsAnonymous(str(SOURCE / "schema.usda"))
    cls = layer.GetPrimAtPath(f"/{tokens.GROUND_API}")
    help_text = cli.build_parser()._subparsers._group_actions[0].choices["bake"].format_help()
    readme = README.read_text()
    for prop in cls.properties:
        assert prop.documentation in help_text, prop.name
        assert f"`{prop.name}` ({prop.GetInfo('displayName')}) |" in readme
        assert prop.documentation.replace("|", "/") in readme


_PROBE = """
import sys
from pxr import Usd
stage = Usd.Stage.Open(sys.argv[1])
ground, ball = stage.GetPrimAtPath("/World/Ground"), stage.GetPrimAtPath("/World/Ball")
assert "usd_layered_ground" not in sys.modules
a = lambda name: ground.GetAttribute("layeredGround:" + name)
print(repr([ground.HasAPI("LayeredGroundAPI"), ball.HasAPI("LayeredGroundColliderAPI"),
            a("layerCount").Get(), a("preset").Get(), a("layerCount").HasAuthoredValue(),
            ball.GetAttribute("layeredGround:enabled").Get()]))
"""


@pytest.mark.parametrize("folder", [SOURCE, plugin.SCHEMA_DIR, None],
                         ids=["checkout", "package", "no plugin"])
def test_fresh_process_with_plugin_path_sees_the_schema(folder, tmp_path):
    """What a DCC sees: PXR_PLUGINPATH_NAME set, the package never imported.
    Without the plugin the APIs are unknown and the fallbacks vanish."""
    shot = tmp_path / "shot.usda"
    st = A.new_stage(str(shot))
    A.add_ground(st, "/World/Ground", size=(1, 1)).GetPrim().AddAppliedSchema(tokens.GROUND_API)
    A.add_sphere(st, "/World/Ball", 0.1, [(1, (0, 0, 0.1))]).GetPrim().AddAppliedSchema(tokens.COLLIDER_API)
    st.Save()
    env = {k: v for k, v in os.environ.items() if k not in ("PXR_PLUGINPATH_NAME", "PYTHONPATH")}
    if folder is not None:
        env["PXR_PLUGINPATH_NAME"] = str(folder)
    res = subprocess.run([sys.executable, "-c", _PROBE, str(shot)], capture_output=True, text=True,
                         env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    got = eval(res.stdout)
    if folder is None:
        assert got == [False, False, None, None, False, None]
    else:
        assert got == [True, True, 16, "mud", False, True]


# ----------------------------------------------------------------------
# Bakes


from usd_layered_ground.output.refined import REFINE_PARAMS  # noqa: E402


def test_output_records_every_value_used_with_the_schema_types(tmp_path):
    inp = _shot(tmp_path / "in.usda", api={"preset": "sand", "resolution": 10, "cell_size": 0.0})
    out = tmp_path / "o.usda"
    assert cli.main(["bake", str(inp), str(out), "--layer-count", "3", "--tile-size", "8", "-q"]) == 0
    stage = Usd.Stage.Open(str(out))
    prim = stage.GetPrimAtPath(contract.GROUND_PATH)
    assert prim.HasAPI(tokens.GROUND_API)
    for s in SPECS:
        prop = prim.GetProperty(s.usd)
        if s.name in REFINE_PARAMS:  # authored only by a refined bake (refine > 1): this is a v5 bake
            assert not (prop and prop.HasAuthoredValue()), s.usd
            continue
        if s.kind == "path":
            assert prop.HasAuthoredTargets(), s.usd
        else:
            want = Sdf.VariabilityVarying if s.keyable else Sdf.VariabilityUniform  # keyable: varying
            assert prop.HasAuthoredValue() and prop.GetVariability() == want, s.usd
            assert str(prop.GetTypeName()) == tokens.USD_TYPES[s.kind], s.usd
            assert prop.GetDocumentation() == s.doc  # for readers without the plugin
    # Read back as a stage's attributes, the record reproduces the parameters used.
    used = merge(*param_io.read_ground_params(prim))
    assert used.preset == "sand" and used.layers == 3 and used.tile == 8
    assert used.cell == pytest.approx(0.1) and used.spacing == used.cell  # resolved from auto
    assert used.rectangle == (-0.5, -0.5, 0.5, 0.5)
    assert used.ring_heights == tuple(load_preset("sand")["ring_heights"])


def test_api_ground_bakes_with_no_flags_as_the_equivalent_flags_do(tmp_path):
    api = {"preset": "snow", "layer_count": 4, "cell_size": 0.1, "tile_size": 8, "blend_fraction": 0.6,
           "ring_metric": "euclidean", "downward_angle": 50.0}
    a = _shot(tmp_path / "a" / "shot.usda", api=api)
    b = _shot(tmp_path / "b" / "shot.usda")  # the same shot, no schema
    toml = tmp_path / "b" / "p.toml"
    toml.write_text('blend_fraction = 0.6\nring_metric = "euclidean"\ndownward_angle = 50.0\n')
    assert cli.main(["bake", str(a), str(a.parent / "o.usdc"), "-q"]) == 0
    assert cli.main(["bake", str(b), str(b.parent / "o.usdc"), "-q", "--preset", "snow",
                     "--layer-count", "4", "--cell-size", "0.1", "--tile-size", "8", "--params", str(toml)]) == 0
    result = diff_files(a.parent / "o.usdc", b.parent / "o.usdc")
    assert result.count == 0, "\n".join(result.lines)
    assert cli.main(["diff", str(a.parent / "o.usdc"), str(b.parent / "o.usdc")]) == 0


def test_init_writes_every_value_and_bakes_with_no_flags(tmp_path, capsys):
    # Two ground candidates: only LayeredGroundAPI tells a later bake which one.
    grounds = (("/World/GroundB", (3.0, 0.0)), ("/World/GroundA", (0.0, 0.0)))
    a = _shot(tmp_path / "a" / "shot.usda", grounds=grounds)
    before = a.read_bytes()
    small = tmp_path / "small.toml"
    small.write_text("layer_count = 4\ncell_size = '10cm'\ntile_size = 8\n")
    b = tmp_path / "b" / "shot.usda"
    b.parent.mkdir()
    assert cli.main(["init", str(a), str(b), "--ground", "/World/GroundB", "--preset", "snow",
                     "--params", str(small)]) == 0
    assert "LayeredGroundAPI on </World/GroundB>" in capsys.readouterr().err
    assert a.read_bytes() == before
    layer = Sdf.Layer.OpenAsAnonymous(str(b))
    assert list(layer.subLayerPaths) == ["../a/shot.usda"]
    assert layer.GetPrimAtPath("/World/GroundB").specifier == Sdf.SpecifierOver
    stage = Usd.Stage.Open(str(b))
    ground = stage.GetPrimAtPath("/World/GroundB")
    assert ground.HasAPI(tokens.GROUND_API)
    authored = {k for _, d in param_io.read_ground_params(ground) for k in d}
    assert authored == {s.name for s in SPECS}
    assert ground.GetAttribute("layeredGround:cellSize").Get() == pytest.approx(0.1)  # 10cm, in metres
    assert ground.GetAttribute("layeredGround:ringCount").Get() == load_preset("snow")["ring_count"]
    ball = stage.GetPrimAtPath("/World/Ball")
    assert ball.HasAPI(tokens.COLLIDER_API) and ball.GetAttribute("layeredGround:enabled").Get() is True
    del stage
    # No flags: the stage says everything.
    assert cli.main(["bake", str(b), str(b.parent / "o.usdc"), "-q"]) == 0
    assert cli.main(["bake", str(a), str(a.parent / "o.usdc"), "-q", "--ground", "/World/GroundB",
                     "--preset", "snow", "--params", str(small)]) == 0
    result = diff_files(a.parent / "o.usdc", b.parent / "o.usdc")
    assert result.count == 0, "\n".join(result.lines)
    assert cli.main(["init", str(a), str(b)]) == 2  # exists: --overwrite


def _colliders(inp, tmp_path, **kw) -> list[str]:
    return [c.path for c in _baker(inp, tmp_path, **kw).colliders]


def test_collider_api_includes_and_excludes(tmp_path):
    inp = _shot(tmp_path / "in.usda", api=SMALL)
    st = Usd.Stage.Open(str(inp))
    # Far above the layers and still: detection alone would miss both.
    A.add_sphere(st, "/World/Rock", 0.1, [(1, (0.2, 0, 2.0))])
    A.add_sphere(st, "/World/Pebble", 0.1, [(1, (-0.2, 0, 2.0))])
    st.Save()
    assert _colliders(inp, tmp_path) == ["/World/Ball"]
    param_io.author_collider_api(st.GetPrimAtPath("/World/Rock"))
    param_io.author_collider_api(st.GetPrimAtPath("/World/Ball"), enabled=False)
    st.GetPrimAtPath("/World/Pebble").AddAppliedSchema(tokens.COLLIDER_API)  # enabled by fallback
    st.Save()
    assert _colliders(inp, tmp_path) == ["/World/Rock", "/World/Pebble"]
    assert _colliders(inp, tmp_path, colliders=["/World/Ball"]) == ["/World/Ball"]  # as named
    param_io.author_collider_api(st.DefinePrim("/World/Empty", "Xform"))
    st.Save()
    with pytest.raises(SceneError, match=r"</World/Empty> has LayeredGroundColliderAPI enabled but is a Xform"):
        _baker(inp, tmp_path)


def test_api_marks_the_ground_among_candidates(tmp_path):
    grounds = (("/World/GroundA", (0.0, 0.0)), ("/World/GroundB", (3.0, 0.0)))
    inp = _shot(tmp_path / "in.usda", grounds=grounds)
    with pytest.raises(SceneError, match="several ground candidates"):
        _baker(inp, tmp_path)
    st = Usd.Stage.Open(str(inp))
    param_io.author_ground_params(st.GetPrimAtPath("/World/GroundA"), SMALL)
    st.Save()
    assert _baker(inp, tmp_path).scene.ground.path == "/World/GroundA"
    param_io.author_ground_params(st.GetPrimAtPath("/World/GroundB"), SMALL)
    st.Save()
    with pytest.raises(SceneError, match="</World/GroundA>, </World/GroundB>"):
        _baker(inp, tmp_path)


def test_rest_surface_mesh_flat_and_errors(tmp_path):
    inp = _shot(tmp_path / "in.usda", api={**SMALL, "rest_surface": "mesh", "rest_mesh": "/World/Slope"})
    st = Usd.Stage.Open(str(inp))
    A.add_ground(st, "/World/Slope", size=(2, 2), height=0.05, divisions=4, heights=lambda x, y: 0.02 * x)
    st.Save()
    b = _baker(inp, tmp_path)
    g = b.grid
    assert "/World/Slope" not in [c.path for c in b.colliders]  # the rest mesh never collides
    np.testing.assert_allclose(b.state.rest, 0.05 + 0.02 * g.vertex_x[None, :].repeat(g.nv + 1, 0),
                               atol=1e-6)
    param_io.author_ground_params(st.GetPrimAtPath("/World/Ground"), {"rest_mesh": "/World/Nope"})
    st.Save()
    with pytest.raises(ParameterError, match=r"attribute </World/Ground>\.layeredGround:restMesh = "
                                             r"</World/Nope>: no such prim"):
        _baker(inp, tmp_path)
    bumpy = tmp_path / "bumpy.usda"
    st = A.new_stage(str(bumpy), start=1, end=2)
    A.add_ground(st, "/World/Ground", size=(1, 1), divisions=4, heights=lambda x, y: 0.01 * (x + y))
    A.add_sphere(st, "/World/Ball", 0.1, [(1, (0, 0, 0.1))])
    param_io.author_ground_params(st.GetPrimAtPath("/World/Ground"), {**SMALL, "rest_surface": "flat"})
    st.Save()
    rest = _baker(bumpy, tmp_path).state.rest
    assert np.all(rest == pytest.approx(0.01))  # the ground's highest point


@pytest.mark.parametrize("up", ["Z", "Y"])
def test_rectangle_sets_the_grid_and_is_recorded(up, tmp_path):
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up=up, start=1, end=2)
    ground = A.add_ground(st, "/World/Ground", size=(2, 2))
    A.add_sphere(st, "/World/Ball", 0.1, [(1, (0, 0, 0.1)), (2, (0, 0, 0.0))])
    rect = (-0.5, -0.25, 0.5, 0.75)  # x and y (Z up) or x and z (Y up)
    param_io.author_ground_params(ground.GetPrim(), {**SMALL, "cell_size": 0.05, "rectangle": rect})
    st.Save()
    b = _baker(inp, tmp_path)
    assert (b.grid.nu, b.grid.nv) == (20, 20)
    assert (b.grid.x0, b.grid.y0) == ((-0.5, -0.25) if up == "Z" else (-0.5, -0.75))  # ground y = -z
    out = tmp_path / "o.usda"
    assert cli.main(["bake", str(inp), str(out), "-q"]) == 0
    baked = Usd.Stage.Open(str(out))
    recorded = baked.GetPrimAtPath("/LayeredGround").GetAttribute("layeredGround:rectangle").Get()
    assert tuple(recorded) == rect


# ----------------------------------------------------------------------
# The samples


#: The values the samples author: those a flag of usdlayer bake can override.
FLAGGED = ("preset", "layer_count", "cell_size", "layer_spacing", "tile_size")


@pytest.mark.parametrize("name", ["ball_drop", "xing"])
def test_samples_carry_the_schema_at_the_defaults(name, tmp_path):
    """A sample bakes with no flags, exactly as a bake with no schema and no flags
    did: its ground authors, at their defaults, the values that have a flag (so
    --params keeps working for all the others)."""
    src = tmp_path / f"{name}.usda"
    copy_sample(name, src)  # with its crate cache (xing's animation)
    b = _baker(src, tmp_path)
    assert b.scene.ground.path == "/World/Ground"
    assert b.merged.values() == Params().values()
    material = load_preset("mud")
    for s in SPECS:
        expected = (f"attribute </World/Ground>.{s.usd}" if s.name in FLAGGED else
                    "preset mud" if s.name in material else "default")
        assert b.merged.origin[s.name] == expected
    stage = Usd.Stage.Open(str(src))
    for c in b.colliders:
        assert stage.GetPrimAtPath(c.path).HasAPI(tokens.COLLIDER_API)
    help_text = cli.build_parser()._subparsers._group_actions[0].choices["bake"].format_help()
    assert all(f"--{name.replace('_', '-')} " in help_text for name in FLAGGED)
