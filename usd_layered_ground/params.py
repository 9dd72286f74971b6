"""The one parameter model: defaults, presets, parameter files and flags.

Every parameter is declared once in :data:`SPECS` with its USD name, type,
default, units and valid range. Sources are merged weakest first (defaults,
preset, ``--params`` TOML file, command-line flags) and the merged set is
validated in full before the first frame is baked.

Lengths (``cell``, ``spacing``) are in stage units. Wherever a length is
given as text it may carry a unit suffix (``2cm``, ``0.5m``, ``10mm``); it is
converted with the stage's ``metersPerUnit`` when the scene is known.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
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
    """Declaration of one parameter."""

    name: str  #: Python and TOML name (snake_case)
    usd: str  #: attribute name on the ground prim's LayeredGroundAPI
    kind: str  #: "int", "float", "length", "bool", "str", "floats", "ints"
    default: Any
    doc: str
    display: str
    choices: tuple[str, ...] = ()


SPECS: tuple[Spec, ...] = (
    Spec("preset", "layeredGround:preset", "str", "mud",
         "Material preset whose values sit under the parameter file and flags.",
         "Preset", ("mud", "snow", "sand")),
    Spec("cell", "layeredGround:cellSize", "length", None,
         "Edge length of one grid face, stage units (or with a unit suffix: 2cm). "
         f"Default: the ground's longer side / {DEFAULT_RESOLUTION}. Must be > 0.",
         "Cell Size"),
    Spec("layers", "layeredGround:layerCount", "int", 16,
         "Number of layers in the stack, top layer included. 1 to 1024.",
         "Layer Count"),
    Spec("spacing", "layeredGround:layerSpacing", "length", None,
         "Vertical distance between two layers, stage units (or with a unit suffix). "
         "Default: the cell size. Must be > 0.",
         "Layer Spacing"),
    Spec("tile", "layeredGround:tileSize", "int", 32,
         "Faces along a tile's side; one UsdGeom.Mesh per layer per tile. 4 to 4096.",
         "Tile Size"),
    Spec("rings", "layeredGround:ringCount", "int", 7,
         "Number of rings grown around the contact region of the top layer "
         "(thesis IV.5.3). 0 to 64.",
         "Ring Count"),
    Spec("ring_heights", "layeredGround:ringHeights", "floats", (0.1, 0.3, 0.1, 0.0, 0.0, 0.0, 0.0),
         "Translation height of each ring, as a fraction of the collider's penetration "
         "depth below the top surface, before the displacement scale. One value per ring, "
         "each in [-10, 10].",
         "Ring Heights"),
    Spec("filter_sizes", "layeredGround:filterSizes", "ints", (1, 1, 2, 2, 3, 3, 3),
         "Adaptive filter half-width s of each ring: a vertex of ring r becomes the mean of "
         "the (2 s + 1)^2 vertices around it (thesis III.2.5). One value per ring, each 1 to 32.",
         "Filter Sizes"),
    Spec("displacement_scale", "layeredGround:displacementScale", "float", 2.0,
         "Multiplier applied to every ring height. 0 to 100.",
         "Displacement Scale"),
    Spec("displacement_max", "layeredGround:displacementMax", "float", 3.0,
         "Highest rise of the top layer above its rest surface, in layer spacings. 0 to 1000.",
         "Displacement Max"),
    Spec("ring_metric", "layeredGround:ringMetric", "str", "grid",
         "How rings are measured: 'grid' grows them one vertex at a time as Maya's grow "
         "selection does (the thesis's rings); 'euclidean' uses the exact distance to the "
         "contact region and interpolates ring heights linearly (the cure for blocky rings "
         "the thesis names).",
         "Ring Metric", ("grid", "euclidean")),
    Spec("blend", "layeredGround:blendFraction", "float", 0.5,
         "Fraction of the displacement given to vertices toward the sides of a lateral "
         "motion, averaged with the previous frame's height (thesis IV.6.2). 0 to 1.",
         "Blend Fraction"),
    Spec("downward_angle", "layeredGround:downwardAngle", "float", 45.0,
         "Motion steeper than this many degrees below the surface plane counts as "
         "downward (thesis IV.6.1: 45 to 90 degrees). 0 to 90.",
         "Downward Angle"),
    Spec("compression", "layeredGround:compression", "float", 0.0,
         "Fraction of the carved volume that is compacted and not displaced upward. 0 to 1.",
         "Compression"),
    Spec("conserve", "layeredGround:conserve", "bool", False,
         "When true, ring heights are rescaled every frame so that the displaced volume "
         "equals the carved volume times (1 - compression) (thesis III.2.4).",
         "Conserve Mass"),
    Spec("max_substeps", "layeredGround:maxSubsteps", "int", 256,
         "Upper bound on the sub-frame samples taken for a collider that moves more than "
         "half a cell between frames. 1 to 100000.",
         "Max Sub-steps"),
    Spec("save_every", "layeredGround:saveEvery", "int", 50,
         "Frames between two saves of a .usdc output; crate saves append, so memory stays "
         "bounded. 1 to 100000.",
         "Save Every"),
)

SPEC_BY_NAME = {s.name: s for s in SPECS}

_RANGES: dict[str, tuple[float, float]] = {
    "layers": (1, 1024), "tile": (4, 4096), "rings": (0, 64),
    "displacement_scale": (0, 100), "displacement_max": (0, 1000), "blend": (0, 1),
    "downward_angle": (0, 90), "compression": (0, 1), "max_substeps": (1, 100000),
    "save_every": (1, 100000),
}


@dataclass
class Params:
    """Merged, validated parameters. Lengths may still be text until resolved."""

    preset: str = "mud"
    cell: float | str | None = None
    layers: int = 16
    spacing: float | str | None = None
    tile: int = 32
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
    save_every: int = 50
    #: where each value came from, for error messages ("flag --layers", "preset mud")
    origin: dict[str, str] = field(default_factory=dict, repr=False, compare=False)

    def values(self) -> dict[str, Any]:
        return {s.name: getattr(self, s.name) for s in SPECS}


def preset_names() -> list[str]:
    files = resources.files("usd_layered_ground") / "presets"
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))


def load_preset(name: str) -> dict[str, Any]:
    names = preset_names()
    if name not in names:
        raise ParameterError(f"unknown preset {name!r}; available: {', '.join(names)}")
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


def merge(*sources: tuple[str, dict[str, Any]]) -> Params:
    """Merge ``(origin, values)`` sources weakest first, then validate.

    The preset named by the strongest source that names one is applied just
    above the defaults, whichever source named it.
    """
    preset = "mud"
    preset_origin = "default"
    for origin, values in sources:
        if values.get("preset") is not None:
            preset, preset_origin = values["preset"], origin
    try:
        preset_values = load_preset(preset)
    except ParameterError as exc:
        raise ParameterError(f"{preset_origin}: {exc}") from None
    p = Params()
    p.origin = {s.name: "default" for s in SPECS}
    for origin, values in (("preset " + preset, preset_values), *sources):
        for key, value in values.items():
            if value is None:
                continue
            setattr(p, key, value)
            p.origin[key] = origin
    p.preset = preset
    p.origin["preset"] = preset_origin
    validate(p)
    return p


def _fail(p: Params, name: str, msg: str) -> None:
    spec = SPEC_BY_NAME[name]
    raise ParameterError(
        f"{name} ({spec.usd}) = {getattr(p, name)!r} from {p.origin.get(name, 'default')}: {msg}")


def validate(p: Params) -> None:
    """Check every value; raise :class:`ParameterError` naming the first bad one."""
    for spec in SPECS:
        v = getattr(p, spec.name)
        if spec.kind == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                if isinstance(v, float) and v.is_integer():
                    setattr(p, spec.name, int(v))
                else:
                    _fail(p, spec.name, "must be a whole number")
        elif spec.kind == "float":
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                _fail(p, spec.name, "must be a finite number")
            setattr(p, spec.name, float(v))
        elif spec.kind == "bool":
            if not isinstance(v, bool):
                _fail(p, spec.name, "must be true or false")
        elif spec.kind == "str":
            if not isinstance(v, str) or (spec.choices and spec.name != "preset" and v not in spec.choices):
                _fail(p, spec.name, f"must be one of {', '.join(spec.choices)}")
        elif spec.kind == "length":
            if v is not None:
                if isinstance(v, str):
                    parse_length(v, 1.0, what=spec.name)  # syntax check now, units later
                elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                    _fail(p, spec.name, "must be a length > 0")
        elif spec.kind in ("floats", "ints"):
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
                if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in seq):
                    _fail(p, spec.name, "must be a list of finite numbers")
                seq = tuple(float(x) for x in seq)
            setattr(p, spec.name, seq)
        lo_hi = _RANGES.get(spec.name)
        if lo_hi and not (lo_hi[0] <= getattr(p, spec.name) <= lo_hi[1]):
            _fail(p, spec.name, f"must be in [{lo_hi[0]}, {lo_hi[1]}]")
    for name in ("ring_heights", "filter_sizes"):
        if len(getattr(p, name)) != p.rings:
            _fail(p, name, f"has {len(getattr(p, name))} values but rings = {p.rings}; give one per ring")
    if any(not -10 <= h <= 10 for h in p.ring_heights):
        _fail(p, "ring_heights", "each value must be in [-10, 10]")
    if any(not 1 <= s <= 32 for s in p.filter_sizes):
        _fail(p, "filter_sizes", "each filter size must be 1 to 32")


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
