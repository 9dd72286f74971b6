"""Data maps of a bake for game engines and compositors: ``usdlayer maps``.

Per baked frame, five float EXRs (docs/maps.md describes each, its pixel grid
and its metadata):

- per vertex, (nu + 1) x (nv + 1) pixels: ``height`` (the top layer's height
  above its rest surface, stage units) and ``normal`` (the top layer's baked
  ``primvars:normals`` in the ground frame, X/Y/Z = ground u/v/up);
- per face, nu x nv pixels: ``mask`` (the top layer's opacity),
  ``depth_open`` (how deep one sees from above: k x spacing for the first
  layer k whose face is opaque) and ``depth_carved`` (how deep the carving
  reaches: (k + 1) x spacing for the deepest carved layer k, 0 where nothing
  is carved). The two differ exactly where an opaque face lies over a carved
  one: under tunnels.

Rows are flipped so that the image shows the ground from above with +x to
the right and ground +y up (``usdlayer:rowOrder`` = ``yUp``): row 0 is the
last grid row (v = nv for vertices, nv - 1 for faces), as in ``preview --top``.

Reading goes through :func:`usd_layered_ground.usd.contract.open_bake`; the
top layer's heights and every layer's opacity through
:func:`usd_layered_ground.tools.preview.layer_heights` and
:func:`~usd_layered_ground.tools.preview.layer_opacity` (so every form of holes a
bake writes reads here as it does in ``preview``). Each EXR is written under
a temporary name in the folder and renamed into place: no partial file stays.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import OpenImageIO as oiio

from ..errors import InputError, OutputExistsError, UsageError
from ..files import atomic_write
from ..output.partial import held_range, warn_if_unfinished
from ..params.lengths import unit_names
from ..usd import tokens
from ..usd.contract import OUTLINE_VERSION, Bake, open_bake, rest_tile_path, tile_path
from ..version import __version__
from .coverage import covered
from .preview import layer_heights, layer_opacity, layer_xy

#: The maps, in the order they are written for a frame, and their pixel registration.
REGISTRATION = {"height": "vertex", "normal": "vertex", "mask": "face",
                "depth_open": "face", "depth_carved": "face"}
MAPS = tuple(REGISTRATION)
#: Channel names: one grey channel, or the normal's X, Y, Z as R, G, B.
CHANNELS = {"normal": ("R", "G", "B")}
GREY = ("Y",)
#: What the pixel values are, by map (``usdlayer:valueUnit``).
VALUE_UNIT = {"height": "stage units", "normal": "unit vector", "mask": "opacity",
              "depth_open": "stage units", "depth_carved": "stage units"}
#: Image row 0 is the last grid row: the image is the ground seen from above, ground +y up.
ROW_ORDER = "yUp"
#: A face is carved below this opacity: the layer materials' opacityThreshold.
CARVED_BELOW = 0.5
#: Data, not colour: no colour transform (OpenImageIO reads it back as "data").
COLOR_SPACE = "Raw"
#: USD's metersPerUnit when a stage authors none.
USD_FALLBACK_METERS_PER_UNIT = 0.01
#: The namespace of every attribute of ours in an EXR header.
NS = "usdlayer"

ProgressFn = Callable[[int, int, float], None]


# --- which frames, which files --------------------------------------------------------------
def map_frames(bake: Bake, frames: tuple[float, float] | None) -> list[int]:
    """The whole frames to write: every one in the baked range, or those of ``frames``
    (A, B, both included). UsageError for fractional ends or a range outside the bake's.
    An unfinished partial bake's range ends at its last checkpoint (:func:`..partial.held_range`)."""
    (lo, hi), held = held_range(bake)
    if frames is None:
        first, last = math.ceil(lo), math.floor(hi)
    else:
        a, b = frames
        text = f"--frames {a:g}:{b:g}"
        if not (math.isfinite(a) and math.isfinite(b)):
            raise UsageError(f"{text}: expected finite frames")
        if not (float(a).is_integer() and float(b).is_integer()):
            raise UsageError(f"{text}: maps are written at whole frames; give whole numbers")
        if a > b:
            raise UsageError(f"{text}: the first frame is after the last")
        if not (lo <= a and b <= hi):
            raise UsageError(f"{text} is outside " + (held or f"the baked range {lo:g}:{hi:g} of @{bake.path}@"))
        first, last = int(a), int(b)
    if first > last:
        raise InputError(f"@{bake.path}@ has no whole frame in its baked range {lo:g}:{hi:g}")
    return list(range(first, last + 1))


