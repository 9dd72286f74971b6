"""The parameter declarations: every parameter's names, type, default,
documentation and valid range, once (:data:`SPECS`), and :class:`Params`, the
merged set a bake uses.
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from dataclasses import dataclass, field
from typing import Any

#: Faces along the ground's longer side when no cell size is given.
DEFAULT_RESOLUTION = 128

#: Units written as one word inside an attribute's name (``saveMiB``).
_UNITS = ("MiB",)
_WORD = re.compile("|".join(_UNITS) + r"|[A-Z]?[a-z0-9]+|[A-Z]+(?![a-z])")


@dataclass(frozen=True)
class Spec:
    """Declaration of one parameter: the one source of its names, type, default
    and documentation. The USD schema (``schemas/layeredGround/schema.usda``),
    ``usdlayer bake --help`` and docs/parameters.md's table are all rendered from it."""

    name: str  #: flag, Python keyword and TOML key: the attribute's name in snake_case
    usd: str  #: property name in LayeredGroundAPI (or LayeredGroundColliderAPI)
    #: "int", "float", "length", "bool", "str", "floats", "ints", "rect", "path", "asset"
    kind: str
    default: Any
    text: str  #: meaning and units; the valid range is appended from the fields below
    choices: tuple[str, ...] = ()
    range: tuple[float, float] | None = None  #: inclusive bounds of a number
    each: tuple[float, float] | None = None  #: inclusive bounds of each value of a list
    #: may be authored with time samples, read at every frame (params.keyed)
    keyable: bool = False
    #: the only values a number may take (its check names them: params.check)
    values: tuple[int, ...] = ()

    @property
    def valid(self) -> str:
        """The valid range, as one sentence."""
        if self.choices:
            return f"One of: {', '.join(self.choices)}."
        if self.values:
            return f"Valid values: {', '.join(map(str, self.values))}."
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
    def words(self) -> tuple[str, ...]:
        """The words of the attribute's name: ``layeredGround:saveMiB`` -> save, MiB."""
        return tuple(_WORD.findall(self.usd.split(":", 1)[1]))

    @property
    def key(self) -> str:
        """The attribute's name in snake_case (``save_mib``): what :attr:`name` is, for every
        parameter (tests/params/test_params.py holds them to it)."""
        return "_".join(w.lower() for w in self.words)

    @property
    def flag(self) -> str:
        """The command-line flag: ``--`` and the name with dashes (``--cell-size``)."""
        return "--" + self.name.replace("_", "-")

    @property
    def display(self) -> str:
        """displayName in the schema: the attribute's words (``Save MiB``)."""
        return " ".join(w if w.isupper() or w in _UNITS else w.capitalize() for w in self.words)

    @property
    def doc(self) -> str:
        """The full documentation: meaning, units and valid range."""
        return f"{self.text} {self.valid}".strip()


