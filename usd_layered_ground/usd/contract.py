"""The USD output contract: the one place that knows how a bake is laid out.

What a bake writes (docs/output.md, the output contract), by name::

    /LayeredGround                      GROUND_PATH: Xform, LayeredGroundAPI, customData
        Looks/Layer_NNN                 material_path(k): layer k's material
        Rest                            REST_PATH: class, every tile at rest (v2 on)
            Tile_RRR_CCC                rest_tile_path(r, c); v4: in its own frame, TILE_TRANSLATE;
                                        v7: only the tiles some collider reaches
            Cover_BBB_BBB               cover_path(br, bc), v7: the untouched tiles of a block
        Layer_NNN                       layer_path(k): inherits Rest, layer_offset(k) down
            Tile_RRR_CCC                tile_path(k, r, c): an over once the tile changes
    /LayeredGround{holes=FORM}Layer_NNN/Tile_RRR_CCC   holes "both" (v3): a form's hole
                                        attributes, variant_tile_path(form, k, r, c)
    /LayeredGroundResume                RESUME_PATH: a partial file's resume record only

Names are formatted and parsed here and nowhere else. The ground prim's
``customData`` holds, under ``layeredGround``, the keys ``METADATA_KEYS``
(:func:`metadata_key`: the ``layeredGround:key`` form ``SetCustomDataByKey`` takes).

Versions. :data:`CONTRACT_VERSION` is what a bake writes today; every change
to what a bake writes bumps it and is described in docs/output.md
in the same change. :data:`READ_VERSIONS` are those :func:`open_bake` reads;
v6 adds refined top-layer tiles (:mod:`..output.refined`), v7 the sparse layout
(:mod:`..core.cover`): rest tiles only where a collider reaches, the rest cover
over the others, whose tiles :class:`Bake` reads as at rest from the cover; v8
marks an art-directed bake (:data:`ART_VERSION`), whose cover is there or not
(:func:`needs_cover`); v9 a bake whose hole edges follow the colliders' contours
(:data:`OUTLINE_VERSION`), whose lower layers' tiles may hold points samples.

Reading. :func:`open_bake` opens a bake's root layer alone with Sdf (the input
it sublayers is not composed) and returns a :class:`Bake`, which resolves values
at a time as ``Usd`` resolves one layer; a tile with no spec of its own in its
layer reads the rest class.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

import numpy as np
from pxr import Sdf

from ..core.grid import Grid, faces_present
from ..core.refined_mesh import coarse_of
from ..core.rule_params import max_height
from ..errors import InputError
from . import tokens
from .interpolate import usd_lerp
from .stage_files import open_layer

#: Version of the output contract a bake writes (customData layeredGround:contractVersion).
CONTRACT_VERSION = 9
#: Contract versions :func:`open_bake` reads.
READ_VERSIONS = (1, 2, 3, 4, 5, 6, 7, 8, 9)
#: a bake with ``outline`` 'contour' (docs/output.md): hole edges on the colliders' contours, so a
#: lower layer's tile may hold time-sampled points; art-directed or not, with a cover or not
OUTLINE_VERSION = 9
#: a bake that uses art direction: painted softness, a collider's rule override or
#: accumulationRate (docs/output.md); laid out as v5, v6 or v7 otherwise, with or without a cover
ART_VERSION = 8
SPARSE_VERSION = 7  #: a bake with a rest cover: some tile no collider reaches (:mod:`..output.cover`)
REFINED_VERSION = 6  #: a bake with refine > 1 and no rest cover (:mod:`..output.refined`)
UNREFINED_VERSION = 5  #: a bake with refine 1 and no rest cover


def needs_cover(version: int | None) -> bool:
    """Whether a bake stamped ``version`` must hold a rest cover: v7 always does; a v8 bake
    (art-directed) or a v9 one (outlined) holds one when some tile is out of every collider's
    reach, as a v7 one."""
    return version == SPARSE_VERSION


def may_cover(version: int | None) -> bool:
    """Whether a bake stamped ``version`` may hold a rest cover (v7 on)."""
    return version is None or version >= SPARSE_VERSION


#: A v4 tile's frame: the translate of its rest tile, stage axes, the tile's corner at height 0.
TILE_TRANSLATE = "xformOp:translate"

#: The ``layeredGround:holes`` forms (v3), and the variant set of form "both"
#: (whose layers specialize Rest: an inherited class beats a variant's opinion).
HOLE_FORMS = ("opacity", "topology", "both")
HOLES_VARIANT_SET = "holes"
#: The variants of HOLES_VARIANT_SET; the first is selected.
HOLES_VARIANTS = ("topology", "opacity")
#: The time-sampled tile attributes of each form: what a carved face changes (a tile of
#: the topology form also holds a constant displayOpacity of 1: every face kept is opaque).
FORM_ATTRS = {"opacity": (tokens.OPACITY, tokens.HOLES),
              "topology": (tokens.COUNTS, tokens.INDICES)}

# --- names and paths -------------------------------------------------------------------
GROUND_PATH = "/LayeredGround"
#: The class prim every layer inherits: the rest state of every tile (v2 on).
REST_NAME = "Rest"
REST_PATH = f"{GROUND_PATH}/{REST_NAME}"
#: The scope of the per-layer materials.
LOOKS_NAME = "Looks"
LOOKS_PATH = f"{GROUND_PATH}/{LOOKS_NAME}"
#: The over prim of a partial file that holds its resume record; never part of a finished bake.
RESUME_NAME = "LayeredGroundResume"
RESUME_PATH = "/" + RESUME_NAME
#: The key, in that prim's ``layeredGround`` customData, of the resume record (JSON text).
RESUME_RECORD = "resume"

_LAYER = "Layer_{:03d}"
_TILE = "Tile_{:03d}_{:03d}"
_LAYER_RE = re.compile(r"^Layer_(\d{3,})$")
_TILE_RE = re.compile(r"^Tile_(\d{3,})_(\d{3,})$")
_COVER = "Cover_{:03d}_{:03d}"
_COVER_RE = re.compile(r"^Cover_(\d{3,})_(\d{3,})$")
_RESUME_ATTR = "{}_{:03d}_{:03d}"
_RESUME_ATTR_RE = re.compile(r"^([A-Za-z]+)_(\d{3,})_(\d{3,})$")


def layer_name(k: int) -> str:
    """``Layer_NNN``: layer k, 0 the top."""
    return _LAYER.format(k)


def parse_layer_name(name: str) -> int | None:
    """k of ``Layer_NNN``; None for any other name."""
    m = _LAYER_RE.match(name)
    return int(m.group(1)) if m else None


def tile_name(r: int, c: int) -> str:
    """``Tile_RRR_CCC``: tile row r, column c."""
    return _TILE.format(r, c)


def parse_tile_name(name: str) -> tuple[int, int] | None:
    """(r, c) of ``Tile_RRR_CCC``; None for any other name."""
    m = _TILE_RE.match(name)
    return (int(m.group(1)), int(m.group(2))) if m else None


def cover_name(br: int, bc: int) -> str:
    """``Cover_BBB_BBB``: the rest cover's block row br, column bc (v7)."""
    return _COVER.format(br, bc)


