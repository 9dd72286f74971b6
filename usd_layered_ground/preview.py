"""Preview images of a bake: a slice through every layer, or a top view.

``usdlayer preview BAKED --frame F --slice x=0.1 -o slice.png`` draws a
vertical cross-section through the layer stack in the style of the thesis's
slice figures (Figs. 38, 41, 44, 47, 49): each layer is a thick horizontal
line, one segment per face; carved faces (``displayOpacity`` 0) are left
empty, so holes, rims and tunnels read as gaps in the stack. The top layer is
drawn along its displaced profile, from its time-sampled ``points``.

``--top`` draws the top layer from above: grey by height, carved faces of the
top layer in red, and faces carved only in lower layers (a tunnel under an
intact surface) tinted blue, the more the deeper the tunnel reaches.

Reading. Only the bake's root layer is read, with Sdf, without composing the
input it sublayers: no warnings when the input has moved away, and nothing of
a large shot is loaded. Values at the frame are resolved as ``Usd`` does for
one layer: a sample at the frame if there is one, held before the first and
after the last sample, linear between the two bracketing samples for float
arrays of equal length, held for int arrays (``holeIndices``). Our writer
writes held keys, so integer frames are exact.

Colour. ``primvars:displayColor`` is linear, as in any USD viewer. Display
formats (.png, .jpg, .tif, ...) are written sRGB-encoded in 8 bits, so they
look like the colours usdview shows; float formats (.exr, .hdr) stay linear.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
from pxr import Sdf, Tf

from . import __version__
from .core.grid import Grid
from .errors import InputError, UsageError, tf_reason
from .usdio import tokens

# --- look ----------------------------------------------------------------------------
#: Linear RGB behind the layers and in the holes: a pale blue-grey, far from any mud colour.
BACKGROUND = (0.78, 0.83, 0.88)
#: Linear RGB of a carved top-layer face in the top view: unmistakable against grey.
HOLE_COLOR = (0.80, 0.03, 0.02)
#: Linear RGB toward which faces carved only in lower layers are tinted in the top view.
TUNNEL_COLOR = (0.05, 0.22, 0.90)
#: Tint strength of a face carved in one lower layer, and the extra reached when every
#: lower layer under it is carved: a shallow dent and a deep tunnel look different.
TUNNEL_TINT_MIN, TUNNEL_TINT_RANGE = 0.35, 0.45
#: Display grey of the lowest and highest point of the top layer in the top view; a flat
#: top layer is mid-grey. Not 0 and 1, so red and blue still stand out at both ends.
GREY_LOW, GREY_HIGH, GREY_FLAT = 0.10, 0.95, 0.5
#: Linear RGB of the caption under a slice.
CAPTION_COLOR = (0.03, 0.03, 0.035)

# --- slice geometry --------------------------------------------------------------------
#: A layer's line is this fraction of the layer pitch thick; the rest is the gap that
#: tells one layer from the next, as in the thesis's slice figures.
LINE_FRACTION = 0.6
#: Below this many pixels between layers they blur into one block; the slice is then
#: stretched vertically (and the caption says by how much).
MIN_LAYER_PITCH_PX = 4.0
#: A slice is never taller than this many times its width; a very deep stack is
#: squashed vertically to fit (the caption says so).
MAX_HEIGHT_RATIO = 1.0
#: Horizontal margin each side, as a fraction of the width (at least MIN_MARGIN_PX).
MARGIN_FRACTION = 0.02
MIN_MARGIN_PX = 4
#: Space above the highest possible top-layer point, pixels.
TOP_MARGIN_PX = 8
#: Band under the stack that holds the caption, pixels (none below CAPTION_MIN_WIDTH).
CAPTION_PX, CAPTION_FONT_PX, CAPTION_MIN_WIDTH = 22, 13, 240

#: Accepted image widths, pixels.
MIN_WIDTH, MAX_WIDTH = 16, 16384
#: Extensions written as linear float (everything else: sRGB, 8 bits per channel).
FLOAT_FORMATS = (".exr", ".hdr", ".pfm")

_SLICE_RE = re.compile(r"^\s*([A-Za-z])\s*=\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*$")


@dataclass
class Bake:
    """What a preview needs of a baked layer.

    layer : the bake's root Sdf.Layer, opened anonymously (read from disk, never cached)
    grid : the shared grid of faces, in the ground frame
    up : "Y" or "Z", the stage's up axis
    frame_range : (first, last) baked timecodes
    colors : (layers, 3) float64 — linear displayColor of each layer
    displacement_max : float — highest rise of the top layer allowed by the bake, stage units
    """

    path: str
    layer: Sdf.Layer
    grid: Grid
    up: str
    frame_range: tuple[float, float]
    colors: np.ndarray
    displacement_max: float

    def tile_attr(self, k: int, r: int, c: int, name: str) -> Sdf.Path:
        """The attribute of tile (r, c) of layer k that holds its value: the layer's
        own when it was ever sampled there, else the rest class's."""
        own = Sdf.Path(f"{tokens.GROUND_PATH}/{tokens.LAYER_NAME.format(k)}/"
                       f"{tokens.TILE_NAME.format(r, c)}.{name}")
        if self.layer.GetAttributeAtPath(own) is not None:
            return own
        return Sdf.Path(f"{tokens.REST_PATH}/{tokens.TILE_NAME.format(r, c)}.{name}")

    def layer_offset(self, k: int) -> float:
        """Height of layer k's frame above the ground's: its translate along the up axis."""
        a = self.layer.GetAttributeAtPath(f"{tokens.GROUND_PATH}/{tokens.LAYER_NAME.format(k)}.xformOp:translate")
        if a is None or a.default is None:
            return 0.0
        return float(a.default[2] if self.up == "Z" else a.default[1])


