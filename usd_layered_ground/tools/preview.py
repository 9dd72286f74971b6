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

Reading goes through :func:`usd_layered_ground.usd.contract.open_bake`: the
bake's root layer alone, values resolved at the frame as ``Usd`` resolves one
layer (our writer writes held keys, so integer frames are exact). Writing goes
through :mod:`usd_layered_ground.tools.image` (linear colour in, sRGB-encoded 8 bits
for display formats, linear half floats for .exr and .hdr).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..output.partial import held_range, warn_if_unfinished
from ..output.refined import top_profile
from ..params.lengths import unit_names
from ..usd.contract import Bake, open_bake
from ..words import count
from .image import CAPTION_MIN_WIDTH, CAPTION_PX, check_image_path, srgb_decode, write_image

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

#: Accepted image widths, pixels.
MIN_WIDTH, MAX_WIDTH = 16, 16384

_SLICE_RE = re.compile(r"^\s*([A-Za-z])\s*=\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*$")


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
    check_image_path(output, baked)
    bake = open_bake(baked)
    (lo, hi), held = held_range(bake)  # a partial file's: up to its last checkpoint
    if not (math.isfinite(frame) and lo <= frame <= hi):
        raise UsageError(f"--frame {frame:g} is outside " + (
            held or f"the baked range {lo:g}:{hi:g} of @{baked}@"))
    warn_if_unfinished(bake)
    if top:
        rgb = render_top(bake, frame, width=width)
        caption = top_caption(bake, frame)
        if width >= CAPTION_MIN_WIDTH:  # a band below the view for it
            band = np.broadcast_to(np.asarray(BACKGROUND), (CAPTION_PX, width, 3))
            rgb = np.concatenate([rgb, band.astype(np.float32)])
        desc = f"top view of @{Path(baked).name}@ at frame {frame:g}"  # the name: reruns stay identical
    else:
        axis, value = parse_slice(slice_spec, bake.up)
        rgb, caption = render_slice(bake, frame, axis, value, width=width)
        desc = f"slice {axis} = {value:g} of @{Path(baked).name}@ at frame {frame:g}: {caption}"
    write_image(rgb, output, caption=caption, description=desc)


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
def _tile_heights(bake: Bake, k: int, r: int, c: int, t: float) -> np.ndarray:
    """(fh + 1, fw + 1) float64 — ground-frame height of a tile's vertices at t."""
    pts = bake.tile_points(k, r, c, t)  # in the layer's frame: v4's tile translate applied
    # Ground height is stage Z for a Z-up stage and stage Y for a Y-up stage.
    return (pts[..., 2] if bake.up == "Z" else pts[..., 1]) + bake.layer_offset(k)


def _tile_opacity(bake: Bake, k: int, r: int, c: int, t: float) -> np.ndarray:
    """(fh, fw) float64 — the opacity of a tile's faces at t, in every hole form."""
    return bake.tile_opacity(k, r, c, t)


def layer_heights(bake: Bake, k: int, t: float) -> np.ndarray:
    """(nv + 1, nu + 1) float64 — ground-frame heights of layer k's vertices at t."""
    g = bake.grid
    out = np.empty((g.nv + 1, g.nu + 1))
    for r in range(g.tiles_v):
        for c in range(g.tiles_u):
            j0, j1, i0, i1 = g.tile_faces(r, c)
            out[j0:j1 + 1, i0:i1 + 1] = _tile_heights(bake, k, r, c, t)
    return out


def layer_xy(bake: Bake, k: int, t: float) -> np.ndarray:
    """(nv + 1, nu + 1, 2) float64 — ground x and y of layer k's vertices at t (off the grid
    where outline 'contour' moved them, v9)."""
    g = bake.grid
    out = np.empty((g.nv + 1, g.nu + 1, 2))
    for r in range(g.tiles_v):
        for c in range(g.tiles_u):
            j0, j1, i0, i1 = g.tile_faces(r, c)
            out[j0:j1 + 1, i0:i1 + 1] = _ground_xy(bake, bake.tile_points(k, r, c, t))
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


