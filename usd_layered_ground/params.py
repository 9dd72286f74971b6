"""The one parameter model: defaults, presets, parameter files, the stage's
own attributes and flags.

Every parameter is declared once in :data:`SPECS` with its USD name, type,
default, units, valid range, doc string and display name. The USD schema
(``schemas/layeredGround/schema.usda``, written by ``python
schemas/generate.py`` in a checkout), ``usdlayer bake --help`` and README's
table (``python docs/params_table.py``) are rendered from it.

Sources are merged weakest first: the defaults, the preset, the ``--params``
TOML file, the ``layeredGround:*`` attributes authored on the input's ground
prim, and the command-line flags (see :class:`ParamSources`). The merged set
is validated in full before the first frame is baked.

Lengths (``cell``, ``spacing``) are in stage units. Wherever a length is
given as text it may carry a unit suffix (``2cm``, ``0.5m``, ``10mm``); it is
converted with the stage's ``metersPerUnit`` when the scene is known. A
length of 0 means auto.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import ParameterError

#: Faces along the ground's longer side when no cell size is given.
DEFAULT_RESOLUTION = 128

_UNIT_METERS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "km": 1000.0, "in": 0.0254, "ft": 0.3048}
_LENGTH_RE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([a-z]*)\s*$")


@dataclass(frozen=True)
class Spec:
    """Declaration of one parameter: the one source of its names, type, default
    and documentation. The USD schema (``schemas/layeredGround/schema.usda``),
    ``usdlayer bake --help`` and README's table are all rendered from it."""

    name: str  #: Python and TOML name (snake_case)
    usd: str  #: property name in LayeredGroundAPI (or LayeredGroundColliderAPI)
    #: "int", "float", "length", "bool", "str", "floats", "ints", "rect", "path", "asset"
    kind: str
    default: Any
    text: str  #: meaning and units; the valid range is appended from the fields below
    display: str  #: displayName in the schema
    choices: tuple[str, ...] = ()
    range: tuple[float, float] | None = None  #: inclusive bounds of a number
    each: tuple[float, float] | None = None  #: inclusive bounds of each value of a list

    @property
    def valid(self) -> str:
        """The valid range, as one sentence."""
        if self.choices:
            return f"One of: {', '.join(self.choices)}."
        if self.range:
            return f"Valid range: {self.range[0]:g} to {self.range[1]:g}."
        if self.each:
            return f"Valid range: each value {self.each[0]:g} to {self.each[1]:g}."
        return {"length": "Valid range: 0 (auto) or more.",
                "bool": "Valid values: true, false.",
                "rect": "Valid: each max greater than its min, or all four 0 (auto).",
                "path": "Valid: one Mesh prim, or no target.",
                "asset": "Valid: an image path, or empty."}.get(self.kind, "")

    @property
    def doc(self) -> str:
        """The full documentation: meaning, units and valid range."""
        return f"{self.text} {self.valid}".strip()