# --- entry point -------------------------------------------------------------------------
def preview(baked: str, *, frame: float, slice_spec: str | None, top: bool, output: str,
            width: int) -> None:
    """Write an image of ``baked`` at ``frame``: a slice (``slice_spec``) or a top view.

    slice_spec : "AXIS=VALUE" with AXIS a horizontal stage axis (x or y for a Z-up stage,
        x or z for Y-up) and VALUE a stage coordinate on the ground; or None with top=True
    output : image path; its extension picks the format (.png, .exr, .jpg, .tif, ...)
    width : image width, pixels

    Raises UsageError for bad flags (nothing is written) and InputError when ``baked``
    is not a readable bake. The image is written beside ``output`` under a temporary
    name and moved into place, so a failure never leaves a half-written image.
    """
    if (slice_spec is None) == (not top):
        raise UsageError("preview: give exactly one of --slice AXIS=VALUE and --top")
    if not MIN_WIDTH <= width <= MAX_WIDTH:
        raise UsageError(f"--width {width}: expected {MIN_WIDTH} to {MAX_WIDTH} pixels")
    if slice_spec is not None:
        parse_slice(slice_spec)  # syntax first: it needs no file
    _check_output(output, baked)
    bake = open_bake(baked)
    lo, hi = bake.frame_range
    if not (math.isfinite(frame) and lo <= frame <= hi):
        raise UsageError(f"--frame {frame:g} is outside the baked range {lo:g}:{hi:g} of @{baked}@")
    if top:
        rgb = render_top(bake, frame, width=width)
        caption = None
        desc = f"top view of @{Path(baked).name}@ at frame {frame:g}"  # the name: reruns stay identical
    else:
        axis, value = parse_slice(slice_spec, bake.up)
        rgb, caption = render_slice(bake, frame, axis, value, width=width)
        desc = f"slice {axis} = {value:g} of @{Path(baked).name}@ at frame {frame:g}: {caption}"
    write_image(rgb, output, caption=caption, description=desc)


def _check_output(output: str, baked: str) -> None:
    out = Path(output)
    if out.suffix == "":
        raise UsageError(f"-o {output}: give the image an extension (.png, .exr, .jpg, .tif)")
    if not out.parent.resolve().is_dir():
        raise UsageError(f"-o {output}: folder @{out.parent}@ does not exist")
    if out.exists() and Path(baked).exists() and out.resolve() == Path(baked).resolve():
        raise UsageError(f"-o {output}: that is the bake itself; name an image file")
    probe = oiio.ImageOutput.create(str(out))
    if probe is None:
        oiio.geterror()  # clear OpenImageIO's pending message
        raise UsageError(f"-o {output}: OpenImageIO cannot write '{out.suffix}' files "
                         f"(use .png, .exr, .jpg or .tif)")


