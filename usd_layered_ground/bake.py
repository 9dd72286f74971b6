"""The bake loop: the one place where the USD side and the numpy core meet.

For each timecode: pose every collider (with sub-frame samples when it moves
fast), carve the faces it covers, apply the interaction rules, and hand the
dirty tiles to the writer.

Faults. A bake holds OUT's lock file (OUT's name + ``.lock``) while it runs,
so a second bake to the same OUT refuses. It writes the partial file beside
OUT and saves it, with a resume record, every ``save_every`` frames, or sooner
once ``save_mib`` MiB of samples are unsaved. A stop
request (the CLI turns SIGINT and SIGTERM into one) ends the bake after the
current frame with a checkpoint; ``--resume`` continues from the last
checkpoint and gives the same file as a bake that was never interrupted. A
write error keeps the partial file when it still reads back whole at its last
checkpoint; an error in the input removes it.
"""

from __future__ import annotations

import datetime
import errno
import fcntl
import hashlib
import io
import json
import os
import pickle
import signal
import socket
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Iterator, Sequence
from typing import Callable

import numpy as np

from . import CONTRACT_VERSION, __version__
from .core import collision, rules
from .core.grid import Grid, face_centre_heights
from .core.state import POINTS, GroundState
from .errors import (ColliderFrameError, Interrupted, OutputLockedError, ResumeError, UsageError,
                     WriteError)
from .params import DEFAULT_RESOLUTION, Params, parse_length
from .usdio import scene as scene_io
from .usdio.writer import RESUME_FORMAT, Writer, lock_path, read_record

OUTPUT_SUFFIXES = (".usda", ".usdc", ".usd")
#: Bytes per face per layer that a bake holds at its peak: the uint8 opacity,
#: and the float32 normals of a tile once its normals differ from rest (at
#: worst, every tile of every layer: a collider that sweeps the whole stack).
_BYTES_PER_FACE_LAYER = 1 + 12
#: Bytes per top-layer vertex: rest and displacement (float64), rest normals
#: (float32 x 3), the rim lock, the float64 gradients and stack that computing
#: the rest normals holds for a moment, and the rest class's points, UVs and
#: normals before the first save.
_BYTES_PER_VERTEX = 8 + 8 + 12 + 1 + 8 * 6 + 12 + 8 + 12
#: Bytes per tile mesh: the specs of its rest-class prim and attributes, and
#: of the overs a layer gets where it changes (measured: about 7 KiB each
#: with usd-core 26.11), per layer at worst.
_BYTES_PER_TILE_LAYER = 8 * 2**10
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
    resume: bool = False  #: continue the partial file from its last checkpoint
    skip_bad_frames: bool = False  #: ignore a collider at frames where its data is unusable


@dataclass
class FrameReport:
    time: float
    carved: int  #: faces newly carved at this frame, all layers
    samples: dict[str, list[float]] = field(default_factory=dict)  #: collider -> sample times
    carved_volume: float = 0.0  #: volume carved at this frame, stage units^3
    displaced_volume: float = 0.0  #: volume above the rest surface after this frame (total)
    cases: dict[str, str] = field(default_factory=dict)  #: collider -> motion case


class _PReader(io.RawIOBase):
    """Reads ``fd`` from offset 0 up to ``end`` with pread: its own position,
    independent of the descriptor's, so an append never disturbs it."""

    def __init__(self, fd: int, end: int):
        self._fd, self._end, self._pos = fd, end, 0

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        n = min(len(b), self._end - self._pos)
        if n <= 0:
            return 0
        data = os.pread(self._fd, n, self._pos)
        b[:len(data)] = data
        self._pos += len(data)
        return len(data)


