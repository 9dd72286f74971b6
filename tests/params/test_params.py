"""The parameter model: precedence of its five sources, and errors that name
the attribute, the prim and the value, before any output file exists.

Precedence, weakest first: defaults, preset, --params file, the ground
prim's authored layeredGround:* attributes, flags. The values a bake used
are read back from the Baker (no frame is baked) or from the output's
</LayeredGround>, where every one is authored.
"""

from __future__ import annotations

import warnings

import pytest
from pxr import Sdf, Usd

from usd_layered_ground import cli
from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.errors import ParameterError, RenamedWarning
from usd_layered_ground.params import (RENAMED, SPEC_BY_NAME, SPECS, Params, ParamSources,
                                       load_params_file, load_preset, merge, read_params_file, renamed)
from samples import authoring as A
from usd_layered_ground.usd import parameters as param_io

FAST = ["--cell-size", "0.1", "--tile-size", "8", "-qq"]


def _stage(path, **attrs):
    """A 1 m ground with a ball falling into it over 4 frames; ``attrs`` are
    layeredGround:* values authored on </World/Ground>, by parameter name."""
    st = A.new_stage(str(path), start=1, end=4)
    ground = A.add_ground(st, "/World/Ground", size=(1, 1))
    A.add_sphere(st, "/World/Ball", 0.1, [(1, (0, 0, 0.15)), (4, (0, 0, 0.0))])
    if attrs:
        param_io.author_ground_params(ground.GetPrim(), attrs)
    st.Save()
    return path


def _params(inp, tmp_path, *, below=(), above=()) -> Params:
    """The parameters a bake of ``inp`` would use (nothing is baked)."""
    return Baker(BakeRequest(str(inp), str(tmp_path / "o.usdc"),
                             ParamSources(list(below), list(above)))).params


def _toml(tmp_path, text: str):
    path = tmp_path / "p.toml"
    path.write_text(text)
    return path


# ----------------------------------------------------------------------
# One test per precedence level: each overrides the level below it.


def test_preset_overrides_defaults(tmp_path):
    inp = _stage(tmp_path / "in.usda", preset="snow")
    p = _params(inp, tmp_path)
    snow = load_preset("snow")
    assert Params().ring_count == 7 and p.ring_count == snow["ring_count"] == 4
    assert p.ring_heights == tuple(snow["ring_heights"])
    assert p.origin["ring_count"] == "preset snow"
    assert p.origin["preset"] == "attribute </World/Ground>.layeredGround:preset"


def test_params_file_overrides_preset(tmp_path):
    inp = _stage(tmp_path / "in.usda", preset="snow")
    toml = _toml(tmp_path, "blend_fraction = 0.9\ncompression = 0.25\n")
    p = _params(inp, tmp_path, below=[("parameter file", load_params_file(toml))])
    assert load_preset("snow")["blend_fraction"] == 0.3 and p.blend_fraction == 0.9 and p.compression == 0.25
    assert p.origin["blend_fraction"] == "parameter file"


def test_stage_attributes_override_params_file(tmp_path):
    inp = _stage(tmp_path / "in.usda", layer_count=5, blend_fraction=0.7)
    toml = _toml(tmp_path, "layer_count = 3\nblend_fraction = 0.2\n")
    with pytest.warns(UserWarning, match=r"layer_count, blend_fraction from parameter file not used: "
                                         r"the stage authors them on </World/Ground>, which ranks above"):
        p = _params(inp, tmp_path, below=[("parameter file", load_params_file(toml))])
    assert p.layer_count == 5 and p.blend_fraction == 0.7
    assert p.origin["layer_count"] == "attribute </World/Ground>.layeredGround:layerCount"


def test_flags_override_stage_attributes(tmp_path):
    inp = _stage(tmp_path / "in.usda", layer_count=5, tile_size=16)
    p = _params(inp, tmp_path, above=[("flag --layer-count", {"layer_count": 4})])
    assert p.layer_count == 4 and p.tile_size == 16
    assert p.origin["layer_count"] == "flag --layer-count"