def parse_slice(text: str, up: str | None = None) -> tuple[str, float]:
    """``"x=0.1"`` -> ``("x", 0.1)``: a horizontal stage axis and a coordinate on it.

    up : the stage's up axis, "Y" or "Z"; None checks the syntax only.
    """
    m = _SLICE_RE.match(text)
    if not m:
        raise UsageError(f"--slice {text!r}: expected AXIS=VALUE, for example x=0.5")
    axis, value = m.group(1).lower(), float(m.group(2))
    if up is None:
        if axis not in "xyz":
            raise UsageError(f"--slice {text}: unknown axis {axis!r}; expected x, y or z")
        return axis, value
    allowed = ("x", "y") if up == "Z" else ("x", "z")
    if axis == up.lower():
        raise UsageError(f"--slice {text}: {axis} is the stage's up axis; a slice is vertical, "
                         f"give {allowed[0]}=VALUE or {allowed[1]}=VALUE")
    if axis not in allowed:
        raise UsageError(f"--slice {text}: unknown axis {axis!r}; expected {allowed[0]} or {allowed[1]}")
    if not math.isfinite(value):
        raise UsageError(f"--slice {text}: the value must be a finite number")
    return axis, value


# --- reading -----------------------------------------------------------------------------
def open_bake(path: str) -> Bake:
    """Open the root layer of a bake and read its grid, layers and frame range."""
    if not Path(path).is_file():
        raise InputError(f"cannot read @{path}@: no such file")
    try:
        layer = Sdf.Layer.OpenAsAnonymous(str(path))
    except Tf.ErrorException as exc:
        raise InputError(f"cannot read @{path}@: {tf_reason(exc)}") from None
    if layer is None:
        raise InputError(f"cannot read @{path}@ as a USD layer")
    prim = layer.GetPrimAtPath(tokens.GROUND_PATH)
    if prim is None:
        raise InputError(f"@{path}@ has no <{tokens.GROUND_PATH}> in its root layer "
                         f"(is it the output of usdlayer bake?)")
    data = dict(prim.customData).get(tokens.CUSTOM_DATA_KEY, {})
    g = data.get("grid")
    rng = data.get("frameRange")
    if not g or rng is None:
        raise InputError(f"<{tokens.GROUND_PATH}> in @{path}@ lacks the layeredGround:grid and "
                         f"frameRange customData of a usdlayer bake")
    names = set(prim.nameChildren.keys())
    layers = 0
    while tokens.LAYER_NAME.format(layers) in names:
        layers += 1
    if layers == 0:
        raise InputError(f"<{tokens.GROUND_PATH}> in @{path}@ has no "
                         f"<{tokens.LAYER_NAME.format(0)}>")

    def param(name: str, fallback: float) -> float:
        a = layer.GetAttributeAtPath(Sdf.Path(f"{tokens.GROUND_PATH}.{tokens.NAMESPACE}:{name}"))
        return float(a.default) if a is not None and a.default is not None else fallback

    try:
        grid = Grid(x0=float(g["x0"]), y0=float(g["y0"]), du=float(g["du"]), dv=float(g["dv"]),
                    nu=int(g["nu"]), nv=int(g["nv"]), layers=layers, spacing=0.0, tile=int(g["tile"]))
    except (KeyError, TypeError, ValueError):
        raise InputError(f"<{tokens.GROUND_PATH}> in @{path}@: layeredGround:grid customData is "
                         f"incomplete (needs nu, nv, du, dv, x0, y0, tile)") from None
    spacing = param("layerSpacing", grid.cell)
    grid = Grid(grid.x0, grid.y0, grid.du, grid.dv, grid.nu, grid.nv, layers, spacing, grid.tile)
    up = "Z" if layer.pseudoRoot.GetInfo("upAxis") == "Z" else "Y"  # USD's fallback is Y
    bake = Bake(path=str(path), layer=layer, grid=grid, up=up,
                frame_range=(float(rng[0]), float(rng[1])), colors=np.zeros((layers, 3)),
                displacement_max=param("displacementMax", 0.0) * spacing)
    bake.colors = np.array([_layer_color(bake, k) for k in range(layers)], dtype=np.float64)
    return bake


def _layer_color(bake: Bake, k: int) -> np.ndarray:
    """(3,) float64 — linear displayColor of layer k (authored on the layer, constant)."""
    v = _value_at(bake.layer, Sdf.Path(f"{tokens.GROUND_PATH}/{tokens.LAYER_NAME.format(k)}.{tokens.COLOR}"),
                  bake.frame_range[0])
    if v is None or len(v) == 0:
        return np.array([0.5, 0.5, 0.5])
    return np.asarray(v, dtype=np.float64).reshape(-1, 3)[0]


