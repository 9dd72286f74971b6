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
from usd_layered_ground.errors import ParameterError
from usd_layered_ground.params import (ALIASES, SPEC_BY_NAME, SPECS, Params, ParamSources,
                                       load_params_file, load_preset, merge)
from samples import authoring as A
from usd_layered_ground.usd import parameters as param_io

FAST = ["--cell", "0.1", "--tile", "8", "-qq"]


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
    assert Params().rings == 7 and p.rings == snow["rings"] == 4
    assert p.ring_heights == tuple(snow["ring_heights"])
    assert p.origin["rings"] == "preset snow"
    assert p.origin["preset"] == "attribute </World/Ground>.layeredGround:preset"


def test_params_file_overrides_preset(tmp_path):
    inp = _stage(tmp_path / "in.usda", preset="snow")
    toml = _toml(tmp_path, "blend = 0.9\ncompression = 0.25\n")
    p = _params(inp, tmp_path, below=[("parameter file", load_params_file(toml))])
    assert load_preset("snow")["blend"] == 0.3 and p.blend == 0.9 and p.compression == 0.25
    assert p.origin["blend"] == "parameter file"


def test_stage_attributes_override_params_file(tmp_path):
    inp = _stage(tmp_path / "in.usda", layers=5, blend=0.7)
    toml = _toml(tmp_path, "layers = 3\nblend = 0.2\n")
    with pytest.warns(UserWarning, match=r"layers, blend from parameter file not used: "
                                         r"the stage authors them on </World/Ground>, which ranks above"):
        p = _params(inp, tmp_path, below=[("parameter file", load_params_file(toml))])
    assert p.layers == 5 and p.blend == 0.7
    assert p.origin["layers"] == "attribute </World/Ground>.layeredGround:layerCount"


def test_flags_override_stage_attributes(tmp_path):
    inp = _stage(tmp_path / "in.usda", layers=5, tile=16)
    p = _params(inp, tmp_path, above=[("flag --layers", {"layers": 4})])
    assert p.layers == 4 and p.tile == 16
    assert p.origin["layers"] == "flag --layers"


def test_the_preset_can_be_chosen_at_any_level(tmp_path):
    inp = _stage(tmp_path / "in.usda", preset="snow")
    sand = [("parameter file", {"preset": "sand"})]
    with pytest.warns(UserWarning, match=r"preset from parameter file not used: "
                                         r"the stage authors it on </World/Ground>, which ranks above"):
        assert _params(inp, tmp_path, below=sand).preset == "snow"  # the attribute beats the file
    p = _params(inp, tmp_path, below=sand, above=[("flag --preset", {"preset": "mud"})])
    assert p.preset == "mud" and p.rings == 7  # the flag beats the attribute
    plain = _stage(tmp_path / "plain.usda")
    p = _params(plain, tmp_path, below=sand)
    assert p.preset == "sand" and p.ring_metric == "euclidean"


def test_cli_wires_all_five_levels(tmp_path):
    """One bake through the command line; the output records where each value landed."""
    inp = _stage(tmp_path / "in.usda", preset="snow", layers=5, blend=0.7)
    toml = _toml(tmp_path, "layers = 3\nblend = 0.2\ncompression = 0.5\n")
    out = tmp_path / "o.usda"
    assert cli.main(["bake", str(inp), str(out), "--params", str(toml), "--tile", "8",
                     "--cell", "0.1", "-q"]) == 0
    stage = Usd.Stage.Open(str(out))
    prim = stage.GetPrimAtPath("/LayeredGround")

    def get(name):
        return prim.GetAttribute(f"layeredGround:{name}").Get()

    assert get("preset") == "snow"  # attribute
    assert get("ringCount") == load_preset("snow")["rings"]  # preset, under everything else
    assert get("compression") == 0.5  # file over preset
    assert get("layerCount") == 5 and get("blendFraction") == pytest.approx(0.7)  # attribute over file
    assert get("tileSize") == 8 and get("cellSize") == 0.1  # flags


def test_float_attributes_read_as_the_decimals_written(tmp_path):
    """A float attribute holds 0.1 as float32; it reads back as 0.1, so a value
    authored on the stage equals the same value given as a flag or in a file."""
    inp = _stage(tmp_path / "in.usda", blend=0.1, ring_heights=(0.1, 0.3, 0.1, 0.0, 0.0, 0.0, 0.0))
    stage = Usd.Stage.Open(str(inp))
    sources = param_io.read_ground_params(stage.GetPrimAtPath("/World/Ground"))
    values = {k: v for _, d in sources for k, v in d.items()}
    assert values["blend"] == 0.1 and values["ring_heights"] == [0.1, 0.3, 0.1, 0.0, 0.0, 0.0, 0.0]