class FrameLog(Sequence):
    """The per-frame reports of a bake, spooled to an anonymous temporary file.

    A long bake keeps nothing in RAM that grows with its frame count: each
    report is pickled to the spool as it is appended, and read back when the
    log is iterated or indexed. The totals and the last report stay at hand.
    """

    def __init__(self, reports=()) -> None:
        self._spool = None
        self._end = 0  #: bytes spooled
        self._n = 0
        self._last: FrameReport | None = None
        self.carved_faces = 0
        self.carved_volume = 0.0
        for fr in reports:
            self.append(fr)

    def append(self, fr: FrameReport) -> None:
        if self._spool is None:
            self._spool = tempfile.TemporaryFile()
        data = memoryview(pickle.dumps(fr, protocol=pickle.HIGHEST_PROTOCOL))
        while data:  # at the end, whatever a reader is doing
            n = os.pwrite(self._spool.fileno(), data, self._end)
            data, self._end = data[n:], self._end + n
        self._n += 1
        self._last = fr
        self.carved_faces += fr.carved
        self.carved_volume += fr.carved_volume

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[FrameReport]:
        """The reports appended so far (an append during iteration is not seen)."""
        if not self._n:
            return
        n, end, fd = self._n, self._end, self._spool.fileno()
        reader = io.BufferedReader(_PReader(fd, end), buffer_size=1 << 16)
        for _ in range(n):
            yield pickle.load(reader)

    # Pickled (to another process, or by deepcopy) as the reports themselves.
    def __reduce__(self):
        return (FrameLog, (list(self),))

    def __getitem__(self, i):
        """Index or slice; O(n), read back from the spool (the last report is at hand)."""
        if isinstance(i, slice):
            return list(self)[i]
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError("frame report index out of range")
        if i == self._n - 1:
            return self._last
        for n, fr in enumerate(self):
            if n == i:
                return fr

    def __eq__(self, other) -> bool:
        return list(self) == list(other) if isinstance(other, (list, tuple, FrameLog)) else NotImplemented

    def __repr__(self) -> str:
        return f"FrameLog({self._n} frames)"


@dataclass
class BakeReport:
    output: str
    grid: Grid
    frames: FrameLog = field(default_factory=FrameLog)
    seconds: dict[str, float] = field(default_factory=lambda: {"collision": 0.0, "rules": 0.0,
                                                                "writing": 0.0})
    samples_written: int = 0
    colliders: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    #: index of the first frame this run baked (0, or where --resume continued)
    resumed_at: int = 0
    #: the stage's metersPerUnit: lengths are in stage units, volumes in stage units cubed
    meters_per_unit: float = 1.0

    @property
    def carved_volume(self) -> float:
        """Total volume carved: carved faces x face area x layer spacing."""
        return self.frames.carved_volume

    @property
    def carved_faces(self) -> int:
        """Faces carved by this run, all layers."""
        return self.frames.carved_faces

    @property
    def displaced_volume(self) -> float:
        """Volume above the rest surface at the last frame."""
        return self.frames[-1].displaced_volume if self.frames else 0.0


ProgressFn = Callable[[int, int, float], None]


def check_output(request: BakeRequest, *, probe_lock: bool = True) -> None:
    """Refuse outputs that would damage the input or an existing file, or that
    another bake is writing (``probe_lock``)."""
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
    if probe_lock:
        OutputLock(out).probe()


def make_grid(scene: scene_io.Scene, params: Params) -> Grid:
    x0, y0, x1, y1 = scene.ground.rect
    w, d = x1 - x0, y1 - y0
    mpu = scene.meters_per_unit
    cell = parse_length(params.cell, mpu, what="cell") if params.cell is not None else max(w, d) / DEFAULT_RESOLUTION
    spacing = parse_length(params.spacing, mpu, what="spacing") if params.spacing is not None else cell
    nu, nv = max(1, round(w / cell)), max(1, round(d / cell))
    return Grid(x0=x0, y0=y0, du=w / nu, dv=d / nv, nu=nu, nv=nv, layers=params.layers,
                spacing=spacing, tile=params.tile)