def parse_cover_name(name: str) -> tuple[int, int] | None:
    """(br, bc) of ``Cover_BBB_BBB``; None for any other name."""
    m = _COVER_RE.match(name)
    return (int(m.group(1)), int(m.group(2))) if m else None


def cover_path(br: int, bc: int) -> str:
    return f"{REST_PATH}/{cover_name(br, bc)}"


def layer_path(k: int) -> str:
    return f"{GROUND_PATH}/{layer_name(k)}"


def tile_path(k: int, r: int, c: int) -> str:
    return f"{GROUND_PATH}/{layer_name(k)}/{tile_name(r, c)}"


def rest_tile_path(r: int, c: int) -> str:
    return f"{REST_PATH}/{tile_name(r, c)}"


def variant_tile_path(form: str, k: int, r: int, c: int) -> str:
    """Tile (r, c) of layer k inside the ``holes`` variant ``form`` (holes "both")."""
    return f"{GROUND_PATH}{{{HOLES_VARIANT_SET}={form}}}{_LAYER.format(k)}/{_TILE.format(r, c)}"


def form_tile_path(holes: str, k: int, r: int, c: int, name: str) -> str:
    """Where a bake of hole form ``holes`` authors attribute ``name`` of tile (r, c) of
    layer k: in a variant for the hole attributes of form "both", else in the layer."""
    if holes == "both":
        for form in HOLES_VARIANTS:
            if name in FORM_ATTRS[form]:
                return variant_tile_path(form, k, r, c)
    return tile_path(k, r, c)