SPECS: tuple[Spec, ...] = (
    Spec("preset", "layeredGround:preset", "str", "mud",
         "Material preset: its values sit above the defaults and below the parameter file, "
         "the ground prim's attributes and the flags.",
         choices=("mud", "snow", "sand")),
    Spec("rectangle", "layeredGround:rectangle", "rect", None,
         "The ground rectangle (x min, y min, x max, y max), world space, stage units, along "
         "the stage's horizontal axes (x and y on a Z-up stage, x and z on a Y-up one). "
         "Auto: the ground mesh's world extent."),
    Spec("cell_size", "layeredGround:cellSize", "length", None,
         "Edge length of one grid face, stage units (a parameter file or flag may add a unit "
         "suffix: 2cm). Auto: the rectangle's longer side / resolution."),
    Spec("resolution", "layeredGround:resolution", "int", DEFAULT_RESOLUTION,
         "Faces along the rectangle's longer side when the cell size is auto.",
         range=(1, 65536)),
    Spec("layer_count", "layeredGround:layerCount", "int", 16,
         "Number of layers in the stack, top layer included.",
         range=(1, 1024)),
    Spec("layer_spacing", "layeredGround:layerSpacing", "length", None,
         "Vertical distance between two layers, stage units (or with a unit suffix). "
         "Auto: the cell size."),
    Spec("tile_size", "layeredGround:tileSize", "int", 32,
         "Faces along a tile's side; one UsdGeom.Mesh per layer per tile.",
         range=(4, 4096)),
    Spec("holes", "layeredGround:holes", "str", "opacity",
         "How a carved face is written. 'opacity': displayOpacity 0 and holeIndices, read "
         "by the layers' materials (the smaller file); 'topology': the face is left out of "
         "the tile's time-sampled faceVertexCounts and faceVertexIndices, so every client "
         "shows the hole with no material and no transparency depth (Blender's Solid view, "
         "Cycles at default bounces, game engines); 'both': a variant set 'holes' on "
         "/LayeredGround with both forms, 'topology' selected.",
         choices=("opacity", "topology", "both")),
    Spec("outline", "layeredGround:outline", "str", "cells",
         "Where a hole's edge runs. 'cells': along whole faces, as the thesis carves them. "
         "'contour': each vertex on the edge between a face a collider carved and one it did not "
         "reach moves within its layer, at most 0.45 of a cell along each axis, onto the "
         "collider's contour there (its swept outline), so close-ups show the collider's shape, "
         "and rim normals are blended so that none faces an uncarved face away; lower layers then "
         "get time-sampled points where they move. It costs about 1.6-2.3 times the bake time and "
         "up to 1.8 times the bytes (benchmarks/README.md): use it for close-ups. Needs refine 1.",
         choices=("cells", "contour")),
    Spec("uvs", "layeredGround:uvs", "bool", True,
         "Whether every tile and the rest cover carry ground-wide texture coordinates, "
         "primvars:st (0 to 1 across the ground rectangle), so a texture spans the whole "
         "ground. st differs from tile to tile: its bytes follow the tiles the colliders reach "
         "(one float2 per vertex, 8.7 KB a 32-face tile) and the cover's vertices, not the "
         "ground's area. false leaves it out."),
    Spec("rest_surface", "layeredGround:restSurface", "str", "ground",
         "The surface the top layer rests on; layer k lies k spacings below it. 'ground': "
         "the ground mesh (flat if it is flat, else sampled by vertical rays); 'flat': a plane "
         "at the ground's highest point; 'mesh': the mesh layeredGround:restMesh targets, "
         "sampled by vertical rays; 'heightField': the image layeredGround:restHeightField "
         "names, sampled bilinearly over the ground rectangle (docs/maps.md: the registration "
         "usdlayer maps writes).",
         choices=("ground", "flat", "mesh", "heightField")),
    Spec("rest_mesh", "layeredGround:restMesh", "path", "",
         "The static mesh whose surface is the rest surface when restSurface is 'mesh'; "
         "vertices that no ray hits take the height of the nearest one that did."),
    Spec("rest_height_field", "layeredGround:restHeightField", "asset", "",
         "Height field image for restSurface 'heightField' (EXR, TIFF, PNG; 8-, 16-bit or float; "
         "8- and 16-bit read as 0 to 1): the rest height is the ground's own height plus "
         "restHeightOffset plus restHeightScale times the pixel value. Pixel centres are the "
         "grid's vertices at the rectangle's corners and image up is ground +y, unless the "
         "header's usdlayer:registration and usdlayer:rowOrder say otherwise."),
    Spec("rest_height_scale", "layeredGround:restHeightScale", "float", 1.0,
         "Stage units of rest height per unit of the height field's pixel values.",
         range=(-1e9, 1e9)),
    Spec("rest_height_offset", "layeredGround:restHeightOffset", "float", 0.0,
         "Stage units added to every rest height sampled from the height field.",
         range=(-1e9, 1e9)),
    Spec("rest_height_channel", "layeredGround:restHeightChannel", "int", 0,
         "The height field image's channel to read (0: the first).",
         range=(0, 63)),
    Spec("softness_field", "layeredGround:softnessField", "asset", "",
         "Painted softness as an image (EXR, TIFF, PNG; read as restHeightField is): each pixel "
         "0 (rigid: nothing carved, nothing raised) to 1 (as without it); a value between keeps "
         "the layers from ceil(softness x layerCount) down whole. Laid over the ground mesh's "
         "primvars:st where it has one, else over the rectangle as restHeightField is. The "
         "ground mesh's primvar layeredGround:softness paints it instead (one or the other; "
         "docs/parameters.md, Painted softness)."),
    Spec("softness_channel", "layeredGround:softnessChannel", "int", 0,
         "The softness image's channel to read (0: the first).",
         range=(0, 63)),
    Spec("ring_count", "layeredGround:ringCount", "int", 7,
         "Number of rings grown around the contact region of the top layer (thesis IV.5.3).",
         range=(0, 64)),
    Spec("ring_heights", "layeredGround:ringHeights", "floats", (0.1, 0.3, 0.1, 0.0, 0.0, 0.0, 0.0),
         "Translation height of each ring, as a fraction of the collider's penetration "
         "depth below the top surface, before the displacement scale. One value per ring.",
         each=(-10, 10),
         keyable=True),
    Spec("filter_sizes", "layeredGround:filterSizes", "ints", (1, 1, 2, 2, 3, 3, 3),
         "Adaptive filter half-width s of each ring, in faces: a vertex of ring r becomes the "
         "mean of the (2 s + 1)^2 vertices around it (thesis III.2.5). One value per ring.",
         each=(1, 32)),
    Spec("displacement_scale", "layeredGround:displacementScale", "float", 2.0,
         "Multiplier applied to every ring height (no unit).",
         range=(0, 100),
         keyable=True),
    Spec("displacement_max", "layeredGround:displacementMax", "float", 3.0,
         "Highest rise of the top layer above its rest surface, in layer spacings.",
         range=(0, 1000),
         keyable=True),
    Spec("ring_metric", "layeredGround:ringMetric", "str", "grid",
         "How rings are measured: 'grid' grows them one vertex at a time as Maya's grow "
         "selection does (the thesis's rings); 'euclidean' uses the exact distance to the "
         "contact region and interpolates ring heights linearly (the cure for blocky rings "
         "the thesis names).",
         choices=("grid", "euclidean")),
    Spec("blend_fraction", "layeredGround:blendFraction", "float", 0.5,
         "Fraction of the displacement given to vertices toward the sides of a lateral "
         "motion, averaged with the previous frame's height (thesis IV.6.2).",
         range=(0, 1),
         keyable=True),
    Spec("downward_angle", "layeredGround:downwardAngle", "float", 45.0,
         "Motion steeper than this many degrees below the surface plane counts as "
         "downward (thesis IV.6.1: 45 to 90 degrees).",
         range=(0, 90)),
    Spec("compression", "layeredGround:compression", "float", 0.0,
         "Fraction of the carved volume that is compacted and not displaced upward.",
         range=(0, 1),
         keyable=True),
    Spec("conserve", "layeredGround:conserve", "bool", False,
         "When true, each collider's ring heights are rescaled every frame so that the volume "
         "it displaced equals the volume it carved times (1 - compression) (thesis III.2.4); "
         "colliders apart from one another balance apart.",
         keyable=True),
    Spec("refill", "layeredGround:refill", "float", 0.0,
         "Fraction of the volume a collider pushes up next to an old hole that falls back into "
         "it instead, refilling its faces from the bottom of the hole up (a second footprint "
         "beside a first, a wheel across an old rut). 0 keeps every hole as carved.",
         range=(0, 1)),
    Spec("repose_angle", "layeredGround:reposeAngle", "float", 90.0,
         "Angle of repose, degrees: a wall of the carved ground steeper than this slumps, one "
         "face-layer cell at a time, into the hole beside it, and an unsupported tunnel roof "
         "drops (settleRate sets how fast). 90 never slumps.",
         range=(1, 90)),
    Spec("settle_rate", "layeredGround:settleRate", "float", 0.0,
         "Settling steps per second of shot time (the stage's timeCodesPerSecond): at each, every "
         "wall steeper than reposeAngle moves one cell down into the hole and every tunnel roof "
         "drops one layer. Steps fall at fixed times, so the result does not depend on the frame "
         "rate. 0: no settling.",
         range=(0, 1000)),
    Spec("accumulation_rate", "layeredGround:accumulationRate", "float", 0.0,
         "Fresh matter, in layer spacings per second of shot time (the stage's timeCodesPerSecond), "
         "that falls over the shot (snow, drifting sand): carved faces refill from the bottom of each "
         "hole up, one whole face-layer cell per column each time the amount passes a whole spacing, "
         "and the top layer's raised rims and lowered vertices return toward rest by the same height. "
         "Keyed, its keys are integrated over shot time. It acts at fixed times, so the result does not "
         "depend on the frame rate. 0: none.",
         range=(0, 1000),
         keyable=True),
    Spec("refine", "layeredGround:refine", "int", 1,
         "Refinement of the stretched top layer: a top-layer tile whose faces stretch past "
         "refineStretch is written from then on with this many times finer faces along each "
         "side, the displacement rules evaluated at the new vertices; its border keeps the "
         "carving grid's vertices, so seams stay whole. The lower layers keep the carving grid. "
         "1: off. Needs holes 'opacity', outline 'cells', and no conserve mode, refill, settling or "
         "accumulationRate.",
         values=(1, 2, 4)),
    Spec("refine_stretch", "layeredGround:refineStretch", "float", 1.5,
         "When a top-layer tile refines (refine > 1): at the first frame one of its face edges is "
         "longer than this many times its length at rest (1.5 on a flat ground: a slope of 48 "
         "degrees).",
         range=(1, 100)),
    Spec("max_substeps", "layeredGround:maxSubsteps", "int", 256,
         "Upper bound on the sub-frame samples taken for a collider that moves more than "
         "half a cell between frames.",
         range=(1, 100000)),
    Spec("save_every", "layeredGround:saveEvery", "int", 500,
         "Most frames between two saves of the partial file, each a point --resume can "
         "continue from.",
         range=(1, 100000)),
    Spec("save_mib", "layeredGround:saveMiB", "int", 96,
         "Samples, in MiB, authored since the last save that trigger the next one sooner: "
         "a .usdc save appends, so this bounds the bake's memory whatever the frame count.",
         range=(1, 65536)),
)