def file_name(name: str, frame: int) -> str:
    """``height.0001.exr``: the map's name, the frame padded to 4 digits, ``.exr``."""
    return f"{name}.{frame:04d}.exr"


def check_folder(output: str) -> Path:
    """The folder to write into; UsageError when it cannot be one (it may not exist yet,
    but its parent must)."""
    out = Path(output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o {output}: @{out}@ is not a folder")
    parent = out if out.is_dir() else (out.parent if str(out.parent) else Path("."))
    if not parent.is_dir():
        raise UsageError(f"-o {output}: folder @{parent}@ does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"-o {output}: folder @{parent}@ is not writable")
    return out


# --- reading --------------------------------------------------------------------------------
def _up(bake: Bake, pts: np.ndarray) -> np.ndarray:
    """Ground-frame height of stage-axis points: stage Z (Z up) or stage Y (Y up)."""
    return pts[..., 2] if bake.up == "Z" else pts[..., 1]


def rest_heights(bake: Bake) -> np.ndarray:
    """(nv + 1, nu + 1) float64 — the top layer's rest heights, from the rest class's
    points (v2). A v1 bake has no rest class: its layer 1 holds the rest points (only
    the top layer's points move); a v1 bake of one layer, its first frame's."""
    g = bake.grid
    out = np.empty((g.nv + 1, g.nu + 1))
    for r, c in bake.tiles():
        j0, j1, i0, i1 = g.tile_faces(r, c)
        prim = rest_tile_path(r, c) if bake.has_rest else tile_path(min(1, g.layers - 1), r, c)
        path = f"{prim}.{tokens.POINTS}"
        if bake.covered(r, c):  # v7: under the rest cover
            path = f"{bake.cover.block_path(r, c)}.{tokens.POINTS}"
            value = bake.cover.value(r, c, tokens.POINTS)
        else:
            value = bake.value_at(path, bake.frame_range[0])  # static
        if value is None:
            raise InputError(f"<{path}> in @{bake.path}@ has no rest value")
        pts = np.asarray(value, dtype=np.float64)
        shape = (j1 - j0 + 1, i1 - i0 + 1)
        if pts.size != 3 * shape[0] * shape[1]:
            raise InputError(f"<{path}> in @{bake.path}@ has {len(pts)} points, expected "
                             f"{shape[0] * shape[1]}")
        out[j0:j1 + 1, i0:i1 + 1] = _up(bake, pts.reshape(*shape, 3) + bake.tile_offset(r, c))
    return out + bake.layer_offset(0)  # layer 1's points are in its own frame, as the top's


def layer_normals(bake: Bake, k: int, t: float) -> np.ndarray:
    """(nv + 1, nu + 1, 3) float64 — layer k's baked vertex normals at t, in the ground
    frame (x, y, up): stage (X, Y, Z) on a Z-up stage, (X, -Z, Y) on a Y-up one."""
    g = bake.grid
    out = np.empty((g.nv + 1, g.nu + 1, 3))
    for r, c in bake.tiles():
        j0, j1, i0, i1 = g.tile_faces(r, c)
        n = bake.tile_array(k, r, c, tokens.NORMALS, t, (j1 - j0 + 1, i1 - i0 + 1, 3), None)
        out[j0:j1 + 1, i0:i1 + 1] = n if bake.up == "Z" else np.stack(
            [n[..., 0], -n[..., 2], n[..., 1]], axis=-1)
    return out


def depths(opacities: Iterable[np.ndarray], spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """(depth_open, depth_carved), each (nv, nu) float64, of each layer's (nv, nu) opacity,
    top layer first (one layer at a time: a deep stack is never held whole).

    depth_open : k x spacing for the first layer k (from the top) whose face is opaque;
        layers x spacing where every layer is carved
    depth_carved : (k + 1) x spacing for the deepest carved layer k; 0 where none is
    A face is carved when its opacity is below CARVED_BELOW.
    """
    first_open = deepest = None
    k = -1
    for k, op in enumerate(opacities):
        carved = op < CARVED_BELOW
        if first_open is None:
            first_open = np.full(op.shape, -1, dtype=np.int64)
            deepest = np.zeros(op.shape, dtype=np.int64)
        first_open[(first_open < 0) & ~carved] = k
        deepest[carved] = k + 1
    if first_open is None:
        raise ValueError("depths of no layer")
    first_open[first_open < 0] = k + 1  # every layer carved
    return first_open * spacing, deepest * spacing


def frame_maps(bake: Bake, t: float, rest: np.ndarray) -> dict[str, np.ndarray]:
    """Every map of frame t, float32, in grid order (row 0 = v = 0): (rows, cols, channels)."""
    g = bake.grid
    height = layer_heights(bake, 0, t) - rest
    normal = layer_normals(bake, 0, t)
    top = layer_opacity(bake, 0, t)
    d_open, d_carved = depths((top if k == 0 else layer_opacity(bake, k, t) for k in range(g.layers)),
                              g.spacing)
    # The bake stores opacity in steps of 1/255: the mask is snapped to them, so that a
    # value read between two equal samples is the stored one, 1 exactly where opaque.
    mask = np.rint(top * 255).astype(np.float32) / np.float32(255)
    if bake.version is not None and bake.version >= OUTLINE_VERSION:  # outline 'contour': moved edges
        xy = layer_xy(bake, 0, t)
        cells = np.stack([(xy[..., 0] - g.x0) / g.du, (xy[..., 1] - g.y0) / g.dv], axis=-1)
        jj, ii = np.mgrid[0:g.nv + 1, 0:g.nu + 1]
        # on the grid to float32's rounding of tile-local points: there exactly
        snap = np.abs(cells - np.stack([ii, jj], axis=-1)) < 1e-4
        cells = np.where(snap, np.stack([ii, jj], axis=-1), cells)
        mask = covered(cells, mask.astype(np.float64))
    maps = {"height": height, "normal": normal, "mask": mask,
            "depth_open": d_open, "depth_carved": d_carved}
    return {name: np.asarray(a, dtype=np.float32).reshape(a.shape[0], a.shape[1], -1)
            for name, a in maps.items()}


# --- metadata -------------------------------------------------------------------------------
def metadata(bake: Bake, name: str, frame: int) -> list[tuple[str, str, object]]:
    """(attribute, OIIO type, value) of one map's EXR header."""
    g = bake.grid
    mpu = bake.meters_per_unit or USD_FALLBACK_METERS_PER_UNIT
    frame_text = ("x = stage X, y = stage Y, up = stage Z" if bake.up == "Z"
                  else "x = stage X, y = -stage Z, up = stage Y")
    return [
        (f"{NS}:map", "string", name),
        (f"{NS}:registration", "string", REGISTRATION[name]),
        (f"{NS}:rowOrder", "string", ROW_ORDER),
        (f"{NS}:groundRect", "float[4]", (g.x0, g.y0, g.du * g.nu, g.dv * g.nv)),
        (f"{NS}:cellSize", "float[2]", (g.du, g.dv)),
        (f"{NS}:faces", "int[2]", (g.nu, g.nv)),
        (f"{NS}:metersPerUnit", "float", mpu),
        (f"{NS}:unit", "string", unit_names(mpu)[0]),
        (f"{NS}:upAxis", "string", bake.up),
        (f"{NS}:groundFrame", "string", frame_text),
        (f"{NS}:frame", "float", float(frame)),
        (f"{NS}:layerSpacing", "float", g.spacing),
        (f"{NS}:layerCount", "int", g.layers),
        (f"{NS}:valueUnit", "string", VALUE_UNIT[name]),
        (f"{NS}:bake", "string", Path(bake.path).name),
        ("oiio:ColorSpace", "string", COLOR_SPACE),
        ("PixelAspectRatio", "float", g.du / g.dv),
        ("Software", "string", f"usdlayer {__version__}"),
        ("ImageDescription", "string", f"{name} of @{Path(bake.path).name}@ at frame {frame}, "
                                       f"one pixel per {REGISTRATION[name]}, ground +y up"),
    ]


# --- writing --------------------------------------------------------------------------------
def write_exr(path: Path, pixels: np.ndarray, channels: tuple[str, ...],
              attributes: Iterable[tuple[str, str, object]]) -> None:
    """Write pixels : (rows, cols, channels) float32 as a float EXR at ``path``, atomically:
    under a temporary name in its folder, renamed when complete."""
    h, w, n = pixels.shape
    spec = oiio.ImageSpec(w, h, n, oiio.FLOAT)
    spec.channelnames = channels
    for name, typ, value in attributes:
        spec.attribute(name, oiio.TypeDesc(typ), value)
    with atomic_write(path) as tmp:  # (the temporary name keeps .exr: it picks the format)
        out = oiio.ImageOutput.create(tmp)
        if out is None or not out.open(tmp, spec):
            raise OSError(f"cannot write @{path}@: {oiio.geterror() if out is None else out.geterror()}")
        ok = out.write_image(np.ascontiguousarray(pixels, dtype=np.float32))
        err = out.geterror()
        ok = out.close() and ok
        if not ok:
            raise OSError(f"cannot write @{path}@: {err or out.geterror() or 'OpenImageIO failed'}")


def write_maps(baked: str, output: str, *, frames: tuple[float, float] | None = None,
               overwrite: bool = False, progress: ProgressFn | None = None) -> list[Path]:
    """Write every map of every frame of ``baked`` (or of ``frames``, A:B) into folder
    ``output``; return the files written, in order.

    Raises UsageError (nothing written) for a bad folder, a range outside the bake's, or
    files that exist without ``overwrite``; InputError when ``baked`` is no readable bake
    or a frame cannot be read (the files of earlier frames stay, complete).
    """
    out = check_folder(output)
    bake = open_bake(baked)
    todo = map_frames(bake, frames)  # refused before any warning: the error is the one line
    warn_if_unfinished(bake, f"; maps are written only for the frames it holds: {todo[0]}:{todo[-1]}"
                       if frames is None else "")
    paths = [[out / file_name(name, f) for name in MAPS] for f in todo]
    if not overwrite:
        existing = [p for row in paths for p in row if p.exists()]
        if existing:
            more = f" (and {len(existing) - 1} more)" if len(existing) > 1 else ""
            raise OutputExistsError(f"@{existing[0]}@{more}", them=True)
    out.mkdir(exist_ok=True)
    rest = rest_heights(bake)
    written: list[Path] = []
    if progress is not None:
        progress(0, len(todo), float(todo[0]))
    for done, (frame, row) in enumerate(zip(todo, paths), start=1):
        maps = frame_maps(bake, float(frame), rest)  # read it all before writing any of it
        for name, path in zip(MAPS, row):
            write_exr(path, maps[name][::-1], CHANNELS.get(name, GREY), metadata(bake, name, frame))
            written.append(path)
        if progress is not None:
            progress(done, len(todo), float(frame))
    return written