SPECS: tuple[Spec, ...] = (
    Spec("preset", "layeredGround:preset", "str", "mud",
         "Material preset: its values sit above the defaults and below the parameter file, "
         "the ground prim's attributes and the flags.",
         "Preset", ("mud", "snow", "sand")),
    Spec("rectangle", "layeredGround:rectangle", "rect", None,
         "The ground rectangle (x min, y min, x max, y max), world space, stage units, along "
         "the stage's horizontal axes (x and y on a Z-up stage, x and z on a Y-up one). "
         "Auto: the ground mesh's world extent.",
         "Rectangle"),
    Spec("cell", "layeredGround:cellSize", "length", None,
         "Edge length of one grid face, stage units (a parameter file or flag may add a unit "
         "suffix: 2cm). Auto: the rectangle's longer side / resolution.",
         "Cell Size"),
    Spec("resolution", "layeredGround:resolution", "int", DEFAULT_RESOLUTION,
         "Faces along the rectangle's longer side when the cell size is auto.",
         "Resolution", range=(1, 65536)),
    Spec("layers", "layeredGround:layerCount", "int", 16,
         "Number of layers in the stack, top layer included.",
         "Layer Count", range=(1, 1024)),
    Spec("spacing", "layeredGround:layerSpacing", "length", None,
         "Vertical distance between two layers, stage units (or with a unit suffix). "
         "Auto: the cell size.",
         "Layer Spacing"),
    Spec("tile", "layeredGround:tileSize", "int", 32,
         "Faces along a tile's side; one UsdGeom.Mesh per layer per tile.",
         "Tile Size", range=(4, 4096)),
    Spec("rest_surface", "layeredGround:restSurface", "str", "ground",
         "The surface the top layer rests on; layer k lies k spacings below it. 'ground': "
         "the ground mesh (flat if it is flat, else sampled by vertical rays); 'flat': a plane "
         "at the ground's highest point; 'mesh': the mesh layeredGround:restMesh targets, "
         "sampled by vertical rays; 'heightField': the image layeredGround:restHeightField "
         "names (not supported yet: a bake fails).",
         "Rest Surface", ("ground", "flat", "mesh", "heightField")),
    Spec("rest_mesh", "layeredGround:restMesh", "path", "",
         "The static mesh whose surface is the rest surface when restSurface is 'mesh'; "
         "vertices that no ray hits take the height of the nearest one that did.",
         "Rest Mesh"),
    Spec("rest_height_field", "layeredGround:restHeightField", "asset", "",
         "Height field image for restSurface 'heightField'. Not supported yet: a bake with "
         "this set fails.",
         "Rest Height Field"),
    Spec("rings", "layeredGround:ringCount", "int", 7,
         "Number of rings grown around the contact region of the top layer (thesis IV.5.3).",
         "Ring Count", range=(0, 64)),
    Spec("ring_heights", "layeredGround:ringHeights", "floats", (0.1, 0.3, 0.1, 0.0, 0.0, 0.0, 0.0),
         "Translation height of each ring, as a fraction of the collider's penetration "
         "depth below the top surface, before the displacement scale. One value per ring.",
         "Ring Heights", each=(-10, 10)),
    Spec("filter_sizes", "layeredGround:filterSizes", "ints", (1, 1, 2, 2, 3, 3, 3),
         "Adaptive filter half-width s of each ring, in faces: a vertex of ring r becomes the "
         "mean of the (2 s + 1)^2 vertices around it (thesis III.2.5). One value per ring.",
         "Filter Sizes", each=(1, 32)),
    Spec("displacement_scale", "layeredGround:displacementScale", "float", 2.0,
         "Multiplier applied to every ring height (no unit).",
         "Displacement Scale", range=(0, 100)),
    Spec("displacement_max", "layeredGround:displacementMax", "float", 3.0,
         "Highest rise of the top layer above its rest surface, in layer spacings.",
         "Displacement Max", range=(0, 1000)),
    Spec("ring_metric", "layeredGround:ringMetric", "str", "grid",
         "How rings are measured: 'grid' grows them one vertex at a time as Maya's grow "
         "selection does (the thesis's rings); 'euclidean' uses the exact distance to the "
         "contact region and interpolates ring heights linearly (the cure for blocky rings "
         "the thesis names).",
         "Ring Metric", ("grid", "euclidean")),
    Spec("blend", "layeredGround:blendFraction", "float", 0.5,
         "Fraction of the displacement given to vertices toward the sides of a lateral "
         "motion, averaged with the previous frame's height (thesis IV.6.2).",
         "Blend Fraction", range=(0, 1)),
    Spec("downward_angle", "layeredGround:downwardAngle", "float", 45.0,
         "Motion steeper than this many degrees below the surface plane counts as "
         "downward (thesis IV.6.1: 45 to 90 degrees).",
         "Downward Angle", range=(0, 90)),
    Spec("compression", "layeredGround:compression", "float", 0.0,
         "Fraction of the carved volume that is compacted and not displaced upward.",
         "Compression", range=(0, 1)),
    Spec("conserve", "layeredGround:conserve", "bool", False,
         "When true, ring heights are rescaled every frame so that the displaced volume "
         "equals the carved volume times (1 - compression) (thesis III.2.4).",
         "Conserve Mass"),
    Spec("max_substeps", "layeredGround:maxSubsteps", "int", 256,
         "Upper bound on the sub-frame samples taken for a collider that moves more than "
         "half a cell between frames.",
         "Max Sub-steps", range=(1, 100000)),
    Spec("save_every", "layeredGround:saveEvery", "int", 500,
         "Most frames between two saves of the partial file, each a point --resume can "
         "continue from.",
         "Save Every", range=(1, 100000)),
    Spec("save_mib", "layeredGround:saveMiB", "int", 96,
         "Samples, in MiB, authored since the last save that trigger the next one sooner: "
         "a .usdc save appends, so this bounds the bake's memory whatever the frame count.",
         "Save Budget", range=(1, 65536)),
)