def _value_at(layer: Sdf.Layer, path: Sdf.Path, t: float):
    """The value of attribute ``path`` at time t, resolved as Usd resolves one layer.

    Returns a Vt array (held samples, defaults), a numpy array (interpolated), or None.
    """
    if layer.GetNumTimeSamplesForPath(path) == 0:
        spec = layer.GetAttributeAtPath(path)
        return None if spec is None else spec.default
    _, lo, hi = layer.GetBracketingTimeSamplesForPath(path, t)
    a = layer.QueryTimeSample(path, lo)
    if lo == hi:
        return a
    b = layer.QueryTimeSample(path, hi)
    if isinstance(a, (Sdf.ValueBlock,)) or isinstance(b, (Sdf.ValueBlock,)):
        return a
    na, nb = np.asarray(a), np.asarray(b)
    if na.shape != nb.shape or not np.issubdtype(na.dtype, np.floating):
        return a  # Usd holds int arrays and arrays whose length changes
    u = (t - lo) / (hi - lo)
    return (1.0 - u) * na + u * nb


def _tile_array(bake: Bake, k: int, r: int, c: int, name: str, t: float, shape: tuple[int, ...],
                fill: float | None) -> np.ndarray:
    """float64 array of ``shape`` — one tile attribute at t.

    Where the attribute has no value: ``fill`` everywhere, or InputError when fill is None.
    """
    path = bake.tile_attr(k, r, c, name)
    v = _value_at(bake.layer, path, t)
    if v is None:
        if fill is None:
            raise InputError(f"<{path}> in @{bake.path}@ has no value at frame {t:g}")
        return np.full(shape, fill, dtype=np.float64)
    arr = np.asarray(v, dtype=np.float64)
    if arr.size != math.prod(shape):
        got = arr.shape[0] if arr.ndim else 0
        raise InputError(f"<{path}> in @{bake.path}@ has {got} values at frame {t:g}, "
                         f"expected {shape[0] * shape[1]}")
    return arr.reshape(shape)


def _tile_heights(bake: Bake, k: int, r: int, c: int, t: float) -> np.ndarray:
    """(fh + 1, fw + 1) float64 — ground-frame height of a tile's vertices at t."""
    j0, j1, i0, i1 = bake.grid.tile_faces(r, c)
    pts = _tile_array(bake, k, r, c, tokens.POINTS, t, (j1 - j0 + 1, i1 - i0 + 1, 3), None)
    # Ground height is stage Z for a Z-up stage and stage Y for a Y-up stage.
    return (pts[..., 2] if bake.up == "Z" else pts[..., 1]) + bake.layer_offset(k)


def _tile_opacity(bake: Bake, k: int, r: int, c: int, t: float) -> np.ndarray:
    """(fh, fw) float64 — displayOpacity of a tile's faces at t (1 where unauthored)."""
    j0, j1, i0, i1 = bake.grid.tile_faces(r, c)
    return _tile_array(bake, k, r, c, tokens.OPACITY, t, (j1 - j0, i1 - i0), 1.0)


def layer_heights(bake: Bake, k: int, t: float) -> np.ndarray:
    """(nv + 1, nu + 1) float64 — ground-frame heights of layer k's vertices at t."""
    g = bake.grid
    out = np.empty((g.nv + 1, g.nu + 1))
    for r in range(g.tiles_v):
        for c in range(g.tiles_u):
            j0, j1, i0, i1 = g.tile_faces(r, c)
            out[j0:j1 + 1, i0:i1 + 1] = _tile_heights(bake, k, r, c, t)
    return out


def layer_opacity(bake: Bake, k: int, t: float) -> np.ndarray:
    """(nv, nu) float64 — displayOpacity of layer k's faces at t."""
    g = bake.grid
    out = np.empty((g.nv, g.nu))
    for r in range(g.tiles_v):
        for c in range(g.tiles_u):
            j0, j1, i0, i1 = g.tile_faces(r, c)
            out[j0:j1, i0:i1] = _tile_opacity(bake, k, r, c, t)
    return out