def test_the_preset_can_be_chosen_at_any_level(tmp_path):
    inp = _stage(tmp_path / "in.usda", preset="snow")
    sand = [("parameter file", {"preset": "sand"})]
    with pytest.warns(UserWarning, match=r"preset from parameter file not used: "
                                         r"the stage authors it on </World/Ground>, which ranks above"):
        assert _params(inp, tmp_path, below=sand).preset == "snow"  # the attribute beats the file
    p = _params(inp, tmp_path, below=sand, above=[("flag --preset", {"preset": "mud"})])
    assert p.preset == "mud" and p.ring_count == 7  # the flag beats the attribute
    plain = _stage(tmp_path / "plain.usda")
    p = _params(plain, tmp_path, below=sand)
    assert p.preset == "sand" and p.ring_metric == "euclidean"


def test_cli_wires_all_five_levels(tmp_path):
    """One bake through the command line; the output records where each value landed."""
    inp = _stage(tmp_path / "in.usda", preset="snow", layer_count=5, blend_fraction=0.7)
    toml = _toml(tmp_path, "layer_count = 3\nblend_fraction = 0.2\ncompression = 0.5\n")
    out = tmp_path / "o.usda"
    assert cli.main(["bake", str(inp), str(out), "--params", str(toml), "--tile-size", "8",
                     "--cell-size", "0.1", "-q"]) == 0
    stage = Usd.Stage.Open(str(out))
    prim = stage.GetPrimAtPath("/LayeredGround")

    def get(name):
        return prim.GetAttribute(f"layeredGround:{name}").Get()

    assert get("preset") == "snow"  # attribute
    assert get("ringCount") == load_preset("snow")["ring_count"]  # preset, under everything else
    assert get("compression") == 0.5  # file over preset
    assert get("layerCount") == 5 and get("blendFraction") == pytest.approx(0.7)  # attribute over file
    assert get("tileSize") == 8 and get("cellSize") == 0.1  # flags


def test_float_attributes_read_as_the_decimals_written(tmp_path):
    """A float attribute holds 0.1 as float32; it reads back as 0.1, so a value
    authored on the stage equals the same value given as a flag or in a file."""
    inp = _stage(tmp_path / "in.usda", blend_fraction=0.1, ring_heights=(0.1, 0.3, 0.1, 0.0, 0.0, 0.0, 0.0))
    stage = Usd.Stage.Open(str(inp))
    sources = param_io.read_ground_params(stage.GetPrimAtPath("/World/Ground"))
    values = {k: v for _, d in sources for k, v in d.items()}
    assert values["blend_fraction"] == 0.1 and values["ring_heights"] == [0.1, 0.3, 0.1, 0.0, 0.0, 0.0, 0.0]


def test_params_defaults_are_the_specs_defaults():
    """SPECS is the one source; Params() must not drift from it."""
    for spec in SPECS:
        assert getattr(Params(), spec.name) == spec.default, spec.name
    assert merge().values() == Params().values()


def test_one_name_per_parameter_with_its_attribute():
    """Each parameter's key (its TOML key, Python keyword and flag) is the snake_case of
    its attribute; the display name is the attribute's words; the deprecated spellings
    name parameters and shadow none."""
    assert RENAMED == {"cell": "cell_size", "layers": "layer_count", "spacing": "layer_spacing",
                       "tile": "tile_size", "rings": "ring_count", "blend": "blend_fraction"}
    assert not set(RENAMED) & set(SPEC_BY_NAME) and set(RENAMED.values()) <= set(SPEC_BY_NAME)
    for spec in SPECS:
        local = spec.usd.split(":", 1)[1]
        assert spec.usd == f"layeredGround:{local}"
        assert spec.display.replace(" ", "").lower() == local.lower(), spec.usd
        assert spec.key == spec.name, spec.usd
        assert spec.flag == "--" + spec.name.replace("_", "-")
    assert SPEC_BY_NAME["save_mib"].display == "Save MiB" and SPEC_BY_NAME["save_mib"].key == "save_mib"
    assert SPEC_BY_NAME["cell_size"].flag == "--cell-size"