def test_params_defaults_are_the_specs_defaults():
    """SPECS is the one source; Params() must not drift from it."""
    for spec in SPECS:
        assert getattr(Params(), spec.name) == spec.default, spec.name
    assert merge().values() == Params().values()


def test_one_name_per_parameter_with_its_attribute():
    """Each key is the snake_case of its attribute, or else that snake_case is an
    alias of it; the display name is the attribute's words; no alias shadows a key."""
    assert ALIASES == {"cell_size": "cell", "layer_count": "layers", "layer_spacing": "spacing",
                       "tile_size": "tile", "ring_count": "rings", "blend_fraction": "blend"}
    assert not set(ALIASES) & set(SPEC_BY_NAME)
    for spec in SPECS:
        local = spec.usd.split(":", 1)[1]
        assert spec.usd == f"layeredGround:{local}"
        assert spec.display.replace(" ", "").lower() == local.lower(), spec.usd
        assert spec.key == spec.name or ALIASES[spec.key] == spec.name
    assert SPEC_BY_NAME["save_mib"].display == "Save MiB" and SPEC_BY_NAME["save_mib"].key == "save_mib"


def test_aliases_mean_their_parameters_in_files_and_sources(tmp_path):
    toml = tmp_path / "p.toml"
    toml.write_text('layer_count = 4\ncell_size = "10cm"\nblend_fraction = 0.25\nring_count = 7\n')
    values = load_params_file(toml)
    assert values == {"layers": 4, "cell": "10cm", "blend": 0.25, "rings": 7}
    p = merge(("parameter file", values), ("keywords", {"tile_size": 8, "layer_spacing": 0.05}))
    assert (p.layers, p.cell, p.blend, p.tile, p.spacing) == (4, "10cm", 0.25, 8, 0.05)
    assert p.origin["tile"] == "keywords"
    assert merge(("a", {"layers": None, "layer_count": 3})).layers == 3  # None: not given
    toml.write_text("layers = 4\nlayer_count = 5\n")
    with pytest.raises(ParameterError, match=r"layers and layer_count are the same parameter "
                                             r"\(layeredGround:layerCount\); give one"):
        load_params_file(toml)
    with pytest.raises(ParameterError, match=r"unknown parameter\(s\) layer_cuont; known: preset, "
                                             r".*or an attribute's name in snake_case: cell_size"):
        merge(("flags", {"layer_cuont": 2}))


# ----------------------------------------------------------------------
# Invalid values: exit 2, one line naming attribute, prim and value, no file.

INVALID = {
    "ring heights of length 5 with 7 rings": (
        {"ring_heights": (0.1, 0.3, 0.1, 0.0, 0.0)},
        ["</World/Ground>.layeredGround:ringHeights", "[0.1, 0.3, 0.1, 0, 0]", "5 values",
         "rings = 7 (layeredGround:ringCount, from preset mud)"]),
    "negative spacing": (
        {"spacing": -0.02},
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
    (["--spacing=-1cm"], ["--spacing", "'-1cm'", "> 0"]),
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
                                         "attributes of </World/Ground> give all of rings, "):
        p = _params(inp, tmp_path, above=[("flag --preset", {"preset": "snow"})])
    assert p.rings == 7
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the stage's own preset and values: nothing is hidden
        assert _params(inp, tmp_path).preset == "mud"


def test_length_zero_is_auto_and_units_convert(tmp_path):
    inp = _stage(tmp_path / "in.usda", cell=0.0, spacing=0.0, resolution=20)
    p = _params(inp, tmp_path)
    assert p.cell == pytest.approx(1 / 20) and p.spacing == p.cell
    p = _params(inp, tmp_path, above=[("flag --spacing", {"spacing": "2cm"})])
    assert p.spacing == pytest.approx(0.02)


def test_a_bad_value_is_refused_even_where_a_stronger_source_outranks_it():
    """A parameter file's typo is an error, not a silently hidden value, even when the
    stage's authored attribute (which ranks above the file) sets that parameter."""
    from usd_layered_ground.errors import ParameterError
    from usd_layered_ground.params.sources import merge

    with pytest.raises(ParameterError, match=r"layers .* from parameter file @p.toml@ = 'lots': must be a whole number"):
        merge(("parameter file @p.toml@", {"layers": "lots"}), ("attribute </World/Ground>.layeredGround:layerCount",
                                                                {"layers": 8}))
    assert merge(("parameter file @p.toml@", {"layers": 4}), ("flag --layers", {"layers": 8})).layers == 8
