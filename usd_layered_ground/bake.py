"""The bake loop: the one place where the USD side and the numpy core meet.

For each timecode: pose every collider (with sub-frame samples when it moves
fast), carve the faces it covers, apply the interaction rules, and hand the
dirty tiles to the writer.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .core import collision, rules
from .core.grid import Grid, face_centre_heights
from .core.state import GroundState
from .errors import BakeError, LayeredGroundError, UsageError
from .params import DEFAULT_RESOLUTION, Params, parse_length
from .usdio import scene as scene_io
from .usdio.writer import Writer, partial_path

OUTPUT_SUFFIXES = (".usda", ".usdc", ".usd")
#: Bytes per face per layer that a bake holds at its peak: the uint8 opacity,
#: plus the first frame's samples (float opacity, normals and points) before the
#: first save.
_BYTES_PER_FACE_LAYER = 1 + 4 + 12 + 12
#: Fraction of the machine's available memory a bake may plan to use.
MEMORY_FRACTION = 0.8


@dataclass
class BakeRequest:
    input: str
    output: str
    params: Params
    ground: str | None = None
    colliders: list[str] | None = None
    frames: tuple[float, float] | None = None
    overwrite: bool = False


@dataclass
class FrameReport:
    time: float
    carved: int  #: faces newly carved at this frame, all layers
    samples: dict[str, list[float]] = field(default_factory=dict)  #: collider -> sample times
    carved_volume: float = 0.0  #: volume carved at this frame, stage units^3
    displaced_volume: float = 0.0  #: volume above the rest surface after this frame (total)
    cases: dict[str, str] = field(default_factory=dict)  #: collider -> motion case


@dataclass
class BakeReport:
    output: str
    grid: Grid
    frames: list[FrameReport] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=lambda: {"collision": 0.0, "rules": 0.0,
                                                                "writing": 0.0})
    samples_written: int = 0
    colliders: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def carved_volume(self) -> float:
        """Total volume carved: carved faces x face area x layer spacing."""
        return sum(f.carved_volume for f in self.frames)

    @property
    def displaced_volume(self) -> float:
        """Volume above the rest surface at the last frame."""
        return self.frames[-1].displaced_volume if self.frames else 0.0


ProgressFn = Callable[[int, int, float], None]


def check_output(request: BakeRequest) -> None:
    """Refuse outputs that would damage the input or an existing file."""
    out = Path(request.output)
    if out.suffix.lower() not in OUTPUT_SUFFIXES:
        raise UsageError(f"output @{out}@ must end in {', '.join(OUTPUT_SUFFIXES)}")
    if os.path.exists(request.input) and os.path.abspath(out) == os.path.abspath(request.input) or (
            out.exists() and os.path.exists(request.input) and os.path.samefile(out, request.input)):
        raise UsageError(f"output @{out}@ is the input; a bake never overwrites its input")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"output folder @{parent}@ does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"output folder @{parent}@ is not writable")
    if out.exists() and not request.overwrite:
        raise UsageError(f"output @{out}@ exists; pass --overwrite to replace it")
    if out.is_dir():
        raise UsageError(f"output @{out}@ is a directory")


def make_grid(scene: scene_io.Scene, params: Params) -> Grid:
    x0, y0, x1, y1 = scene.ground.rect
    w, d = x1 - x0, y1 - y0
    mpu = scene.meters_per_unit
    cell = parse_length(params.cell, mpu, what="cell") if params.cell is not None else max(w, d) / DEFAULT_RESOLUTION
    spacing = parse_length(params.spacing, mpu, what="spacing") if params.spacing is not None else cell
    nu, nv = max(1, round(w / cell)), max(1, round(d / cell))
    return Grid(x0=x0, y0=y0, du=w / nu, dv=d / nv, nu=nu, nv=nv, layers=params.layers,
                spacing=spacing, tile=params.tile)


def memory_estimate(grid: Grid) -> int:
    faces = grid.nu * grid.nv
    verts = (grid.nu + 1) * (grid.nv + 1)
    return faces * grid.layers * _BYTES_PER_FACE_LAYER + verts * (8 * 3 + 12)


def available_memory() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(grid: Grid) -> None:
    need, have = memory_estimate(grid), int(available_memory() * MEMORY_FRACTION)
    if need > have:
        raise UsageError(
            f"a {grid.nu} x {grid.nv}-face, {grid.layers}-layer ground needs about "
            f"{need / 2**30:.1f} GiB, over the limit of {have / 2**30:.1f} GiB "
            f"({MEMORY_FRACTION:.0%} of available memory); use a larger --cell or fewer --layers")


class Baker:
    """Holds everything a bake needs once the input is read and checked."""

    def __init__(self, request: BakeRequest):
        """``request.params`` is a :class:`~usd_layered_ground.params.ParamSources`,
        merged with the ground prim's authored ``layeredGround:*`` attributes
        between its ``below`` and ``above`` sources, or a Params used as given
        (the stage's attributes are then not read), or None (the stage's
        attributes over the defaults)."""
        from .params import ParamSources, resolve, where
        from .usdio import parameters as param_io

        check_output(request)
        self.request = request
        stage = scene_io.open_stage(request.input)
        self.scene = scene_io.read_scene(stage, request.input, ground=request.ground)
        self.frames = scene_io.timecodes(stage, request.frames)
        # The ground prim must be known before its attributes can be read:
        # parameters merge here, after the scene, and are all validated before
        # anything is written.
        given = request.params if request.params is not None else ParamSources()
        if isinstance(given, Params):
            merged = given
        else:
            ground_prim = stage.GetPrimAtPath(self.scene.ground.path)
            merged = given.merge(param_io.read_ground_params(ground_prim))
        #: the merged parameters, auto values still auto (what ``usdlayer init`` authors)
        self.merged = merged
        scene_io.set_rest_surface(self.scene, merged.rest_surface, merged.rest_mesh,
                                  origin=where(merged.origin.get("rest_mesh", "default"), "rest_mesh"))
        if merged.rectangle is not None:
            self.scene.ground.rect = scene_io.rect_to_ground(self.scene, merged.rectangle)
        x0, y0, x1, y1 = self.scene.ground.rect
        #: the parameters used, auto values resolved: the output records these
        self.params = resolve(merged, size=(x1 - x0, y1 - y0),
                              meters_per_unit=self.scene.meters_per_unit,
                              rectangle=scene_io.rect_from_ground(self.scene, self.scene.ground.rect))
        self.grid = make_grid(self.scene, self.params)
        check_memory(self.grid)
        g = self.grid
        rest = scene_io.sample_rest_surface(self.scene.ground, g.vertex_x, g.vertex_y)
        self.state = GroundState(g, rest)
        self.face_heights = face_centre_heights(rest)
        lo = np.array([g.x0, g.y0, float(rest.min()) - (g.layers - 1) * g.spacing - 0.5 * g.spacing])
        hi = np.array([g.x0 + g.nu * g.du, g.y0 + g.nv * g.dv, float(rest.max()) + 0.5 * g.spacing])
        self.colliders = scene_io.find_colliders(self.scene, request.colliders, self.frames, (lo, hi))

    def run(self, progress: ProgressFn | None = None) -> BakeReport:
        g, state = self.grid, self.state
        report = BakeReport(self.request.output, g, colliders=[c.path for c in self.colliders])
        writer = Writer(self.request.output, self.scene, g, state, self.params, self.frames)
        prev: dict[str, collision.Posed] = {}
        rp = rules.RuleParams.from_params(self.params, g)
        locked = np.zeros((g.nv + 1, g.nu + 1), dtype=bool)
        displaced = 0.0
        cell_volume = g.face_area * g.spacing
        try:
            writer.begin()
            for fi, t in enumerate(self.frames):
                t0 = time.perf_counter()
                fr = FrameReport(t, 0)
                frames_rules = []
                for src in self.colliders:
                    cur = src.pose(t)
                    before = prev.get(src.path)
                    if before is not None:
                        n, capped = collision.substep_count(before, cur, g.cell, self.params.max_substeps)
                        if capped and f"substeps:{src.path}" not in report.warnings:
                            report.warnings.append(f"substeps:{src.path}")
                        t_prev = self.frames[fi - 1]
                        times = [t_prev + (t - t_prev) * s / n for s in range(1, n + 1)]
                        velocity = _centre(cur) - _centre(before)
                    else:
                        times = [t]
                        nxt = self.frames[fi + 1] if fi + 1 < len(self.frames) else None
                        # First frame: the next timecode minus this one.
                        velocity = (_centre(src.pose(nxt)) - _centre(cur)) if nxt is not None else np.zeros(3)
                    fr.samples[src.path] = times
                    cf = rules.ColliderFrame(cur, velocity)
                    for ts in times:
                        posed = cur if ts == t else src.pose(ts)
                        for hit in collision.collide(g, self.face_heights, posed):
                            fr.carved += state.carve(hit.layer, hit.window, hit.mask)
                            cf.hits.append(hit)
                    frames_rules.append(cf)
                    prev[src.path] = cur
                fr.carved_volume = fr.carved * cell_volume
                t1 = time.perf_counter()
                report.seconds["collision"] += t1 - t0
                st = rules.apply_rules(state, frames_rules, rp, locked,
                                       carved_total=report.carved_volume + fr.carved_volume,
                                       displaced_total=displaced)
                displaced += st.displaced_delta
                fr.displaced_volume = displaced
                fr.cases = st.cases
                t2 = time.perf_counter()
                report.seconds["rules"] += t2 - t1
                writer.write_frame(t, state.take_dirty(), first=fi == 0)
                if (fi + 1) % self.params.save_every == 0:
                    writer.checkpoint()
                report.seconds["writing"] += time.perf_counter() - t2
                report.frames.append(fr)
                if progress:
                    progress(fi + 1, len(self.frames), t)
            t3 = time.perf_counter()
            writer.finish()
            report.seconds["writing"] += time.perf_counter() - t3
        except BaseException:
            writer.abort()
            raise
        report.samples_written = writer.samples_written
        return report


def _centre(posed: collision.Posed) -> np.ndarray:
    """The collider's reference point: the centre of its ground-frame bound."""
    lo, hi = posed.ground_bounds
    return 0.5 * (lo + hi)


def bake(request: BakeRequest, progress: ProgressFn | None = None) -> BakeReport:
    """Bake ``request.input`` into ``request.output``; see :class:`Baker`."""
    return Baker(request).run(progress)