def material_path(k: int) -> str:
    return f"{LOOKS_PATH}/{layer_name(k)}"


def resume_attr_name(kind: str, r: int, c: int) -> str:
    """``displacement_RRR_CCC``: a resume-record attribute of kind ``kind`` for tile (r, c)."""
    return _RESUME_ATTR.format(kind, r, c)


def parse_resume_attr_name(name: str) -> tuple[str, int, int] | None:
    """(kind, r, c) of a :func:`resume_attr_name`; None for any other name."""
    m = _RESUME_ATTR_RE.match(name)
    return (m.group(1), int(m.group(2)), int(m.group(3))) if m else None


def layer_offset(k: int, spacing: float) -> float:
    """Height of layer k's frame above the ground frame: k spacings down."""
    return -k * spacing


# --- metadata ----------------------------------------------------------------------------
#: The ground prim's customData dictionary that holds the keys below.
CUSTOM_DATA_KEY = tokens.NAMESPACE
TOOL_VERSION = "toolVersion"
CONTRACT_VERSION_KEY = "contractVersion"
FRAME_RANGE = "frameRange"  #: (first, last) baked timecodes, a double2
GRID = "grid"  #: a dictionary of GRID_FIELDS
GROUND_PRIM = "groundPrim"  #: the input's ground prim, a path string
#: v7: the rest cover, a dictionary of COVER_FIELDS (form "coarse" or "full", block in tiles)
COVER = "cover"
COVER_FIELDS = ("form", "block")
#: v8: the colliders' own rule parameters, JSON text {collider path: {attribute name (displacementScale):
#: value, or {"keyed": [[time, value], ...]}}}; only on a bake where some collider has any
COLLIDER_RULES = "colliderRules"
#: a painted bake's softness digest (v8: :attr:`..shot.softness.Softness.digest`)
SOFTNESS = "softness"
METADATA_KEYS = (TOOL_VERSION, CONTRACT_VERSION_KEY, FRAME_RANGE, GRID, GROUND_PRIM, COVER, COLLIDER_RULES,
                 SOFTNESS)
#: Fields of the grid dictionary (core.grid.Grid's, but layers and spacing).
GRID_FIELDS = ("nu", "nv", "du", "dv", "x0", "y0", "tile")


def metadata_key(key: str) -> str:
    """``layeredGround:key``, the key path ``SetCustomDataByKey`` and ``GetCustomDataByKey`` take."""
    return f"{CUSTOM_DATA_KEY}:{key}"


def grid_metadata(grid: Grid) -> dict:
    """The grid dictionary a bake records."""
    return {name: getattr(grid, name) for name in GRID_FIELDS}


def param_attr(name: str) -> str:
    """``layeredGround:name``, the ground prim's attribute of a parameter (USD name)."""
    return f"{tokens.NAMESPACE}:{name}"


# --- reading -----------------------------------------------------------------------------
def not_a_bake(path: str, why: str) -> InputError:
    """The one error every reader raises for a file that is no bake: it names the file and why."""
    return InputError(f"@{path}@ is not a usdlayer bake: {why}")