#: LayeredGroundColliderAPI: per-collider properties the bake honours.
COLLIDER_SPECS: tuple[Spec, ...] = (
    Spec("enabled", "layeredGround:enabled", "bool", True,
         "Whether this gprim collides with the layered ground. When true it collides even if "
         "auto-detection would miss it (it neither moves nor reaches into the layers); when "
         "false it is left out. Keyed, it switches the collider on and off over the shot (held "
         "between keys). Colliders named with --collider are used as named.",
         keyable=True),
) + tuple(
    # A collider's own rule parameters (docs/parameters.md, A collider's own rule parameters):
    # six of the ground's keyable rules, with the same names, types, ranges and fallbacks.
    dataclasses.replace(
        s, text=f"This collider's own {s.usd.split(':', 1)[1]}, for the matter it moves: authored, it "
                f"overrides the ground's (only an authored value counts, never this fallback). {s.text}")
    for s in SPECS if s.name in ("ring_heights", "displacement_scale", "displacement_max",
                                 "blend_fraction", "compression", "conserve"))

#: The names of the rule parameters a collider may set for itself (COLLIDER_SPECS but ``enabled``).
COLLIDER_RULES: tuple[str, ...] = tuple(s.name for s in COLLIDER_SPECS[1:])

SPEC_BY_NAME = {s.name: s for s in SPECS}
SPEC_BY_USD = {s.usd: s for s in SPECS}