#: LayeredGroundColliderAPI: per-collider properties the bake honours.
COLLIDER_SPECS: tuple[Spec, ...] = (
    Spec("enabled", "layeredGround:enabled", "bool", True,
         "Whether this gprim collides with the layered ground. When true it collides even if "
         "auto-detection would miss it (it neither moves nor reaches into the layers); when "
         "false it is left out. Colliders named with --collider are used as named.",
         "Enabled"),
)

SPEC_BY_NAME = {s.name: s for s in SPECS}
SPEC_BY_USD = {s.usd: s for s in SPECS}

#: A source of parameter values: (origin, values), origin as it appears in errors
#: ("flag --layers", "parameter file @p.toml@", "attribute </World/Ground>.layeredGround:layerCount").
Source = tuple[str, dict[str, Any]]


@dataclass
class Params:
    """Merged, validated parameters. Lengths may still be text until resolved.

    ``cell``, ``spacing`` and ``rectangle`` are None for auto.
    """

    preset: str = "mud"
    rectangle: tuple[float, float, float, float] | None = None
    cell: float | str | None = None
    resolution: int = DEFAULT_RESOLUTION
    layers: int = 16
    spacing: float | str | None = None
    tile: int = 32
    rest_surface: str = "ground"
    rest_mesh: str = ""
    rest_height_field: str = ""
    rings: int = 7
    ring_heights: tuple[float, ...] = (0.1, 0.3, 0.1, 0.0, 0.0, 0.0, 0.0)
    filter_sizes: tuple[int, ...] = (1, 1, 2, 2, 3, 3, 3)
    displacement_scale: float = 2.0
    displacement_max: float = 3.0
    ring_metric: str = "grid"
    blend: float = 0.5
    downward_angle: float = 45.0
    compression: float = 0.0
    conserve: bool = False
    max_substeps: int = 256
    save_every: int = 500
    save_mib: int = 96
    #: where each value came from, for error messages ("flag --layers", "preset mud")
    origin: dict[str, str] = field(default_factory=dict, repr=False, compare=False)

    def values(self) -> dict[str, Any]:
        return {s.name: getattr(self, s.name) for s in SPECS}


@dataclass
class ParamSources:
    """Parameter sources on either side of the input stage's own values.

    ``below`` (a parameter file) is weaker than the ground prim's authored
    ``layeredGround:*`` attributes, ``above`` (the command line) stronger; the
    defaults and the preset sit under everything. Sources run weakest first.
    """

    below: list[Source] = field(default_factory=list)
    above: list[Source] = field(default_factory=list)

    def merge(self, stage: list[Source] = ()) -> "Params":
        """Merge with the stage's sources between ``below`` and ``above``, and validate."""
        return merge(*self.below, *stage, *self.above)


def preset_names() -> list[str]:
    files = resources.files("usd_layered_ground") / "presets"
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))