@dataclass
class Bake:
    """A bake's root layer (``layer``, opened anonymously, never cached), read through the
    contract: its ``grid`` in the ground frame with the layer count and spacing, ``up``
    "Y" or "Z", the (first, last) baked timecodes, the customData contract ``version``
    (None when it records none), ``has_rest``: tiles at rest in the rest class (v2 on)."""

    path: str
    layer: Sdf.Layer
    grid: Grid
    up: str
    frame_range: tuple[float, float]
    version: int | None
    has_rest: bool
    meters_per_unit: float | None
    tool_version: str | None
    ground_prim: str | None
    #: the hole form (HOLE_FORMS): "opacity" for v1 and v2
    holes: str = "opacity"
    #: v7: the rest cover (a :class:`.cover_reader.CoverReader`); None when every tile has a rest tile
    cover: object = None

    @property
    def layers(self) -> int:
        return self.grid.layers

    @property
    def displacement_max_height(self) -> float:
        """Highest rise of the top layer the bake allows, stage units: its
        ``displacement_max`` parameter (in layer spacings) times the spacing."""
        value = self.param("displacementMax")
        return 0.0 if value is None else max_height(float(value), self.grid.spacing)

    def tiles(self) -> list[tuple[int, int]]:
        """Every (row, col) of the grid's tiles, row by row (those under the cover of a v7
        bake too: every ``tile_*`` method reads them as at rest)."""
        return [(r, c) for r in range(self.grid.tiles_v) for c in range(self.grid.tiles_u)]

    def covered(self, r: int, c: int) -> bool:
        """Whether tile (r, c) lies under the rest cover (v7): no collider reaches it."""
        return self.cover is not None and self.cover.covers(r, c)

    def reached_tiles(self) -> list[tuple[int, int]]:
        """The (row, col) of every tile with a rest tile of its own (all but v7's covered ones)."""
        return [rc for rc in self.tiles() if not self.covered(*rc)]

    def param(self, name: str):
        """The authored value of parameter attribute ``layeredGround:name``, or None."""
        return _authored(self.layer, param_attr(name))

    def tile_attr(self, k: int, r: int, c: int, name: str) -> Sdf.Path:
        """The attribute of tile (r, c) of layer k that holds its value: the layer's
        own when it was ever authored there, else the rest class's."""
        own = Sdf.Path(form_tile_path(self.holes, k, r, c, name)).AppendProperty(name)
        if not self.has_rest or self.layer.GetAttributeAtPath(own) is not None:
            return own
        return Sdf.Path(rest_tile_path(r, c)).AppendProperty(name)

    def value_at(self, path: Sdf.Path | str, t: float):
        """The value of attribute ``path`` at time t, resolved as Usd resolves one layer:
        a Vt value (held samples, defaults), a numpy array (interpolated), or None."""
        layer = self.layer
        path = Sdf.Path(path)
        if layer.GetNumTimeSamplesForPath(path) == 0:
            spec = layer.GetAttributeAtPath(path)
            return None if spec is None else spec.default
        _, lo, hi = layer.GetBracketingTimeSamplesForPath(path, t)
        a = layer.QueryTimeSample(path, lo)
        if lo == hi:
            return a
        b = layer.QueryTimeSample(path, hi)
        if isinstance(a, Sdf.ValueBlock) or isinstance(b, Sdf.ValueBlock):
            return a
        na, nb = np.asarray(a), np.asarray(b)
        if na.shape != nb.shape or not np.issubdtype(na.dtype, np.floating):
            return a  # Usd holds int arrays and arrays whose length changes
        return usd_lerp(na, nb, (t - lo) / (hi - lo))

    def tile_value(self, k: int, r: int, c: int, name: str, t: float):
        """Tile (r, c) of layer k's attribute ``name`` at t (see :meth:`value_at`); a tile
        under the rest cover (v7) reads its rest value from the cover, in the cover's frame."""
        if self.covered(r, c):
            return self.cover.value(r, c, name)
        return self.value_at(self.tile_attr(k, r, c, name), t)

    def tile_array(self, k: int, r: int, c: int, name: str, t: float, shape: tuple[int, ...],
                   fill: float | None) -> np.ndarray:
        """float64 array of ``shape`` — one tile attribute at t. Where the attribute has
        no value: ``fill`` everywhere, or InputError when fill is None."""
        path = self.tile_attr(k, r, c, name)
        v = self.tile_value(k, r, c, name, t)
        if v is None:
            if fill is None:
                raise InputError(f"<{path}> in @{self.path}@ has no value at frame {t:g}")
            return np.full(shape, fill, dtype=np.float64)
        arr = np.asarray(v, dtype=np.float64)
        if arr.size != math.prod(shape) and len(arr) and self.holes == "opacity":  # v6: a refined tile
            j0, j1, i0, i1 = self.grid.tile_faces(r, c)
            arr = coarse_of(arr, j1 - j0, i1 - i0, faces=name == tokens.OPACITY,
                            indices=self.value_at(self.tile_attr(k, r, c, tokens.INDICES), t))
        if arr.size != math.prod(shape):
            got = arr.shape[0] if arr.ndim else 0
            raise InputError(f"<{path}> in @{self.path}@ has {got} values at frame {t:g}, "
                             f"expected {shape[0] * shape[1]}")
        return arr.reshape(shape)

    def tile_offset(self, r: int, c: int) -> np.ndarray:
        """(3,) float64 — the translate of tile (r, c) in its layer's frame, stage axes:
        zero before v4, whose tile points are in the tile's own frame; a covered tile's
        (v7), its cover block's translate."""
        if self.covered(r, c):
            return self.cover.offset(r, c)
        path = f"{rest_tile_path(r, c) if self.has_rest else tile_path(0, r, c)}.{TILE_TRANSLATE}"
        v = self.value_at(path, self.frame_range[0])
        return np.zeros(3) if v is None else np.asarray(v, dtype=np.float64)

    def tile_points(self, k: int, r: int, c: int, t: float) -> np.ndarray:
        """(fh + 1, fw + 1, 3) float64 — tile (r, c)'s points in layer k at t, in its
        layer's frame (stage axes): the tile's translate applied, in every version."""
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        pts = self.tile_array(k, r, c, tokens.POINTS, t, (j1 - j0 + 1, i1 - i0 + 1, 3), None)
        return pts + self.tile_offset(r, c)

    def tile_opacity(self, k: int, r: int, c: int, t: float) -> np.ndarray:
        """(fh, fw) float64 — tile (r, c)'s face opacity in layer k at t, in every hole form:
        displayOpacity (1 where unauthored), or 1 where its topology holds the face, else 0."""
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        if self.holes == "topology":
            idx = self.tile_value(k, r, c, tokens.INDICES, t)
            return faces_present(idx, j1 - j0, i1 - i0).astype(np.float64)
        return self.tile_array(k, r, c, tokens.OPACITY, t, (j1 - j0, i1 - i0), 1.0)

    def layer_offset(self, k: int) -> float:
        """Height of layer k's frame above the ground's, as authored: its translate
        along the up axis."""
        a = self.layer.GetAttributeAtPath(f"{layer_path(k)}.xformOp:translate")
        return 0.0 if a is None or a.default is None else float(a.default[2 if self.up == "Z" else 1])

    def layer_color(self, k: int) -> np.ndarray:
        """(3,) float64 — linear displayColor of layer k (authored on the layer, constant);
        mid-grey where there is none."""
        v = self.value_at(f"{layer_path(k)}.{tokens.COLOR}", self.frame_range[0])
        if v is None or len(v) == 0:
            return np.array([0.5, 0.5, 0.5])
        return np.asarray(v, dtype=np.float64).reshape(-1, 3)[0]

    def tile_specs(self, k: int) -> list[tuple[int, int, Sdf.PrimSpec]]:
        """(r, c, spec) of every tile layer k holds a spec of (v1: all; v2: those that changed)."""
        return self._tiles_under(layer_path(k))

    def hole_specs(self, k: int) -> list[tuple[int, int, Sdf.PrimSpec]]:
        """(r, c, spec) of every tile spec of layer k that holds hole attributes:
        the layer's own, or the opacity variant's (holes "both")."""
        if self.holes != "both":
            return self.tile_specs(k)
        return self._tiles_under(variant_tile_path("opacity", k, 0, 0).rsplit("/", 1)[0])

    def rest_specs(self) -> list[tuple[int, int, Sdf.PrimSpec]]:
        """(r, c, spec) of every tile of the rest class (empty for v1)."""
        return self._tiles_under(REST_PATH)

    def _tiles_under(self, path: str) -> list[tuple[int, int, Sdf.PrimSpec]]:
        spec = self.layer.GetPrimAtPath(path)
        kids = spec.nameChildren if spec is not None else []
        return [(*rc, child) for child in kids if (rc := parse_tile_name(child.name))]


