"""``usdlayer info``: summarize a bake.

Reads only the bake's root layer (the sublayered input is not composed, so a
bake whose input has moved still summarizes): layers, tiles, grid, frames,
faces carved per frame, time samples and file size.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import RenamedWarning
from ..output.partial import unfinished
from ..usd.contract import open_bake
from ..words import count
from . import summary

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
    tile_size: int
    grid_nu: int
    grid_nv: int
    cell_size: tuple[float, float]  #: (du, dv): the faces' size along x and y, stage units
    faces: int  #: faces of all tiles of all layers, counted from faceVertexCounts
    spacing: float | None  #: the authored layer spacing
    first_frame: float
    last_frame: float
    frames: np.ndarray = field(repr=False)  #: (F,) float64 — the integer frames in the range
    carved: np.ndarray = field(repr=False)
    time_samples: int = 0
    up_axis: str = "Y"
    meters_per_unit: float | None = None
    contract_version: int | None = None
    tool_version: str | None = None
    ground_prim: str | None = None
    holes: str = "opacity"  #: the hole form (contract v3, ``--holes``)
    #: (row, col, frame, factor) of each refined top-layer tile (contract v6, ``refine``)
    refined: list = field(default_factory=list)
    #: (tiles reached, cover blocks, cover form) of a sparse bake (contract v7), else None
    cover: tuple | None = None
    #: a partial file a stopped bake left: the line saying so (None for a finished bake)
    unfinished: str | None = None
    #: (F,) float64 — every frame of the bake's range (``frames``: those it holds)
    all_frames: np.ndarray | None = field(default=None, repr=False)
    #: the art direction it used, one phrase each (contract v8: :func:`.summary.art_direction`)
    art: list = field(default_factory=list)
    #: outline 'contour' (contract v9): the lower-layer tiles with points samples; None for 'cells'
    outlined_lower: int | None = None

    @property
    def cell(self) -> tuple[float, float]:
        """Deprecated: :attr:`cell_size` (docs/names.md)."""
        warnings.warn("BakeInfo.cell is renamed cell_size", RenamedWarning, stacklevel=2)
        return self.cell_size

    @property
    def tiles(self) -> int:
        return self.layers * self.tile_rows * self.tile_cols


def bake_info(path: str | os.PathLike) -> BakeInfo:
    """Read the summary of a bake. Raises InputError if it cannot be opened
    or is no bake (see :func:`usd_layered_ground.usd.contract.open_bake`)."""
    b = open_bake(path)
    g = b.grid
    first, last = b.frame_range
    frames = every = np.arange(np.ceil(first), np.floor(last) + 1, dtype=np.float64)  # (F,)
    stopped = unfinished(b)
    if stopped is not None:  # a partial file holds frames up to its last checkpoint
        frames = every[every <= stopped[0]] if stopped[0] is not None else every[:0]
    spacing = b.param("layerSpacing")
    return BakeInfo(
        path=b.path, file_format=summary.file_format(b), file_bytes=os.path.getsize(b.path),
        layers=b.layers, tile_rows=g.tiles_v, tile_cols=g.tiles_u, tile_size=g.tile,
        grid_nu=g.nu, grid_nv=g.nv, cell_size=(g.du, g.dv), faces=summary.face_count(b),
        spacing=None if spacing is None else float(spacing),
        first_frame=first, last_frame=last, frames=frames, carved=summary.carved_per_frame(b, frames),
        time_samples=summary.time_sample_count(b),
        up_axis=b.up,
        meters_per_unit=b.meters_per_unit, contract_version=b.version, tool_version=b.tool_version,
        ground_prim=b.ground_prim, holes=b.holes, refined=summary.refined_tiles(b), cover=summary.cover_summary(b),
        unfinished=stopped[1] if stopped else None, all_frames=every, art=summary.art_direction(b),
        outlined_lower=summary.outlined_lower_tiles(b))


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
    if b.art:  # contract v8
        lines.append("art direction: " + "; ".join(b.art))
    if b.holes == "both":
        lines.append("holes: both forms, in the variant set 'holes' (topology selected, opacity)")
    else:
        lines.append(f"holes: {b.holes}" + (" (carved faces left out of the topology)"
                                             if b.holes == "topology" else " (displayOpacity 0 and holeIndices)"))
    if b.outlined_lower is not None:  # contract v9
        lines.append(f"outline: contour (hole edges on the colliders' contours), "
                     f"{count(b.outlined_lower, 'lower-layer tile')} with points samples")
    spacing = f", {b.spacing:g} apart" if b.spacing is not None else ""
    lines.append(f"layers: {b.layers}{spacing}")
    lines.append(f"tiles: {b.tile_rows} x {b.tile_cols} per layer (rows x cols) of up to "
                 f"{b.tile_size} x {b.tile_size} faces, {b.tiles} in all")
    if b.cover is not None:  # contract v7
        reached, blocks, form = b.cover
        rest = b.tile_rows * b.tile_cols - reached
        how = "a quad a tile" if form == "coarse" else "every face"
        lines.append(f"layout: sparse, {reached} of {b.tile_rows * b.tile_cols} tiles reached; the other {rest} "
                     f"under the rest cover, {count(blocks, 'block')} a layer ({form}: {how})")
    lines.append(f"grid: {b.grid_nu} x {b.grid_nv} faces of {b.cell_size[0]:.4g} x {b.cell_size[1]:.4g} "
                 f"({b.grid_nu * b.grid_nv} per layer, {b.faces} in all tiles)")
    n = b.frames.size
    if b.unfinished:
        held = f"{b.frames[0]:g}:{b.frames[-1]:g}" if n else "none"
        lines.insert(1, f"UNFINISHED: {b.unfinished}")
        lines.append(f"frames: {held} held ({count(n, 'frame')}) of the bake's "
                     f"{b.first_frame:g}:{b.last_frame:g} ({count(b.all_frames.size, 'frame')})")
    else:
        lines.append(f"frames: {b.first_frame:g}:{b.last_frame:g} ({count(n, 'frame')})")
    lines.append(f"time samples: {b.time_samples}")
    if b.refined:  # contract v6
        first = min(t for _, _, t, _ in b.refined)
        factors = "/".join(f"{f}x" for f in sorted({f for *_, f in b.refined}))
        lines.append(f"refined: {count(len(b.refined), 'top-layer tile')} ({factors} finer "
                     f"faces along each side), the first from frame {first:g}; faces carved below count "
                     f"carving-grid faces")
    final = int(b.carved[-1]) if n else 0
    share = f", {100 * final / b.faces:.2f}% of all faces" if b.faces else ""
    end = f"at frame {b.frames[-1]:g}, the last held" if b.unfinished and n else "at the end"
    lines.append(f"faces open: {final} {end}{share}; at each frame (carved and not refilled or "
                 f"settled back, all layers):")
    lines.extend(carved_table(b.frames, b.carved))
    return "\n".join(lines)