def test_new_names_in_files_and_sources(tmp_path):
    toml = tmp_path / "p.toml"
    toml.write_text('layer_count = 4\ncell_size = "10cm"\nblend_fraction = 0.25\nring_count = 7\n')
    assert read_params_file(toml) == ({"layer_count": 4, "cell_size": "10cm", "blend_fraction": 0.25,
                                       "ring_count": 7}, [])
    p = merge(("parameter file", load_params_file(toml)),
              ("keywords", {"tile_size": 8, "layer_spacing": 0.05}))
    assert (p.layer_count, p.cell_size, p.blend_fraction, p.tile_size, p.layer_spacing) == \
        (4, "10cm", 0.25, 8, 0.05)
    assert p.origin["tile_size"] == "keywords"
    with pytest.raises(ParameterError, match=r"unknown parameter\(s\) layer_cuont; known: preset, "
                                             r".*cell_size.*\(each its attribute's name in snake_case\)"):
        merge(("flags", {"layer_cuont": 2}))


def test_deprecated_spellings_still_mean_their_parameters(tmp_path):
    """The old short keys are read as the new ones: renamed in files and merged sources
    (silently there: read_params_file names them for the caller's warning), refused beside
    the new spelling of the same parameter, and Params' old attribute names warn."""
    toml = tmp_path / "p.toml"
    toml.write_text('layers = 4\ncell = "10cm"\nblend = 0.25\nrings = 7\ntile = 8\nspacing = 0.05\n')
    values, old = read_params_file(toml)
    assert values == {"layer_count": 4, "cell_size": "10cm", "blend_fraction": 0.25, "ring_count": 7,
                      "tile_size": 8, "layer_spacing": 0.05}
    assert old == ["layers", "cell", "blend", "rings", "tile", "spacing"]
    assert renamed(["layers", "preset"], "parameter file @p.toml@") == [
        "parameter file @p.toml@: layers is deprecated, use layer_count (layeredGround:layerCount)"]
    assert renamed(["cell"], "", flags=True) == ["--cell is deprecated, use --cell-size (layeredGround:cellSize)"]
    p = merge(("parameter file", values), ("old keys", {"tile": 16, "blend": 0.5}))
    assert (p.tile_size, p.blend_fraction, p.origin["tile_size"]) == (16, 0.5, "old keys")
    assert merge(("a", {"layers": None, "layer_count": 3})).layer_count == 3  # None: not given
    with pytest.warns(RenamedWarning, match=r"Params.layers is renamed layer_count"):
        assert p.layers == 4
    with pytest.raises(AttributeError):
        p.no_such_name
    toml.write_text("layers = 4\nlayer_count = 5\n")
    with pytest.raises(ParameterError, match=r"layer_count and layers are the same parameter "
                                             r"\(layeredGround:layerCount\); give one"):
        load_params_file(toml)


# ----------------------------------------------------------------------
# Invalid values: exit 2, one line naming attribute, prim and value, no file.

INVALID = {
    "ring heights of length 5 with 7 rings": (
        {"ring_heights": (0.1, 0.3, 0.1, 0.0, 0.0)},
        ["</World/Ground>.layeredGround:ringHeights", "[0.1, 0.3, 0.1, 0, 0]", "5 values",
         "ring_count = 7 (layeredGround:ringCount, from preset mud)"]),
    "negative spacing": (
        {"layer_spacing": -0.02},
        ["</World/Ground>.layeredGround:layerSpacing", "-0.02", "> 0"]),
    "filter size 0": (
        {"filter_sizes": (1, 1, 0, 2, 3, 3, 3)},
        ["</World/Ground>.layeredGround:filterSizes", "[1, 1, 0, 2, 3, 3, 3]", "1 to 32"]),
    "unknown preset": (
        {"preset": "clay"},
        ["</World/Ground>.layeredGround:preset", "unknown preset 'clay'", "mud, sand, snow"]),
    "height field without an image": (
        {"rest_surface": "heightField"},
        ["</World/Ground>.layeredGround:restSurface", "needs layeredGround:restHeightField"]),
}