#: Deprecated spellings, old -> new: the short names flags, keywords and TOML keys had before
#: each followed its attribute's name in snake_case (``layers`` for ``layer_count``, from
#: ``layeredGround:layerCount``). Still accepted, with a warning naming the new one
#: (:func:`.sources.renamed`); docs/names.md lists them.
RENAMED = {"cell": "cell_size", "layers": "layer_count", "spacing": "layer_spacing",
           "tile": "tile_size", "rings": "ring_count", "blend": "blend_fraction"}

#: A source of parameter values: (origin, values), origin as it appears in errors
#: ("flag --layer-count", "parameter file @p.toml@", "attribute </World/Ground>.layeredGround:layerCount").
Source = tuple[str, dict[str, Any]]


@dataclass
class Params:
    """Merged, validated parameters. Lengths may still be text until resolved.

    ``cell_size``, ``layer_spacing`` and ``rectangle`` are None for auto. An old
    name of :data:`RENAMED` reads its value, with a warning.
    """

    preset: str = "mud"
    rectangle: tuple[float, float, float, float] | None = None
    cell_size: float | str | None = None
    resolution: int = DEFAULT_RESOLUTION
    layer_count: int = 16
    layer_spacing: float | str | None = None
    tile_size: int = 32
    holes: str = "opacity"
    outline: str = "cells"
    uvs: bool = True
    rest_surface: str = "ground"
    rest_mesh: str = ""
    rest_height_field: str = ""
    rest_height_scale: float = 1.0
    rest_height_offset: float = 0.0
    rest_height_channel: int = 0
    softness_field: str = ""
    softness_channel: int = 0
    ring_count: int = 7
    ring_heights: tuple[float, ...] = (0.1, 0.3, 0.1, 0.0, 0.0, 0.0, 0.0)
    filter_sizes: tuple[int, ...] = (1, 1, 2, 2, 3, 3, 3)
    displacement_scale: float = 2.0
    displacement_max: float = 3.0
    ring_metric: str = "grid"
    blend_fraction: float = 0.5
    downward_angle: float = 45.0
    compression: float = 0.0
    conserve: bool = False
    refill: float = 0.0
    repose_angle: float = 90.0
    settle_rate: float = 0.0
    accumulation_rate: float = 0.0
    refine: int = 1
    refine_stretch: float = 1.5
    max_substeps: int = 256
    save_every: int = 500
    save_mib: int = 96
    #: where each value came from, for error messages ("flag --layer-count", "preset mud")
    origin: dict[str, str] = field(default_factory=dict, repr=False, compare=False)

    def values(self) -> dict[str, Any]:
        return {s.name: getattr(self, s.name) for s in SPECS}

    def __getattr__(self, name: str) -> Any:  # only for names that are no field
        new = RENAMED.get(name)
        if new is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        from ..errors import RenamedWarning

        warnings.warn(f"Params.{name} is renamed {new}", RenamedWarning, stacklevel=2)
        return getattr(self, new)