def load_preset(name: str) -> dict[str, Any]:
    names = preset_names()
    if name not in names:
        raise ParameterError(f"unknown preset {name!r}; known presets: {', '.join(names)}")
    text = (resources.files("usd_layered_ground") / "presets" / f"{name}.toml").read_text()
    return _check_keys(tomllib.loads(text), f"preset {name}")


def load_params_file(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"parameter file @{path}@ does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"cannot read parameter file @{path}@: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"parameter file @{path}@ is not valid TOML: {exc}") from None
    return _check_keys(data, f"parameter file @{path}@")


def _check_keys(data: dict[str, Any], where: str) -> dict[str, Any]:
    unknown = sorted(set(data) - set(SPEC_BY_NAME))
    if unknown:
        raise ParameterError(
            f"{where}: unknown parameter(s) {', '.join(unknown)}; "
            f"known: {', '.join(SPEC_BY_NAME)}")
    return data


def merge(*sources: Source) -> Params:
    """Merge ``(origin, values)`` sources weakest first, then validate.

    The preset named by the strongest source that names one is applied just
    above the defaults, whichever source named it. A value of None means "not
    given" and is skipped.
    """
    preset = "mud"
    preset_origin = "default"
    for origin, values in sources:
        if values.get("preset") is not None:
            preset, preset_origin = values["preset"], origin
    names = preset_names()
    if preset not in names:
        raise ParameterError(f"{where(preset_origin, 'preset')}: unknown preset {preset!r}; "
                             f"known presets: {', '.join(names)}")
    preset_values = load_preset(preset)
    p = Params()
    p.origin = {s.name: "default" for s in SPECS}
    for origin, values in (("preset " + preset, preset_values), *sources):
        for key, value in values.items():
            if value is None:
                continue
            if key not in SPEC_BY_NAME:
                raise ParameterError(f"{origin}: unknown parameter {key!r}; "
                                     f"known: {', '.join(SPEC_BY_NAME)}")
            setattr(p, key, value)
            p.origin[key] = origin
    p.preset = preset
    p.origin["preset"] = preset_origin
    validate(p)
    _warn_if_preset_is_moot(p, preset, preset_origin, preset_values)
    _warn_if_file_is_moot(p, sources)
    return p


def _warn_if_file_is_moot(p: Params, sources) -> None:
    """Warn when the stage's authored attributes override a parameter file's
    values: they rank above it, and a user may expect the file to win."""
    for origin, values in sources:
        if not origin.startswith("parameter file"):
            continue
        hidden = [k for k, v in values.items() if v is not None
                  and p.origin.get(k, "").startswith("attribute ")]
        if hidden:
            prims = sorted({p.origin[k].split(" ", 1)[1].split(">", 1)[0] + ">" for k in hidden})
            warnings.warn(f"{', '.join(hidden)} from {origin} set no value: the attributes of "
                          f"{', '.join(prims)} give them (flags override attributes)", stacklevel=3)


def _warn_if_preset_is_moot(p: Params, preset: str, origin: str, values: dict[str, Any]) -> None:
    """Warn when a preset chosen from one source is overridden in full by others:
    e.g. --preset on a stage that authors every value (``usdlayer init``'s)."""
    overriders = {p.origin[k] for k in values}
    if origin == "default" or not values or f"preset {preset}" in overriders:
        return

    def level(o: str) -> str:
        return "attribute" if o.startswith("attribute ") else o

    if all(level(o) == level(origin) for o in overriders):
        return  # the preset's own source sets every value too: nothing is hidden
    def short(o: str) -> str:  # attribute </World/Ground>.layeredGround:x -> its prim's attributes
        return f"the attributes of {o.split(' ', 1)[1].split('>', 1)[0]}>" if level(o) == "attribute" else o

    others = sorted({short(o) for o in overriders if level(o) != level(origin)})
    warnings.warn(f"preset {preset} from {origin} sets no value: {' and '.join(others)} give all of "
                  f"{', '.join(values)}", stacklevel=3)


