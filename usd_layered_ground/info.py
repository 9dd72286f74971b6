"""``usdlayer info``: summarize a bake.

Reads only the bake's root layer (the sublayered input is not composed, so a
bake whose input has moved still summarizes): layers, tiles, grid, frames,
faces carved per frame, time samples and file size.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf

from .diff import open_root_layer
from .errors import InputError
from .usdio import tokens

_TILE_RE = re.compile(r"^Tile_(\d+)_(\d+)$")
_LAYER_RE = re.compile(r"^Layer_(\d+)$")
#: Frames per row of the carved-faces table.
_PER_ROW = 10


@dataclass
class BakeInfo:
    """What :func:`bake_info` reads from a bake.

    carved : (F,) int64 — total ``len(holeIndices)`` over every tile of every
        layer at each integer frame of ``frames``, i.e. the faces carved so far.
    """

    path: str
    file_format: str
    file_bytes: int
    layers: int
    tile_rows: int
    tile_cols: int
    tile_size: int | None
    grid_nu: int | None
    grid_nv: int | None
    cell: tuple[float, float] | None
    faces: int  #: faces of all tiles of all layers, counted from faceVertexCounts
    spacing: float | None
    first_frame: float
    last_frame: float
    frames: np.ndarray = field(repr=False)  #: (F,) float64 — the integer frames in the range
    carved: np.ndarray = field(repr=False)
    time_samples: int = 0
    up_axis: str = ""
    meters_per_unit: float | None = None
    contract_version: int | None = None
    tool_version: str | None = None
    ground_prim: str | None = None

    @property
    def tiles(self) -> int:
        return self.layers * self.tile_rows * self.tile_cols


def _count_time_samples(layer: Sdf.Layer, prim: Sdf.PrimSpec) -> int:
    n = 0
    for p in prim.properties:
        n += layer.GetNumTimeSamplesForPath(p.path)
    for child in prim.nameChildren:
        n += _count_time_samples(layer, child)
    return n


def _holes_at(layer: Sdf.Layer, spec: Sdf.AttributeSpec, frames: np.ndarray) -> np.ndarray:
    """(F,) int64 — len(holeIndices) of one tile at each frame, held as USD
    holds int arrays: the last sample at or before the frame, the first sample
    before it, the default when there are no samples."""
    times = layer.ListTimeSamplesForPath(spec.path)
    if not times:
        default = spec.default if spec.HasInfo("default") else None
        return np.full(frames.shape, 0 if default is None else len(default), np.int64)
    lengths = np.array([len(layer.QueryTimeSample(spec.path, t)) for t in times], np.int64)
    i = np.searchsorted(np.asarray(times), frames, side="right") - 1
    return lengths[np.clip(i, 0, None)]


def bake_info(path: str | os.PathLike) -> BakeInfo:
    """Read the summary of a bake. Raises InputError if it cannot be opened
    or holds no layered ground."""
    path = os.fspath(path)
    layer = open_root_layer(path)
    ground = layer.GetPrimAtPath(tokens.GROUND_PATH)
    if ground is None:
        raise InputError(f"@{path}@ has no <{tokens.GROUND_PATH}> prim; is it a usdlayer bake?")
    data = ground.GetInfo("customData") if ground.HasInfo("customData") else {}
    ours = data.get(tokens.CUSTOM_DATA_KEY, {})
    grid = ours.get("grid", {})

    layer_specs = sorted((int(m.group(1)), c) for c in ground.nameChildren
                         if (m := _LAYER_RE.match(c.name)))
    rows: set[int] = set()
    cols: set[int] = set()
    faces = 0
    rest = ground.nameChildren.get(tokens.REST_NAME)
    # Contract v2 holds every tile once, in the rest class; v1 in every layer.
    if rest is not None:
        holders, per_tile = [rest], len(layer_specs)
    else:
        holders, per_tile = [spec for _, spec in layer_specs], 1
    for holder in holders:
        for tile in holder.nameChildren:
            m = _TILE_RE.match(tile.name)
            if not m:
                continue
            rows.add(int(m.group(1)))
            cols.add(int(m.group(2)))
            counts = tile.attributes.get("faceVertexCounts")
            if counts is not None and counts.HasInfo("default"):
                faces += len(counts.default) * per_tile
    # Tiles at rest have no spec in their layer, and no holes.
    hole_specs: list[Sdf.AttributeSpec] = []
    for _, spec in layer_specs:
        for tile in spec.nameChildren:
            holes = tile.attributes.get(tokens.HOLES) if _TILE_RE.match(tile.name) else None
            if holes is not None:
                hole_specs.append(holes)
    if not layer_specs or not rows:
        raise InputError(f"@{path}@ has no tile meshes under <{tokens.GROUND_PATH}>; is it a usdlayer bake?")

    root = layer.pseudoRoot
    frame_range = ours.get("frameRange")
    if frame_range is not None:
        first, last = float(frame_range[0]), float(frame_range[1])
    else:
        first, last = layer.startTimeCode, layer.endTimeCode
    frames = np.arange(np.ceil(first), np.floor(last) + 1, dtype=np.float64)  # (F,)
    carved = np.zeros(frames.shape, np.int64)
    for spec in hole_specs:
        carved += _holes_at(layer, spec, frames)

    def param(name: str):
        a = ground.attributes.get(f"{tokens.NAMESPACE}:{name}")
        return a.default if a is not None and a.HasInfo("default") else None

    spacing = param("layerSpacing")
    du, dv = grid.get("du"), grid.get("dv")
    return BakeInfo(
        path=path, file_format=layer.GetFileFormat().formatId, file_bytes=os.path.getsize(path),
        layers=len(layer_specs), tile_rows=len(rows), tile_cols=len(cols), tile_size=grid.get("tile"),
        grid_nu=grid.get("nu"), grid_nv=grid.get("nv"),
        cell=(float(du), float(dv)) if du is not None and dv is not None else None,
        faces=faces, spacing=None if spacing is None else float(spacing),
        first_frame=first, last_frame=last, frames=frames, carved=carved,
        time_samples=_count_time_samples(layer, root),
        up_axis=str(root.GetInfo("upAxis")) if root.HasInfo("upAxis") else "",
        meters_per_unit=float(root.GetInfo("metersPerUnit")) if root.HasInfo("metersPerUnit") else None,
        contract_version=ours.get("contractVersion"), tool_version=ours.get("toolVersion"),
        ground_prim=ours.get("groundPrim"))


def carved_table(frames: np.ndarray, carved: np.ndarray, *, per_row: int = _PER_ROW) -> list[str]:
    """Rows of ``per_row`` counts, each row headed by its first frame.

    frames : (F,) float — frames; carved : (F,) int — count at each frame.
    """
    if frames.size == 0:
        return ["  (no frames)"]
    head = max(len(f"{f:g}") for f in frames)
    width = max(len(str(int(c))) for c in carved)
    lines = []
    for i in range(0, frames.size, per_row):
        cells = " ".join(f"{int(c):>{width}}" for c in carved[i:i + per_row])
        lines.append(f"  {frames[i]:>{head}g}: {cells}")
    return lines


def info_text(path: str | os.PathLike) -> str:
    """A few lines describing the bake at ``path`` (see :func:`bake_info`)."""
    b = bake_info(path)
    mib = b.file_bytes / 2**20
    lines = [f"@{b.path}@: {b.file_format}, {b.file_bytes} bytes ({mib:.2f} MiB)"]
    about = []
    if b.contract_version is not None:
        about.append(f"contract v{b.contract_version}")
    if b.tool_version:
        about.append(f"usdlayer {b.tool_version}")
    if b.up_axis:
        about.append(f"up axis {b.up_axis}")
    if b.meters_per_unit is not None:
        about.append(f"{b.meters_per_unit:g} m per unit")
    if b.ground_prim:
        about.append(f"ground <{b.ground_prim}>")
    if about:
        lines.append("  " + ", ".join(about))
    spacing = f", {b.spacing:g} apart" if b.spacing is not None else ""
    lines.append(f"layers: {b.layers}{spacing}")
    size = f" of up to {b.tile_size} x {b.tile_size} faces" if b.tile_size else ""
    lines.append(f"tiles: {b.tile_rows} x {b.tile_cols} per layer (rows x cols){size}, {b.tiles} in all")
    if b.grid_nu is not None and b.grid_nv is not None:
        cell = f" of {b.cell[0]:.4g} x {b.cell[1]:.4g}" if b.cell else ""
        per_layer = b.grid_nu * b.grid_nv
        lines.append(f"grid: {b.grid_nu} x {b.grid_nv} faces{cell} ({per_layer} per layer, "
                     f"{b.faces} in all tiles)")
    else:
        lines.append(f"grid: {b.faces} faces in all tiles")
    n = b.frames.size
    lines.append(f"frames: {b.first_frame:g}:{b.last_frame:g} ({n} frame{'s' if n != 1 else ''})")
    lines.append(f"time samples: {b.time_samples}")
    final = int(b.carved[-1]) if n else 0
    share = f", {100 * final / b.faces:.2f}% of all faces" if b.faces else ""
    lines.append(f"faces carved: {final} at the end{share}; by frame (holes in all tiles):")
    lines.extend(carved_table(b.frames, b.carved))
    return "\n".join(lines)