def strip(bake: Bake, ground_axis: int, index: int, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The row or column of faces a slice crosses, in every layer, at t.

    ground_axis : 0 for a slice at fixed ground x (faces ``[:, index]``, running along y),
        1 for a slice at fixed ground y (faces ``[index, :]``, running along x)
    Returns heights : (layers, n + 1, 2) float64 — heights of the vertices on the two
    vertex lines either side of the strip (lower line first), and opacity : (layers, n)
    float64, with n the faces along the strip. Only the tiles the strip crosses are read.
    """
    g = bake.grid
    n = g.nv if ground_axis == 0 else g.nu
    heights = np.empty((g.layers, n + 1, 2))
    opacity = np.empty((g.layers, n))
    t_fixed = index // g.tile
    for k in range(g.layers):
        for s in range(g.tiles_v if ground_axis == 0 else g.tiles_u):
            r, c = (s, t_fixed) if ground_axis == 0 else (t_fixed, s)
            j0, j1, i0, i1 = g.tile_faces(r, c)
            h = _tile_heights(bake, k, r, c, t)
            o = _tile_opacity(bake, k, r, c, t)
            if ground_axis == 0:
                li = index - i0
                heights[k, j0:j1 + 1] = h[:, li:li + 2]
                opacity[k, j0:j1] = o[:, li]
            else:
                lj = index - j0
                heights[k, i0:i1 + 1] = h[lj:lj + 2, :].T
                opacity[k, i0:i1] = o[lj, :]
    return heights, opacity


# --- slice ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class SliceLine:
    """Where a slice runs, in the ground frame.

    ground_axis : 0 when the slice is at fixed ground x, 1 at fixed ground y
    coord : the fixed ground coordinate, stage units
    across : name of the stage axis that runs left to right in the image
    sign : +1 when that stage axis equals the ground axis along the slice, -1 when it is
        its negative (stage Z = -ground y on a Y-up stage)
    """

    ground_axis: int
    coord: float
    across: str
    sign: int


def slice_line(bake: Bake, axis: str, value: float) -> SliceLine:
    """Map a stage-axis slice to the ground frame (Y-up: ground (x, y, h) = stage (X, -Z, Y))."""
    if axis == "x":
        line = SliceLine(0, value, "y" if bake.up == "Z" else "z", 1 if bake.up == "Z" else -1)
    elif axis == "y":
        line = SliceLine(1, value, "x", 1)
    else:  # z on a Y-up stage
        line = SliceLine(1, -value, "x", 1)
    g = bake.grid
    lo = g.x0 if line.ground_axis == 0 else g.y0
    hi = lo + (g.du * g.nu if line.ground_axis == 0 else g.dv * g.nv)
    slo, shi = sorted((lo, hi) if axis != "z" else (-hi, -lo))
    if not slo <= value <= shi:
        raise UsageError(f"--slice {axis}={value:g} is off the ground, which spans "
                         f"{axis} = {slo:g} to {shi:g}")
    return line


def render_slice(bake: Bake, t: float, axis: str, value: float, *,
                 width: int) -> tuple[np.ndarray, str]:
    """A cross-section through every layer at stage ``axis = value``, at frame t.

    Returns rgb : (height, width, 3) float32 — linear RGB, and the caption text (the
    scale). Horizontal scale: the ground's extent across the image fills ``width`` minus
    the margins. Vertical scale: the same (1:1) unless the layers would be closer than
    MIN_LAYER_PITCH_PX (then stretched) or the image taller than MAX_HEIGHT_RATIO times
    its width (then squashed); the caption names the factor.
    """
    g = bake.grid
    line = slice_line(bake, axis, value)
    fixed0, dfix, nfix = (g.x0, g.du, g.nu) if line.ground_axis == 0 else (g.y0, g.dv, g.nv)
    p0, dp, n = (g.y0, g.dv, g.nv) if line.ground_axis == 0 else (g.x0, g.du, g.nu)
    index = min(int(np.floor((line.coord - fixed0) / dfix)), nfix - 1)
    frac = np.clip((line.coord - (fixed0 + index * dfix)) / dfix, 0.0, 1.0)
    heights, opacity = strip(bake, line.ground_axis, index, t)
    profile = (1.0 - frac) * heights[..., 0] + frac * heights[..., 1]  # (layers, n + 1)

    # Horizontal: pixel column edges in the ground coordinate along the slice.
    margin = max(MIN_MARGIN_PX, int(round(MARGIN_FRACTION * width)))
    scale = n * dp / max(1, width - 2 * margin)  # stage units per pixel
    edges_img = (np.arange(width + 1) - margin) * scale  # distance from the image-left ground edge
    p_edges = p0 + edges_img if line.sign > 0 else p0 + n * dp - edges_img
    p_centres = 0.5 * (p_edges[:-1] + p_edges[1:])
    face = np.floor((p_centres - p0) / dp).astype(np.int64)
    inside = (face >= 0) & (face < n)
    face = np.clip(face, 0, n - 1)
    fv = np.clip((p_edges - p0) / dp, 0.0, float(n))
    v0 = np.minimum(np.floor(fv).astype(np.int64), n - 1)
    u = fv - v0
    h_edges = profile[:, v0] * (1.0 - u) + profile[:, v0 + 1] * u  # (layers, width + 1)

    # Vertical: room for every layer and the top layer's highest allowed rise.
    rest_top = profile[1].max() + g.spacing if g.layers > 1 else profile[0].max()
    z_top = max(profile.max(), rest_top + bake.displacement_max)
    z_bot = profile.min()
    span = max(z_top - z_bot, g.spacing, 1e-12)
    vscale, note = scale, "1:1"
    if g.spacing > 0 and g.spacing / vscale < MIN_LAYER_PITCH_PX:
        vscale = g.spacing / MIN_LAYER_PITCH_PX
    line_px = max(1.0, LINE_FRACTION * g.spacing / vscale)
    if span / vscale + line_px > MAX_HEIGHT_RATIO * width:
        vscale = span / max(1.0, MAX_HEIGHT_RATIO * width - 1.0)
        line_px = max(1.0, LINE_FRACTION * g.spacing / vscale)
    if not math.isclose(vscale, scale, rel_tol=1e-6):
        factor = scale / vscale
        note = f"vertical x{factor:.3g}" if factor > 1 else f"vertical x{factor:.3g} (squashed)"
    caption_px = CAPTION_PX if width >= CAPTION_MIN_WIDTH else MIN_MARGIN_PX
    height = int(math.ceil(TOP_MARGIN_PX + span / vscale + line_px + caption_px))

    def rows(z: np.ndarray) -> np.ndarray:  # stage height -> pixel row coordinate
        return TOP_MARGIN_PX + line_px / 2 + (z_top - z) / vscale

    rgb = np.empty((height, width, 3), dtype=np.float32)
    rgb[:] = BACKGROUND
    # Deepest layer first, so the top layer is painted over anything it dips into.
    for k in range(g.layers - 1, -1, -1):
        hi_z = np.maximum(h_edges[k, :-1], h_edges[k, 1:])
        lo_z = np.minimum(h_edges[k, :-1], h_edges[k, 1:])
        y0 = rows(hi_z) - line_px / 2  # (width,) band top, pixel rows
        y1 = rows(lo_z) + line_px / 2
        alpha_col = np.where(inside, opacity[k, face], 0.0)  # carved faces stay empty
        if not np.any(alpha_col > 0):
            continue
        r0 = max(0, int(np.floor(y0.min())))
        r1 = min(height, int(np.ceil(y1.max())))
        if r1 <= r0:
            continue
        r = np.arange(r0, r1, dtype=np.float64)[:, None]
        # Exact vertical coverage of each pixel row by the band: anti-aliased edges.
        cover = np.clip(np.minimum(y1[None, :], r + 1) - np.maximum(y0[None, :], r), 0.0, 1.0)
        a = (cover * alpha_col[None, :]).astype(np.float32)[..., None]
        rgb[r0:r1] = rgb[r0:r1] * (1 - a) + bake.colors[k].astype(np.float32) * a
    caption = (f"{Path(bake.path).name}  frame {t:g}  slice {axis} = {value:g}  "
               f"({line.across} to the right)  {g.layers} layers  "
               f"1 px = {scale:.3g} stage units  ({note})")
    return rgb, caption


# --- top view ------------------------------------------------------------------------------
def render_top(bake: Bake, t: float, *, width: int) -> np.ndarray:
    """The top layer seen from above at frame t.

    Returns rgb : (height, width, 3) float32 — linear RGB; height keeps the ground's
    aspect. Image right is +x; image up is +y for a Z-up stage and -z for a Y-up stage
    (looking down the up axis either way). Grey by top-layer height, normalized over the
    frame's range (mid-grey when flat); carved top faces HOLE_COLOR; faces carved only
    in lower layers tinted toward TUNNEL_COLOR by the fraction of lower layers carved.
    """
    g = bake.grid
    wg, hg = g.du * g.nu, g.dv * g.nv
    height = max(1, int(round(width * hg / wg)))
    h = layer_heights(bake, 0, t)  # (nv + 1, nu + 1)
    top_op = layer_opacity(bake, 0, t)  # (nv, nu)
    carved_below = np.zeros((g.nv, g.nu))
    for k in range(1, g.layers):
        carved_below += 1.0 - layer_opacity(bake, k, t)
    frac_below = carved_below / max(1, g.layers - 1)

    # Pixel centres in continuous vertex coordinates; row 0 is the far (+y) edge.
    fx = np.clip((np.arange(width) + 0.5) / width * g.nu, 0.0, g.nu)
    fy = np.clip((height - np.arange(height) - 0.5) / height * g.nv, 0.0, g.nv)
    i = np.minimum(np.floor(fx).astype(np.int64), g.nu - 1)
    j = np.minimum(np.floor(fy).astype(np.int64), g.nv - 1)
    ux, uy = (fx - i)[None, :], (fy - j)[:, None]
    J, I = j[:, None], i[None, :]
    hp = ((h[J, I] * (1 - ux) + h[J, I + 1] * ux) * (1 - uy)
          + (h[J + 1, I] * (1 - ux) + h[J + 1, I + 1] * ux) * uy)  # (height, width) bilinear
    lo, hi = float(np.nanmin(h)), float(np.nanmax(h))
    if not hi - lo > 1e-9 * max(wg, hg):
        grey = np.full(hp.shape, GREY_FLAT)
    else:
        grey = GREY_LOW + (GREY_HIGH - GREY_LOW) * (hp - lo) / (hi - lo)
    rgb = np.repeat(srgb_decode(grey)[..., None], 3, axis=2)

    below = frac_below[J, I]
    tint = np.where(below > 0, TUNNEL_TINT_MIN + TUNNEL_TINT_RANGE * below, 0.0)[..., None]
    rgb = rgb * (1 - tint) + np.asarray(TUNNEL_COLOR) * tint
    hole = (1.0 - top_op[J, I])[..., None]  # opacity 0: fully the hole colour
    rgb = rgb * (1 - hole) + np.asarray(HOLE_COLOR) * hole
    return rgb.astype(np.float32)


# --- writing -------------------------------------------------------------------------------
def srgb_encode(linear) -> np.ndarray:
    """The sRGB transfer function: linear [0, 1] -> display [0, 1], same shape."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_decode(display) -> np.ndarray:
    """Inverse of :func:`srgb_encode`: display [0, 1] -> linear [0, 1], same shape."""
    x = np.clip(np.asarray(display, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


def write_image(rgb: np.ndarray, output: str, *, caption: str | None = None,
                description: str = "") -> None:
    """Write rgb : (height, width, 3) linear float to ``output``, atomically.

    Display formats get sRGB-encoded 8-bit pixels, float formats linear half floats.
    ``caption`` is drawn in the bottom CAPTION_PX rows when it fits.
    """
    out = Path(output)
    is_float = out.suffix.lower() in FLOAT_FORMATS
    pixels = rgb if is_float else srgb_encode(rgb)
    h, w = rgb.shape[:2]
    spec = oiio.ImageSpec(w, h, 3, oiio.FLOAT)
    buf = oiio.ImageBuf(spec)
    buf.set_pixels(oiio.ROI(0, w, 0, h, 0, 1, 0, 3), np.ascontiguousarray(pixels, dtype=np.float32))
    if caption and w >= CAPTION_MIN_WIDTH and h > CAPTION_PX:
        color = list(CAPTION_COLOR) if is_float else srgb_encode(CAPTION_COLOR).tolist()
        # A missing font only loses the caption; the image is still right.
        oiio.ImageBufAlgo.render_text(buf, 6, h - (CAPTION_PX - CAPTION_FONT_PX) // 2 - 2,
                                      caption, CAPTION_FONT_PX, "", color)
        buf.geterror()
    buf.specmod().attribute("ImageDescription", description)
    buf.specmod().attribute("Software", f"usdlayer {__version__}")
    buf.specmod().attribute("oiio:ColorSpace", "lin_rec709" if is_float else "sRGB")
    fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=out.suffix, dir=out.parent.resolve())
    os.close(fd)
    try:
        if not buf.write(tmp, oiio.HALF if is_float else oiio.UINT8):
            raise OSError(f"cannot write image @{output}@: {buf.geterror() or oiio.geterror()}")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; an image is not
        os.replace(tmp, out)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