def _show(v: Any) -> str:
    """A value as a user would write it: lists in brackets, text quoted, true/false."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    return repr(v)


def where(origin: str, name: str) -> str:
    """Where a value came from. An attribute names itself (prim and property);
    other origins are prefixed with the parameter's names."""
    if origin.startswith("attribute "):
        return origin
    return f"{name} ({SPEC_BY_NAME[name].usd}) from {origin}"


def _fail(p: Params, name: str, msg: str) -> None:
    origin = p.origin.get(name, "default")
    raise ParameterError(f"{where(origin, name)} = {_show(getattr(p, name))}: {msg}")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_length(p: Params, spec: Spec, v: Any) -> None:
    """A length: a number in stage units or text with a unit; 0 (in any unit) is auto."""
    if v is None:
        return
    if isinstance(v, str):
        m = _LENGTH_RE.match(v)
        if not m or (m.group(2) and m.group(2) not in _UNIT_METERS):
            _fail(p, spec.name, "expected a number in stage units or a length such as 2cm, "
                                f"0.5m, 10mm (units: {', '.join(_UNIT_METERS)})")
        number = float(m.group(1))
    elif _is_number(v):
        number = float(v)
    else:
        _fail(p, spec.name, "must be a length > 0, or 0 for auto")
    if number < 0 or not math.isfinite(number):
        _fail(p, spec.name, "must be a length > 0, or 0 for auto")
    if number == 0:
        setattr(p, spec.name, None)
    elif not isinstance(v, str):
        setattr(p, spec.name, number)


def _check_list(p: Params, spec: Spec, v: Any) -> None:
    if isinstance(v, (str, bytes)):
        _fail(p, spec.name, "must be a list of numbers")
    try:
        seq = tuple(v)
    except TypeError:
        _fail(p, spec.name, "must be a list of numbers")
    if spec.kind == "ints":
        if not all(isinstance(x, int) and not isinstance(x, bool) or
                   (isinstance(x, float) and x.is_integer()) for x in seq):
            _fail(p, spec.name, "must be a list of whole numbers")
        seq = tuple(int(x) for x in seq)
    else:
        if not all(_is_number(x) for x in seq):
            _fail(p, spec.name, "must be a list of finite numbers")
        seq = tuple(float(x) for x in seq)
    setattr(p, spec.name, seq)
    if spec.each:
        lo, hi = spec.each
        bad = [x for x in seq if not lo <= x <= hi]
        if bad:
            _fail(p, spec.name, f"holds {_show(bad[0])}; each value must be {lo:g} to {hi:g}")


def _check_rect(p: Params, spec: Spec, v: Any) -> None:
    if v is None:
        return
    try:
        seq = tuple(v)
    except TypeError:
        seq = ()
    if len(seq) != 4 or not all(_is_number(x) for x in seq):
        _fail(p, spec.name, "must be 4 finite numbers: x min, y min, x max, y max")
    seq = tuple(float(x) for x in seq)
    if seq == (0.0, 0.0, 0.0, 0.0):
        setattr(p, spec.name, None)  # auto
        return
    if not (seq[2] > seq[0] and seq[3] > seq[1]):
        _fail(p, spec.name, "each max must exceed its min (x min, y min, x max, y max), or all "
                            "four 0 for auto")
    setattr(p, spec.name, seq)