@pytest.mark.parametrize("case", INVALID)
def test_invalid_attribute_exits_2_with_one_line_before_any_file(case, tmp_path, capsys):
    attrs, words = INVALID[case]
    inp = _stage(tmp_path / "in.usda", **attrs)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    assert cli.main(["bake", str(inp), str(out_dir / "o.usdc")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("usdlayer: error: attribute <"), err
    for w in words:
        assert w in err, (w, err)
    assert list(out_dir.iterdir()) == []


@pytest.mark.parametrize("flag, words", [
    (["--layer-spacing=-1cm"], ["--layer-spacing", "'-1cm'", "> 0"]),
    (["--preset", "clay"], ["--preset", "'clay'", "mud, sand, snow"]),
])
def test_invalid_flag_names_the_flag(flag, words, tmp_path, capsys):
    inp = _stage(tmp_path / "in.usda")
    assert cli.main(["bake", str(inp), str(tmp_path / "o.usdc"), *flag]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and all(w in err for w in words), err
    assert not list(tmp_path.glob("o*"))


def _author_raw(path, fn):
    st = Usd.Stage.Open(str(path))
    fn(st.GetPrimAtPath("/World/Ground"))
    st.Save()


@pytest.mark.parametrize("what, author, words", [
    ("typo", lambda p: p.CreateAttribute("layeredGround:layerCuont", Sdf.ValueTypeNames.Int).Set(4),
     ["layeredGround:layerCuont", "not a LayeredGroundAPI property"]),
    ("animated", lambda p: [p.CreateAttribute("layeredGround:layerCount", Sdf.ValueTypeNames.Int)
                            .Set(v, t) for t, v in ((1, 4), (2, 5))],
     ["layeredGround:layerCount", "2 time samples"]),
    ("two targets", lambda p: p.CreateRelationship("layeredGround:restMesh", custom=False)
     .SetTargets(["/World/A", "/World/B"]), ["layeredGround:restMesh", "targets 2 prims"]),
    ("wrong type", lambda p: p.CreateAttribute("layeredGround:layerCount", Sdf.ValueTypeNames.Float)
     .Set(2.5), ["layeredGround:layerCount", "= 2.5", "whole number"]),
])
def test_unreadable_attribute_is_a_one_line_error(what, author, words, tmp_path):
    inp = _stage(tmp_path / "in.usda")
    _author_raw(inp, author)
    with pytest.raises(ParameterError) as info:
        _params(inp, tmp_path)
    msg = str(info.value)
    assert "\n" not in msg and "</World/Ground>" in msg and all(w in msg for w in words), msg


def test_preset_overridden_everywhere_warns(tmp_path):
    """A stage authoring every value leaves a --preset flag nothing to set: say so."""
    inp = _stage(tmp_path / "in.usda", **merge().values())
    with pytest.warns(UserWarning, match="preset snow from flag --preset sets no value: the "
                                         "attributes of </World/Ground> give all of ring_count, "):
        p = _params(inp, tmp_path, above=[("flag --preset", {"preset": "snow"})])
    assert p.ring_count == 7
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the stage's own preset and values: nothing is hidden
        assert _params(inp, tmp_path).preset == "mud"


def test_length_zero_is_auto_and_units_convert(tmp_path):
    inp = _stage(tmp_path / "in.usda", cell_size=0.0, layer_spacing=0.0, resolution=20)
    p = _params(inp, tmp_path)
    assert p.cell_size == pytest.approx(1 / 20) and p.layer_spacing == p.cell_size
    p = _params(inp, tmp_path, above=[("flag --layer-spacing", {"layer_spacing": "2cm"})])
    assert p.layer_spacing == pytest.approx(0.02)


def test_a_bad_value_is_refused_even_where_a_stronger_source_outranks_it():
    """A parameter file's typo is an error, not a silently hidden value, even when the
    stage's authored attribute (which ranks above the file) sets that parameter."""
    from usd_layered_ground.errors import ParameterError
    from usd_layered_ground.params.sources import merge

    with pytest.raises(ParameterError,
                       match=r"layer_count .* from parameter file @p.toml@ = 'lots': must be a whole number"):
        merge(("parameter file @p.toml@", {"layer_count": "lots"}),
              ("attribute </World/Ground>.layeredGround:layerCount", {"layer_count": 8}))
    assert merge(("parameter file @p.toml@", {"layer_count": 4}),
                 ("flag --layer-count", {"layer_count": 8})).layer_count == 8