def strip(bake: Bake, ground_axis: int, index: int, t: float, *,
          places: bool = False) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The row or column of faces a slice crosses, in every layer, at t.

    ground_axis : 0 for a slice at fixed ground x (faces ``[:, index]``, running along y),
        1 for a slice at fixed ground y (faces ``[index, :]``, running along x)
    Returns heights : (layers, n + 1, 2) float64 — heights of the vertices on the two
    vertex lines either side of the strip (lower line first), and opacity : (layers, n)
    float64, with n the faces along the strip. Only the tiles the strip crosses are read.
    With ``places`` also where those vertices are: (layers, n + 1, 2, 2) float64, ground
    (along the slice, across it) — off the grid where outline 'contour' moved them (v9).
    """
    g = bake.grid
    n = g.nv if ground_axis == 0 else g.nu
    heights = np.empty((g.layers, n + 1, 2))
    opacity = np.empty((g.layers, n))
    where = np.empty((g.layers, n + 1, 2, 2)) if places else None
    t_fixed = index // g.tile
    for k in range(g.layers):
        for s in range(g.tiles_v if ground_axis == 0 else g.tiles_u):
            r, c = (s, t_fixed) if ground_axis == 0 else (t_fixed, s)
            j0, j1, i0, i1 = g.tile_faces(r, c)
            pts = bake.tile_points(k, r, c, t)  # in the layer's frame: v4's tile translate applied
            h = _heights(bake, pts) + bake.layer_offset(k)
            o = _tile_opacity(bake, k, r, c, t)
            if ground_axis == 0:
                li = index - i0
                heights[k, j0:j1 + 1] = h[:, li:li + 2]
                opacity[k, j0:j1] = o[:, li]
            else:
                lj = index - j0
                heights[k, i0:i1 + 1] = h[lj:lj + 2, :].T
                opacity[k, i0:i1] = o[lj, :]
            if places:
                xy = _ground_xy(bake, pts)  # (fh + 1, fw + 1, 2)
                if ground_axis == 0:  # along y, across x
                    where[k, j0:j1 + 1] = xy[:, li:li + 2, ::-1]
                else:
                    where[k, i0:i1 + 1] = xy[lj:lj + 2, :].transpose(1, 0, 2)
    return (heights, opacity) if not places else (heights, opacity, where)


def _heights(bake: Bake, pts: np.ndarray) -> np.ndarray:
    """Ground-frame heights of stage-axis points in their layer's frame: stage Z (Z up) or Y (Y up)."""
    return pts[..., 2] if bake.up == "Z" else pts[..., 1]


def _ground_xy(bake: Bake, pts: np.ndarray) -> np.ndarray:
    """(..., 2) — ground x and y of stage-axis points: stage (X, Y) on a Z-up stage, (X, -Z) on a Y-up one."""
    return pts[..., :2] if bake.up == "Z" else np.stack([pts[..., 0], -pts[..., 2]], axis=-1)


def crossing(where: np.ndarray, heights: np.ndarray, coord: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the slice at the fixed ground coordinate ``coord`` crosses each edge between the
    strip's two vertex lines, and the height there: (along, height), each (layers, n + 1)
    float64 (:func:`strip`'s ``places`` and heights). On the grid, ``along`` is the grid's
    vertex positions; where outline 'contour' moved an edge's ends, its moved place."""
    a0, a1 = where[..., 0, 0], where[..., 1, 0]
    f0, f1 = where[..., 0, 1], where[..., 1, 1]
    s = np.clip((coord - f0) / np.where(f1 > f0, f1 - f0, 1.0), 0.0, 1.0)
    along = np.maximum.accumulate(a0 + s * (a1 - a0), axis=-1)  # no face folds: kept in order
    return along, heights[..., 0] + s * (heights[..., 1] - heights[..., 0])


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
    outlined = bake.param("outline") == "contour"  # v9: hole edges off the grid, drawn where they are
    got = strip(bake, line.ground_axis, index, t, places=outlined)
    heights, opacity = got[:2]
    profile = (1.0 - frac) * heights[..., 0] + frac * heights[..., 1]  # (layers, n + 1)
    if outlined:
        along, profile = crossing(got[2], heights, line.coord)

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
    faces = np.broadcast_to(face, (g.layers, width))
    ins = np.broadcast_to(inside, (g.layers, width))
    if outlined:  # each layer's faces end where its moved edges cross the slice
        h_edges = np.stack([np.interp(p_edges, along[k], profile[k]) for k in range(g.layers)])
        faces = np.stack([np.clip(np.searchsorted(along[k], p_centres, side="right") - 1, 0, n - 1)
                          for k in range(g.layers)])
        ins = (p_centres >= along[:, :1]) & (p_centres < along[:, -1:])
    fine = top_profile(bake, line.ground_axis, line.coord, t)  # refined top-layer tiles (v6)
    if fine is not None:
        h_edges[0] = np.interp(p_edges, *fine)

    # Vertical: room for every layer and the top layer's highest allowed rise.
    rest_top = profile[1].max() + g.spacing if g.layers > 1 else profile[0].max()
    z_top = max(profile.max(), rest_top + bake.displacement_max_height)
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
        alpha_col = np.where(ins[k], opacity[k, faces[k]], 0.0)  # carved faces stay empty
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
        rgb[r0:r1] = rgb[r0:r1] * (1 - a) + bake.layer_color(k).astype(np.float32) * a
    caption = (f"{Path(bake.path).name}  frame {t:g}  slice {axis} = {value:g}  "
               f"({line.across} to the right)  {count(g.layers, 'layer')}  "
               f"1 px = {scale:.3g} stage units  ({note})")
    return rgb, caption


# --- top view ------------------------------------------------------------------------------
def top_caption(bake: Bake, t: float) -> str:
    """What a top view shows, its orientation and scale, in one line."""
    g = bake.grid
    h = layer_heights(bake, 0, t)
    unit = unit_names(bake.meters_per_unit or 1.0)[0]
    up = "y up" if bake.up == "Z" else "-z up"
    return (f"from above at frame {t:g}: x right, {up}; {g.du * g.nu:.3g} x {g.dv * g.nv:.3g} {unit}; "
            f"height {float(np.nanmin(h)):.3g} dark to {float(np.nanmax(h)):.3g} light; red holes, "
            f"blue tunnels")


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