def validate(p: Params) -> None:
    """Check every value; raise :class:`ParameterError` naming the first bad one,
    where it came from, and what is allowed.

    Normalizes in place: whole floats to int, lists to tuples, lengths and
    rectangles of 0 to None (auto).
    """
    for spec in SPECS:
        v = getattr(p, spec.name)
        if spec.kind == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                if isinstance(v, float) and v.is_integer():
                    setattr(p, spec.name, int(v))
                else:
                    _fail(p, spec.name, "must be a whole number")
        elif spec.kind == "float":
            if not _is_number(v):
                _fail(p, spec.name, "must be a finite number")
            setattr(p, spec.name, float(v))
        elif spec.kind == "bool":
            if not isinstance(v, bool):
                _fail(p, spec.name, "must be true or false")
        elif spec.kind == "str":
            if not isinstance(v, str) or (spec.choices and spec.name != "preset" and v not in spec.choices):
                _fail(p, spec.name, f"must be one of {', '.join(spec.choices)}")
        elif spec.kind == "length":
            _check_length(p, spec, v)
        elif spec.kind == "rect":
            _check_rect(p, spec, v)
        elif spec.kind == "path":
            if not isinstance(v, str) or (v and not v.startswith("/")):
                _fail(p, spec.name, "must be an absolute prim path such as /World/Terrain, or empty")
        elif spec.kind == "asset":
            if not isinstance(v, str):
                _fail(p, spec.name, "must be a file path, or empty")
        elif spec.kind in ("floats", "ints"):
            _check_list(p, spec, v)
        if spec.range and not (spec.range[0] <= getattr(p, spec.name) <= spec.range[1]):
            _fail(p, spec.name, f"must be {spec.range[0]:g} to {spec.range[1]:g}")
    for name in ("ring_heights", "filter_sizes"):
        n = len(getattr(p, name))
        if n != p.rings:
            _fail(p, name, f"has {n} value{'s' * (n != 1)} but rings = {p.rings} "
                           f"({SPEC_BY_NAME['rings'].usd}, from {p.origin.get('rings', 'default')}); "
                           f"give one value per ring")
    if p.rest_surface == "mesh" and not p.rest_mesh:
        _fail(p, "rest_surface", f"needs {SPEC_BY_NAME['rest_mesh'].usd} to target a mesh")
    if p.rest_surface == "heightField":
        _fail(p, "rest_surface", "height field images are not supported yet; use 'ground', "
                                 "'flat' or 'mesh'")
    if p.rest_height_field:
        _fail(p, "rest_height_field", "height field images are not supported yet; clear it and "
                                      "use restSurface 'ground', 'flat' or 'mesh'")


def resolve(p: Params, *, size: tuple[float, float], meters_per_unit: float,
            rectangle: tuple[float, float, float, float]) -> Params:
    """The parameters a bake uses, with the auto values made explicit.

    size : (width, depth) of the ground rectangle, stage units.
    rectangle : the rectangle used, in the stage's convention (see its spec).
    Returns a copy whose ``cell`` and ``spacing`` are floats in stage units
    and whose ``rectangle`` is set.
    """
    if p.cell is not None:
        cell = parse_length(p.cell, meters_per_unit, what="cell")
    else:
        cell = max(size) / p.resolution
    spacing = parse_length(p.spacing, meters_per_unit, what="spacing") if p.spacing is not None else cell
    return replace(p, cell=cell, spacing=spacing, rectangle=tuple(float(x) for x in rectangle))


def parse_length(value: float | str, meters_per_unit: float, *, what: str) -> float:
    """A length in stage units from a number (stage units) or text with a unit suffix."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        out = float(value)
    else:
        m = _LENGTH_RE.match(str(value))
        if not m or (m.group(2) and m.group(2) not in _UNIT_METERS):
            raise ParameterError(
                f"{what} = {value!r}: expected a number in stage units or a length such as "
                f"2cm, 0.5m, 10mm (units: {', '.join(_UNIT_METERS)})")
        out = float(m.group(1))
        if m.group(2):
            out = out * _UNIT_METERS[m.group(2)] / meters_per_unit
    if not math.isfinite(out) or out <= 0:
        raise ParameterError(f"{what} = {value!r}: must be a length > 0")
    return out


def replace(p: Params, **changes: Any) -> Params:
    q = dataclasses.replace(p, **changes)
    q.origin = dict(p.origin)
    return q