def open_bake(path: str | os.PathLike) -> Bake:
    """Open the root layer of a bake and read its grid, layers and frame range.

    Raises InputError: the file's own when it cannot be read, :func:`not_a_bake`'s when it is
    no bake of a contract version in READ_VERSIONS.
    """
    path = os.fspath(path)
    return read_bake(open_layer(path), path)


def read_bake(layer: Sdf.Layer, path: str) -> Bake:
    """A :class:`Bake` of an open root layer (see :func:`open_bake`)."""
    prim = layer.GetPrimAtPath(GROUND_PATH)
    if prim is None:
        raise not_a_bake(path, f"its root layer has no <{GROUND_PATH}> prim")
    data = dict(prim.customData).get(CUSTOM_DATA_KEY, {})
    version = data.get(CONTRACT_VERSION_KEY)
    if version is not None and version not in READ_VERSIONS:
        raise InputError(f"@{path}@ is a bake of contract v{version}; this usdlayer reads "
                         f"v{READ_VERSIONS[0]} to v{READ_VERSIONS[-1]}")
    g, rng = data.get(GRID), data.get(FRAME_RANGE)
    if not g or rng is None:
        raise not_a_bake(path, f"<{GROUND_PATH}> lacks the {metadata_key(GRID)} and "
                               f"{metadata_key(FRAME_RANGE)} customData")
    names = set(prim.nameChildren.keys())
    layers = 0
    while layer_name(layers) in names:
        layers += 1
    if layers == 0:
        raise not_a_bake(path, f"<{GROUND_PATH}> has no <{layer_path(0)}>")
    spacing = _authored(layer, param_attr("layerSpacing"))
    try:
        du, dv = float(g["du"]), float(g["dv"])
        grid = Grid(x0=float(g["x0"]), y0=float(g["y0"]), du=du, dv=dv, nu=int(g["nu"]), nv=int(g["nv"]),
                    layers=layers, spacing=min(du, dv) if spacing is None else float(spacing),
                    tile=int(g["tile"]))
    except (KeyError, TypeError, ValueError):
        raise not_a_bake(path, f"its {metadata_key(GRID)} customData is incomplete "
                               f"(needs {', '.join(GRID_FIELDS)})") from None
    root = layer.pseudoRoot
    bake = Bake(path=path, layer=layer, grid=grid,
                up="Z" if root.GetInfo("upAxis") == "Z" else "Y",  # USD's fallback is Y
                frame_range=(float(rng[0]), float(rng[1])), version=version,
                has_rest=REST_NAME in names,
                meters_per_unit=float(root.GetInfo("metersPerUnit")) if root.HasInfo("metersPerUnit") else None,
                tool_version=data.get(TOOL_VERSION), ground_prim=data.get(GROUND_PRIM))
    bake.holes = str(_authored(layer, param_attr("holes")) or "opacity")
    if bake.holes not in HOLE_FORMS:
        raise not_a_bake(path, f"its {param_attr('holes')} is {bake.holes!r}, not one of {', '.join(HOLE_FORMS)}")
    cover = data.get(COVER)
    if cover is not None:
        bake.cover = _cover_reader(bake, cover, path)
        return bake
    first = rest_tile_path(0, 0) if bake.has_rest else tile_path(0, 0, 0)
    if layer.GetPrimAtPath(first) is None:
        raise not_a_bake(path, f"it has no tile meshes (no <{first}>)")
    return bake


def _cover_reader(bake: Bake, data, path: str):
    """The reader of a v7 bake's rest cover, its reached tiles those of the rest class."""
    from .cover_reader import CoverReader

    g = bake.grid
    reached = np.zeros((g.tiles_v, g.tiles_u), dtype=bool)
    for r, c, _ in bake.rest_specs():
        if 0 <= r < g.tiles_v and 0 <= c < g.tiles_u:
            reached[r, c] = True
    try:
        return CoverReader(bake.layer, g, reached, str(data["form"]), int(data["block"]), REST_PATH,
                           cover_name, path)
    except (KeyError, TypeError, ValueError) as exc:
        raise not_a_bake(path, f"its {metadata_key(COVER)} customData does not describe a rest cover "
                               f"this usdlayer reads ({exc})") from None


def _authored(layer: Sdf.Layer, name: str):
    """The default value of the ground prim's attribute ``name``, or None."""
    a = layer.GetAttributeAtPath(Sdf.Path(f"{GROUND_PATH}.{name}"))
    return a.default if a is not None and a.HasInfo("default") else None