def memory_estimate(grid: Grid, save_mib: float = 96) -> int:
    """Bytes a bake of this grid holds at its peak (see the constants above),
    with up to ``save_mib`` MiB of samples authored between two saves."""
    faces = grid.nu * grid.nv
    verts = (grid.nu + 1) * (grid.nv + 1)
    return (faces * grid.layers * _BYTES_PER_FACE_LAYER + verts * _BYTES_PER_VERTEX + faces * 8
            + grid.tiles_u * grid.tiles_v * grid.layers * _BYTES_PER_TILE_LAYER + int(save_mib * 2**20))


def available_memory() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(grid: Grid, save_mib: float = 96) -> None:
    need, have = memory_estimate(grid, save_mib), int(available_memory() * MEMORY_FRACTION)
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
        check_memory(self.grid, self.params.save_mib)
        g = self.grid
        rest = scene_io.sample_rest_surface(self.scene.ground, g.vertex_x, g.vertex_y)
        self.state = GroundState(g, rest)
        self.face_heights = face_centre_heights(rest)
        lo = np.array([g.x0, g.y0, float(rest.min()) - (g.layers - 1) * g.spacing - 0.5 * g.spacing])
        hi = np.array([g.x0 + g.nu * g.du, g.y0 + g.nv * g.dv, float(rest.max()) + 0.5 * g.spacing])
        self.colliders = scene_io.find_colliders(self.scene, request.colliders, self.frames, (lo, hi))

    # ------------------------------------------------------------------
    # Stopping

    @property
    def running(self) -> bool:
        """True while :meth:`run` is between taking and releasing OUT's lock."""
        return self._running

    def request_stop(self, signum: int = signal.SIGTERM) -> None:
        """Ask a running bake to stop after its current frame, saving a checkpoint.

        Safe to call from a signal handler. :meth:`run` then raises
        :class:`Interrupted` (exit code 128 + ``signum``).
        """
        self._stop = signum

    @property
    def stop_requested(self) -> int | None:
        """The signal number of a pending stop request, or None."""
        return self._stop

    _running = False
    _stop: int | None = None

    # ------------------------------------------------------------------
    def run(self, progress: ProgressFn | None = None) -> BakeReport:
        """Bake every frame into the partial file, then move it onto OUT.

        With ``request.resume``, continue the partial file from its last
        checkpoint instead (or from the first frame, with a warning, when there
        is none).
        """
        lock = OutputLock(self.request.output)
        self._running = True
        try:
            lock.acquire()
            try:
                check_output(self.request, probe_lock=False)  # OUT may have appeared meanwhile
                return self._run_locked(progress)
            finally:
                lock.release()
        finally:
            self._running = False

    def _run_locked(self, progress: ProgressFn | None) -> BakeReport:
        g, state = self.grid, self.state
        report = BakeReport(self.request.output, g, colliders=[c.path for c in self.colliders],
                            meters_per_unit=self.scene.meters_per_unit)
        writer = Writer(self.request.output, self.scene, g, state, self.params, self.frames)
        run = _RunState(locked=np.zeros((g.nv + 1, g.nu + 1), dtype=bool))
        rp = rules.RuleParams.from_params(self.params, g)
        cell_volume = g.face_area * g.spacing
        settings = self._settings()
        fingerprint = input_fingerprint(self.scene.stage)
        resume = self.request.resume and self._resumable(writer.partial)
        if not resume:
            self._warn_replacing(writer.partial)
        try:
            if resume:
                self._resume(writer, run, report, settings, fingerprint)
            else:
                writer.begin()
            report.resumed_at = run.next
            for fi in range(run.next, len(self.frames)):
                if self._stop is not None:  # a stop request: save what is done, then stop
                    if run.next > run.saved:
                        self._checkpoint(writer, run, report, settings, fingerprint)
                    raise Interrupted("", signum=self._stop)
                t = self.frames[fi]
                t0 = time.perf_counter()
                fr = FrameReport(t, 0)
                frames_rules = []
                for src in self.colliders:
                    try:
                        cf, poses = self._pose_collider(src, fi, run, report)
                    except ColliderFrameError as exc:
                        if not self.request.skip_bad_frames:
                            raise
                        self._skip(run, src, t, exc)
                        continue
                    fr.samples[src.path] = [ts for ts, _ in poses]
                    for _, posed in poses:
                        hits = collision.collide(g, self.face_heights, posed)
                        if hits:  # consecutive layers over one window: carved as one stack
                            fr.carved += state.carve_stack(hits[0].stack_start, hits[0].window, hits[0].stack)
                            cf.hits.extend(hits)
                    if cf.hits:
                        run.touched.add(src.path)
                    frames_rules.append(cf)
                    run.prev[src.path] = cf.posed
                fr.carved_volume = fr.carved * cell_volume
                t1 = time.perf_counter()
                report.seconds["collision"] += t1 - t0
                st = rules.apply_rules(state, frames_rules, rp, run.locked,
                                       carved_total=run.carved_volume + fr.carved_volume,
                                       displaced_total=run.displaced)
                run.carved_volume += fr.carved_volume
                run.carved_faces += fr.carved
                run.displaced += st.displaced_delta
                fr.displaced_volume = run.displaced
                fr.cases = st.cases
                t2 = time.perf_counter()
                report.seconds["rules"] += t2 - t1
                dirty = state.take_dirty()
                run.displaced_tiles.update((r, c) for (k, r, c), what in dirty.items()
                                           if k == 0 and POINTS in what)
                writer.write_frame(t, dirty)
                run.next = fi + 1
                if (run.next - run.saved >= self.params.save_every
                        or writer.unsaved_bytes >= self.params.save_mib * 2 ** 20):
                    self._checkpoint(writer, run, report, settings, fingerprint)
                report.seconds["writing"] += time.perf_counter() - t2
                report.frames.append(fr)
                if progress:
                    progress(fi + 1, len(self.frames), t)
            t3 = time.perf_counter()
            writer.finish()
            report.seconds["writing"] += time.perf_counter() - t3
        except BaseException as exc:
            raise self._fail(writer, exc) from None
        report.samples_written = writer.samples_written
        report.warnings = run.warnings(report.warnings)
        self._warn_at_end(run)
        return report

    # ------------------------------------------------------------------
    def _pose_collider(self, src: scene_io.ColliderSource, fi: int, run: "_RunState",
                       report: BakeReport) -> tuple[rules.ColliderFrame, list]:
        """The collider at frame ``fi`` and at its sub-steps since the last frame.

        Every pose is taken before anything is carved, so a collider whose data
        is bad at some sub-step leaves the state untouched (--skip-bad-frames).
        """
        g, t = self.grid, self.frames[fi]
        cur = src.pose(t)
        before = run.prev.get(src.path)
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
            velocity = np.zeros(3)
            if nxt is not None:
                # First frame: the next timecode minus this one.
                try:
                    velocity = _centre(src.pose(nxt)) - _centre(cur)
                except ColliderFrameError:
                    if not self.request.skip_bad_frames:
                        raise
        poses = [(ts, cur if ts == t else src.pose(ts)) for ts in times]
        return rules.ColliderFrame(cur, velocity), poses

    def _skip(self, run: "_RunState", src: scene_io.ColliderSource, t: float,
              exc: ColliderFrameError) -> None:
        # The collider starts afresh at its next good frame: no velocity or
        # sub-steps across the bad ones.
        run.prev.pop(src.path, None)
        got = run.skipped.get(src.path)
        if got is None:
            run.skipped[src.path] = [1, t, t]
            warnings.warn(f"{exc}; collider <{src.path}> is ignored at that frame "
                          f"(--skip-bad-frames), and at any other bad one", stacklevel=2)
        else:
            got[0] += 1
            got[2] = t

    def _warn_at_end(self, run: "_RunState") -> None:
        for path, (count, first, last) in sorted(run.skipped.items()):
            if count > 1:
                warnings.warn(f"collider <{path}> was ignored at {count} frames, from time {first:g} "
                              f"to {last:g}, where its data is not usable (--skip-bad-frames)",
                              stacklevel=2)
        span = f"{self.frames[0]:g}:{self.frames[-1]:g}"
        for src in self.colliders:
            if src.path not in run.touched:
                warnings.warn(f"collider <{src.path}> never touched the ground <{self.scene.ground.path}> "
                              f"over frames {span}; it leaves the ground untouched", stacklevel=2)

    # ------------------------------------------------------------------
    # Checkpoints and resume

    def _settings(self) -> dict:
        """Everything a resumed bake must share with the bake that began the
        partial file, as JSON values."""
        g = self.grid
        values = self.params.values()
        values["cell"], values["spacing"] = g.cell, g.spacing  # as the writer authors them
        out = {"params": values,
               "grid": {"x0": g.x0, "y0": g.y0, "du": g.du, "dv": g.dv, "nu": g.nu, "nv": g.nv,
                        "layers": g.layers, "spacing": g.spacing, "tile": g.tile},
               "ground": self.scene.ground.path, "colliders": [c.path for c in self.colliders],
               "frames": [self.frames[0], self.frames[-1]],
               "skip_bad_frames": self.request.skip_bad_frames,
               "output_format": Path(self.request.output).suffix.lower(),
               "tool_version": __version__, "contract_version": CONTRACT_VERSION}
        return json.loads(json.dumps(out))

    def _checkpoint(self, writer: Writer, run: "_RunState", report: BakeReport, settings: dict,
                    fingerprint: str) -> None:
        g = self.grid
        disp = {}
        for r, c in run.displaced_tiles:
            j0, j1, i0, i1 = g.tile_faces(r, c)
            disp[(r, c)] = self.state.displacement[j0:j1 + 1, i0:i1 + 1]
        locked = {}
        changed = np.argwhere(run.locked != run.locked_saved)  # one pass per checkpoint, not per frame
        if len(changed):
            t = g.tile
            vj, vi = changed[:, 0], changed[:, 1]
            tiles = set()
            for rr in (np.clip((vj - 1) // t, 0, g.tiles_v - 1), np.clip(vj // t, 0, g.tiles_v - 1)):
                for cc in (np.clip((vi - 1) // t, 0, g.tiles_u - 1), np.clip(vi // t, 0, g.tiles_u - 1)):
                    tiles.update(zip(rr.tolist(), cc.tolist()))
            for r, c in tiles:
                j0, j1, i0, i1 = g.tile_faces(r, c)
                locked[(r, c)] = run.locked[j0:j1 + 1, i0:i1 + 1]
        record = {"next": run.next, "last_frame": self.frames[run.next - 1], "fingerprint": fingerprint,
                  "settings": settings, "displaced": run.displaced, "carved_volume": run.carved_volume,
                  "carved_faces": run.carved_faces, "prev": sorted(run.prev), "touched": sorted(run.touched),
                  "skipped": run.skipped, "warnings": report.warnings,
                  "samples_written": writer.samples_written}
        writer.checkpoint(record, displacement=disp, locked=locked)
        run.displaced_tiles.clear()
        run.locked_saved[changed[:, 0], changed[:, 1]] = run.locked[changed[:, 0], changed[:, 1]]
        run.saved = run.next

    def _resumable(self, partial: Path) -> bool:
        """Whether --resume has something to continue; warns when it has not."""
        if os.path.islink(partial):
            raise ResumeError(f"the partial bake @{partial}@ is a symbolic link; a bake never "
                              f"follows one (remove it, or bake again without --resume)")
        if not os.path.lexists(partial):
            warnings.warn(f"--resume: there is no partial bake @{partial}@ to continue; "
                          f"baking from the first frame", stacklevel=2)
            return False
        if read_record(partial) is None:
            warnings.warn(f"--resume: the partial bake @{partial}@ holds no complete frame yet; "
                          f"baking from the first frame", stacklevel=2)
            return False
        return True

    def _warn_replacing(self, partial: Path) -> None:
        if os.path.isfile(partial) and not os.path.islink(partial):
            try:
                record = read_record(partial)
            except ResumeError:
                return
            if record is not None:
                warnings.warn(f"replacing the partial bake @{partial}@, which holds frames up to "
                              f"{record.get('last_frame')}; pass --resume to continue it instead",
                              stacklevel=2)

    def _resume(self, writer: Writer, run: "_RunState", report: BakeReport, settings: dict,
                fingerprint: str) -> None:
        """Read the state back from the partial file and check that it belongs to this bake."""
        partial = writer.partial
        record = read_record(partial)
        why = f"cannot resume @{partial}@"
        fix = "run the interrupted bake's command again, or bake again without --resume"
        if record.get("format") != RESUME_FORMAT:
            raise ResumeError(f"{why}: its resume record has format {record.get('format')}, "
                              f"not {RESUME_FORMAT}; bake again without --resume")
        rel = os.path.relpath(os.path.abspath(self.scene.path), os.path.abspath(writer.out.parent))
        if record["sublayers"] != [Path(rel).as_posix()]:
            got = ", ".join(f"@{x}@" for x in record["sublayers"]) or "nothing"
            raise ResumeError(f"{why}: it was baked from {got}, not @{Path(rel).as_posix()}@; {fix}")
        diff = _first_difference(record.get("settings"), settings)
        if diff:
            raise ResumeError(f"{why}: it was baked with {diff}; {fix}")
        if record.get("fingerprint") != fingerprint:
            raise ResumeError(f"{why}: the input @{self.scene.path}@, or a layer it uses, changed "
                              f"since the partial bake began; bake again without --resume")
        nxt = int(record["next"])
        if not 0 < nxt <= len(self.frames) or record.get("last_frame") != self.frames[nxt - 1]:
            raise ResumeError(f"{why}: its resume record is damaged (frame {record.get('last_frame')})")
        g, state = self.grid, self.state
        writer.reopen()
        last = self.frames[nxt - 1]
        tops = {}
        for tile in writer.tiles(last):
            k, r, c = tile.layer, tile.row, tile.col
            j0, j1, i0, i1 = g.tile_faces(r, c)
            if tile.opacity is not None:
                state.opacity[k, j0:j1, i0:i1] = tile.opacity
            if tile.normals is not None and not np.array_equal(tile.normals, state.normals_tile(k, r, c)):
                vj, vi = np.mgrid[j0:j1 + 1, i0:i1 + 1]
                state.set_normals(k, vj.ravel(), vi.ravel(), tile.normals.reshape(-1, 3))
            if tile.points is not None:
                tops[(r, c)] = tile.points
        disp, locked = writer.resume_arrays()
        for (r, c), d in disp.items():
            j0, j1, i0, i1 = g.tile_faces(r, c)
            state.displacement[j0:j1 + 1, i0:i1 + 1] = d
        for (r, c), m in locked.items():
            j0, j1, i0, i1 = g.tile_faces(r, c)
            run.locked[j0:j1 + 1, i0:i1 + 1] |= m
        run.locked_saved[:] = run.locked
        # The exact float64 state must give back the float32 points the file holds.
        for (r, c), pts in tops.items():
            if not np.array_equal(writer.expected_points(r, c), pts):
                raise ResumeError(f"{why}: the top layer's points in <{writer.tile_path(0, r, c)}> do not "
                                  f"match its resume record; it is damaged; bake again without --resume")
        state.take_dirty()  # what was read back is already in the file
        run.next = run.saved = nxt
        run.displaced = float(record["displaced"])
        run.carved_volume = float(record["carved_volume"])
        run.carved_faces = int(record["carved_faces"])
        run.touched = set(record["touched"])
        run.skipped = {p: list(v) for p, v in record["skipped"].items()}
        report.warnings = list(record["warnings"])
        writer.samples_written = int(record["samples_written"])
        by_path = {c.path: c for c in self.colliders}
        for path in record["prev"]:
            run.prev[path] = by_path[path].pose(last)

    def _fail(self, writer: Writer, exc: BaseException) -> BaseException:
        """Clean up after a failed or stopped run; the exception to raise.

        A stop or a write error keeps the partial file when it reads back
        whole at a checkpoint, so --resume can continue it. An error in the
        input removes it: resuming would meet the same error.
        """
        partial = writer.partial
        if isinstance(exc, ResumeError):  # the partial file is not ours to touch
            writer.abort(keep=True)
            return exc
        transient = isinstance(exc, (Interrupted, KeyboardInterrupt, WriteError, OSError))
        record = None
        if transient and writer.layer is not None and os.path.isfile(partial):
            try:
                record = read_record(partial)
            except ResumeError:
                record = None
        finished = isinstance(exc, WriteError) and exc.kept  # saved whole, only the move failed
        keep = record is not None or finished
        writer.abort(keep=keep)
        if finished:
            return exc
        if keep:
            kept = (f"the partial bake @{partial}@ is kept with frames {self.frames[0]:g} to "
                    f"{record['last_frame']:g}: run the same command with --resume to continue")
        else:
            kept = "no partial bake was kept"
        if isinstance(exc, KeyboardInterrupt):
            return exc  # a library caller's Ctrl-C stays a KeyboardInterrupt
        if isinstance(exc, Interrupted):
            name = signal.Signals(exc.signum).name
            return Interrupted(f"stopped by {name}; {kept}", signum=exc.signum)
        if isinstance(exc, WriteError) or isinstance(exc, OSError):
            text = str(exc) if isinstance(exc, WriteError) else \
                f"cannot write @{exc.filename or partial}@: {exc.strerror or exc}"
            return WriteError(f"{text}; {kept}", kept=keep)
        return exc


@dataclass
class _RunState:
    """What a bake carries from frame to frame, and what a checkpoint saves."""

    locked: np.ndarray  #: (nv + 1, nu + 1) bool — top-layer vertices whose rim normal persists
    next: int = 0  #: index of the next frame to bake
    saved: int = 0  #: frames held by the last checkpoint
    prev: dict[str, collision.Posed] = field(default_factory=dict)  #: collider -> pose one frame ago
    displaced: float = 0.0  #: volume above the rest surface, stage units^3
    carved_volume: float = 0.0  #: volume carved so far, stage units^3
    carved_faces: int = 0
    touched: set[str] = field(default_factory=set)  #: colliders that hit some layer
    skipped: dict[str, list] = field(default_factory=dict)  #: collider -> [frames, first, last]
    displaced_tiles: set[tuple[int, int]] = field(default_factory=set)  #: since the last checkpoint
    locked_saved: np.ndarray | None = None  #: ``locked`` as of the last checkpoint

    def __post_init__(self):
        if self.locked_saved is None:
            self.locked_saved = self.locked.copy()

    def warnings(self, report_warnings: list[str]) -> list[str]:
        out = list(report_warnings)
        out += [f"skipped:{p}" for p in sorted(self.skipped) if f"skipped:{p}" not in out]
        return out


def _first_difference(a, b, prefix: str = "") -> str | None:
    """``"layers = 3, not 4"``: the first setting where ``a`` (the partial's) and ``b`` differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if key not in a or key not in b:
                return f"{prefix}{key} {'missing' if key not in a else 'unset'}"
            got = _first_difference(a[key], b[key], "" if key in ("params", "grid") else f"{key}.")
            if got:
                return got
        return None
    if a != b:
        name = prefix.rstrip(".")
        return f"{name} = {json.dumps(a)}, not {json.dumps(b)}"
    return None


def input_fingerprint(stage) -> str:
    """A digest of every file the input stage reads: its root layer and every
    layer it composes. A resumed bake refuses an input that changed."""
    digests = []
    for layer in stage.GetUsedLayers():
        path = layer.realPath
        if layer.anonymous or not path or not os.path.isfile(path):
            continue
        h = hashlib.blake2b(digest_size=16)
        with open(path, "rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
        digests.append(h.hexdigest())
    return hashlib.blake2b("".join(sorted(digests)).encode(), digest_size=16).hexdigest()


class OutputLock:
    """OUT's lock file, OUT's name + ``.lock`` beside it, held with ``flock``.

    The kernel drops an flock when its holder dies, even by SIGKILL, so a lock
    file whose holder is gone is stale by construction: the next bake takes
    it over (with a warning naming the dead process). The file holds the
    holder's pid, host and start time, for the message a second bake shows.
    """

    def __init__(self, out: str | os.PathLike):
        self.out = Path(out)
        self.path = lock_path(out)
        self._fd: int | None = None

    def _open(self, flags: int) -> int:
        try:
            return os.open(self.path, flags | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise UsageError(f"the lock @{self.path}@ is a symbolic link; a bake never follows "
                                 f"one (remove it)") from None
            raise UsageError(f"cannot create the lock @{self.path}@: {exc.strerror or exc}") from None

    def _busy(self, fd: int) -> OutputLockedError:
        try:
            text = os.pread(fd, 4096, 0).decode("utf-8", "replace")
        except OSError:
            text = ""
        owner = " ".join(text.split()) or "another process"
        return OutputLockedError(f"@{self.out}@ is being baked by another usdlayer ({owner}); wait "
                                 f"for it to finish or stop it (its lock is @{self.path}@)")

    def probe(self) -> None:
        """Raise OutputLockedError when a live bake holds the lock; take nothing."""
        if not os.path.lexists(self.path):
            return
        if os.path.islink(self.path):
            raise UsageError(f"the lock @{self.path}@ is a symbolic link; a bake never follows one "
                             f"(remove it)")
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
        except OSError:
            return  # gone meanwhile, or unreadable: acquire() says why
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                raise self._busy(fd) from None
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def acquire(self) -> None:
        for _ in range(8):
            fd = self._open(os.O_RDWR | os.O_CREAT)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                err = self._busy(fd)
                os.close(fd)
                raise err from None
            # The previous holder unlinks the file before letting go: make sure
            # the file we locked is still the one at the path.
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path, follow_symlinks=False))
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            old = os.pread(fd, 4096, 0).decode("utf-8", "replace").split()
            if len(old) >= 2 and old[0] == "pid":
                warnings.warn(f"took over the stale lock @{self.path}@ of {' '.join(old[:4])}, which "
                              f"is no longer running", stacklevel=3)
            started = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
            self._fd = fd
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since {started}\n".encode(), 0)
            except OSError as exc:
                self.release()
                raise WriteError(f"cannot write the lock @{self.path}@: {exc.strerror or exc}") from None
            return
        raise OutputLockedError(f"cannot take the lock @{self.path}@: other bakes keep replacing it")

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.unlink(self.path)  # while still holding it: see acquire()
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None


def _centre(posed: collision.Posed) -> np.ndarray:
    """The collider's reference point: the centre of its ground-frame bound."""
    lo, hi = posed.ground_bounds
    return 0.5 * (lo + hi)


def bake(request: BakeRequest, progress: ProgressFn | None = None) -> BakeReport:
    """Bake ``request.input`` into ``request.output``; see :class:`Baker`."""
    return Baker(request).run(progress)
