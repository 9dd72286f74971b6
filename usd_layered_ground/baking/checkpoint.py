"""Checkpoints and resume: what a bake saves to continue after a stop or a crash.

A :class:`Session` owns a bake's :class:`RunState` (what it carries from frame
to frame) and its partial file's checkpoints: every ``save_every`` frames, or
sooner once ``save_mib`` MiB of samples are unsaved, the partial file is saved
with a resume record. ``--resume`` reads the state back
(:meth:`Session.start`) and checks that it belongs to this bake: the same
input files (:func:`input_fingerprint`), parameters, frames and flags. A stop
or a write error keeps the partial file at its last checkpoint; an error in
the input removes it (:meth:`Session.fail`).
"""

from __future__ import annotations

import json
import os
import signal
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core import collision
from ..core.rules import Ledger
from ..core.state import GroundState
from ..errors import Interrupted, ResumeError, WriteError
from ..output.partial import RESUME_FORMAT, read_record
from ..output.outlined import outline_record, restore_outline
from ..output.refined import fine_record, restore_fine
from ..output.writer import Writer
from ..params.keyed import Keyed
from ..params.specs import RENAMED
from ..shot.read import BakeInput
from ..usd import contract
from ..usd.stage_files import input_fingerprint
from ..version import __version__


@dataclass
class RunState:
    """What a bake carries from frame to frame, and what a checkpoint saves."""

    locked: np.ndarray  #: (nv + 1, nu + 1) bool — top-layer vertices whose rim normal persists
    next: int = 0  #: index of the next frame to bake
    saved: int = 0  #: frames held by the last checkpoint
    prev: dict[str, collision.Posed] = field(default_factory=dict)  #: collider -> pose one frame ago
    displaced: float = 0.0  #: volume above the rest surface, stage units^3
    carved_volume: float = 0.0  #: volume carved so far, stage units^3
    carved_faces: int = 0
    #: refill's, settling's and fresh matter's volumes so far (None: a partial of an older
    #: usdlayer did not keep them)
    refilled_volume: float | None = 0.0
    settled_volume: float | None = 0.0
    accumulated_volume: float | None = 0.0
    touched: set[str] = field(default_factory=set)  #: colliders that hit some layer
    skipped: dict[str, list] = field(default_factory=dict)  #: collider -> [frames, first, last]
    displaced_tiles: set[tuple[int, int]] = field(default_factory=set)  #: since the last checkpoint
    #: collider -> the vertex window its rules reached at the last frame (core.step.FrameStats.windows)
    windows: dict = field(default_factory=dict)
    locked_saved: np.ndarray | None = None  #: ``locked`` as of the last checkpoint
    #: each collider's carved and displaced volumes (conserve mode's books)
    ledger: Ledger = field(default_factory=Ledger)
    #: the tiles settling acts on (core.settle), in the state's window's tile indices
    active: set = field(default_factory=set)
    saved_from: int = 0  #: the first frame this run bakes

    def __post_init__(self):
        if self.locked_saved is None:
            self.locked_saved = self.locked.copy()

    def warnings(self, report_warnings: list[str]) -> list[str]:
        out = list(report_warnings)
        out += [f"skipped:{p}" for p in sorted(self.skipped) if f"skipped:{p}" not in out]
        return out


class Session:
    """The bookkeeping of one bake's run: its state between frames and its checkpoints."""

    def __init__(self, bake_input: BakeInput, state: GroundState, writer: Writer, *,
                 output: str, skip_bad_frames: bool):
        self.input = bake_input
        self.grid, self.frames, self.params = bake_input.grid, bake_input.frames, bake_input.params
        self.scene, self.colliders = bake_input.scene, bake_input.colliders
        self.state, self.writer = state, writer
        self.output, self.skip_bad_frames = output, skip_bad_frames
        lg = state.grid  # the state's window of the ground
        self.run = RunState(locked=np.zeros((lg.nv + 1, lg.nu + 1), dtype=bool))
        self.settings = self._settings()
        self.fingerprint = input_fingerprint(self.scene.stage)

    def start(self, resume: bool, restart: bool = False) -> list[str]:
        """Begin the partial file, or continue it from its last checkpoint.

        A partial file left by an interrupted bake of the same input,
        parameters and frames is continued by default (``resume`` only makes
        that explicit); ``restart`` discards it. One of another bake, or a
        damaged one, is kept and refused (ResumeError, exit 2) unless
        ``restart``. Returns the warnings the interrupted bake had given.
        """
        partial = self.writer.partial
        self.writer.recover()  # a save cut short: back to its last checkpoint
        if os.path.islink(partial) and resume:
            raise ResumeError(f"the partial bake @{partial}@ is a symbolic link; a bake never "
                              f"follows one (remove it, or bake again without --resume)")
        record = None
        if os.path.isfile(partial) and not os.path.islink(partial):  # a link is removed, unread
            if restart:
                self._warn_discarding()
            else:
                try:
                    record = read_record(partial)
                except ResumeError as exc:
                    raise ResumeError(f"{exc}; it is kept: remove it, or pass --restart to bake "
                                      f"from the first frame") from None
        if record is not None:
            self._check(record)
            if not resume:
                warnings.warn(f"continuing the partial bake @{partial}@ after frame "
                              f"{record['last_frame']:g}, which an earlier run of this bake left "
                              f"(pass --restart to bake from the first frame instead)", stacklevel=2)
            return self._restore(record)
        if resume:
            what = "holds no complete frame yet" if os.path.isfile(partial) else "does not exist"
            warnings.warn(f"--resume: the partial bake @{partial}@ {what}; baking from the first "
                          f"frame", stacklevel=2)
        self.writer.begin()
        return []

    def _warn_discarding(self) -> None:
        partial = self.writer.partial
        try:
            record = read_record(partial)
        except ResumeError:
            record = None
        held = f", which holds frames up to {record['last_frame']:g}" if record else ""
        warnings.warn(f"--restart: discarding the partial bake @{partial}@{held}", stacklevel=3)

    def due(self) -> bool:
        """Whether a checkpoint is due after the frame just written."""
        return (self.run.next - self.run.saved >= self.params.save_every
                or self.writer.unsaved_bytes >= self.params.save_mib * 2 ** 20)

    def _settings(self) -> dict:
        """Everything a resumed bake must share with the bake that began the
        partial file, as JSON values."""
        g = self.grid
        values = {k: v.to_json() if isinstance(v, Keyed) else v for k, v in self.params.values().items()}
        values["cell_size"], values["layer_spacing"] = g.cell, g.spacing  # as the writer authors them
        out = {"params": values,
               "grid": {"x0": g.x0, "y0": g.y0, "du": g.du, "dv": g.dv, "nu": g.nu, "nv": g.nv,
                        "layers": g.layers, "spacing": g.spacing, "tile": g.tile},
               "ground": self.scene.ground.path, "colliders": [c.path for c in self.colliders],
               "frames": [self.frames[0], self.frames[-1]],
               "skip_bad_frames": self.skip_bad_frames,
               "output_format": Path(self.output).suffix.lower(),
               "tool_version": __version__, "contract_version": contract.CONTRACT_VERSION}
        if self.input.softness is not None:  # (a painted bake's: another painting is other settings)
            out["softness"] = self.input.softness.digest
        return json.loads(json.dumps(out))

    def checkpoint(self, warnings_so_far: list[str]) -> None:
        """Save the partial file with the resume record of every frame baked so far."""
        run, writer, state = self.run, self.writer, self.state
        r0, c0 = state.grid.tile_origin
        disp = {(r, c): state.displacement_tile(r, c) for r, c in run.displaced_tiles}
        locked = {}
        changed = np.argwhere(run.locked != run.locked_saved)  # one pass per checkpoint, not per frame
        if len(changed):
            lg = state.grid  # ``locked`` covers the state's window; the record names the ground's tiles
            r0, c0 = lg.tile_origin
            t = lg.tile
            vj, vi = changed[:, 0], changed[:, 1]
            tiles = set()
            for rr in (np.clip((vj - 1) // t, 0, lg.tiles_v - 1), np.clip(vj // t, 0, lg.tiles_v - 1)):
                for cc in (np.clip((vi - 1) // t, 0, lg.tiles_u - 1), np.clip(vi // t, 0, lg.tiles_u - 1)):
                    tiles.update(zip(rr.tolist(), cc.tolist()))
            for r, c in tiles:
                j0, j1, i0, i1 = lg.tile_faces(r, c)
                locked[(r + r0, c + c0)] = run.locked[j0:j1 + 1, i0:i1 + 1]
        record = {"next": run.next, "last_frame": self.frames[run.next - 1], "fingerprint": self.fingerprint,
                  "settings": self.settings, "displaced": run.displaced, "carved_volume": run.carved_volume,
                  "ledger": {"carved": run.ledger.carved, "displaced": run.ledger.displaced},
                  "carved_faces": run.carved_faces, "refilled_volume": run.refilled_volume,
                  "settled_volume": run.settled_volume, "accumulated_volume": run.accumulated_volume,
                  "prev": sorted(run.prev), "touched": sorted(run.touched),
                  "settle_tiles": sorted([r + r0, c + c0] for r, c in run.active),
                  "skipped": run.skipped, "warnings": warnings_so_far,
                  "samples_written": writer.samples_written,
                  "lower_points_samples": writer.lower_points_samples}
        more = None
        if state.fine is not None:  # refine > 1: the fine top layer (core.refine)
            record["refined"], more = fine_record(state)
        if state.outline is not None:  # outline 'contour': where the vertices moved, exactly
            more = {**(more or {}), **outline_record(state)}
        writer.checkpoint(record, displacement=disp, locked=locked, more=more)
        if state.outline is not None:
            state.outline.unsaved.clear()
        run.displaced_tiles.clear()
        run.locked_saved[changed[:, 0], changed[:, 1]] = run.locked[changed[:, 0], changed[:, 1]]
        run.saved = run.next

    def check_record(self, record: dict) -> None:
        """ResumeError unless the partial file's ``record`` is of this bake (:meth:`_check`)."""
        self._check(record)

    def continue_from(self, record: dict) -> list[str]:
        """Continue the partial file from its checked ``record`` (:meth:`_restore`)."""
        return self._restore(record)

    def _check(self, record: dict) -> None:
        """Raise ResumeError, naming the partial file and the first difference,
        unless its record belongs to this bake (input, files, settings, frames)."""
        writer, settings, fingerprint = self.writer, self.settings, self.fingerprint
        partial = writer.partial
        why = f"the partial bake @{partial}@ is not this bake's"
        fix = ("it is kept: run its own command to continue it, or pass --restart to bake from "
               "the first frame")
        if record.get("format") != RESUME_FORMAT:
            raise ResumeError(f"{why}: its resume record has format {record.get('format')}, "
                              f"not {RESUME_FORMAT}; {fix}")
        rel = os.path.relpath(os.path.abspath(self.scene.path), os.path.abspath(writer.out.parent))
        if record["sublayers"] != [Path(rel).as_posix()]:
            got = ", ".join(f"@{x}@" for x in record["sublayers"]) or "nothing"
            raise ResumeError(f"{why}: it was baked from {got}, not @{Path(rel).as_posix()}@; {fix}")
        diff = _first_difference(_renamed(record.get("settings")), settings)
        if diff:
            raise ResumeError(f"{why}: it was baked with {diff}; {fix}")
        if record.get("fingerprint") != fingerprint:
            raise ResumeError(f"{why}: the input @{self.scene.path}@, or a layer it uses, changed "
                              f"since the partial bake began; {fix}")
        nxt = int(record["next"])
        if not 0 < nxt <= len(self.frames) or record.get("last_frame") != self.frames[nxt - 1]:
            raise ResumeError(f"{why}: its resume record is damaged (frame {record.get('last_frame')}); "
                              f"{fix}")

    def _restore(self, record: dict) -> list[str]:
        """Read the state back from the partial file (checked by :meth:`_check`).

        Returns the warnings the interrupted bake had given."""
        writer, run = self.writer, self.run
        partial = writer.partial
        why = f"cannot continue @{partial}@"
        nxt = int(record["next"])
        state = self.state
        writer.reopen()
        last = self.frames[nxt - 1]
        tops = {}
        for tile in writer.tiles(last):
            k, r, c = tile.layer, tile.row, tile.col
            j0, j1, i0, i1 = state.tile_faces(r, c)  # in the state's window
            if tile.opacity is not None:
                state.opacity[k, j0:j1, i0:i1] = tile.opacity
            if tile.normals is not None and not np.array_equal(tile.normals, state.normals_tile(k, r, c)):
                vj, vi = np.mgrid[j0:j1 + 1, i0:i1 + 1]
                state.set_normals(k, vj.ravel(), vi.ravel(), tile.normals.reshape(-1, 3))
            if tile.points is not None:
                tops[(k, r, c)] = tile.points
        disp, locked = writer.resume_arrays()
        for (r, c), d in disp.items():
            state.displacement_tile(r, c)[...] = d
        for (r, c), m in locked.items():
            j0, j1, i0, i1 = state.tile_faces(r, c)
            run.locked[j0:j1 + 1, i0:i1 + 1] |= m
        run.locked_saved[:] = run.locked
        if self.params.refine > 1:  # the fine top layer, and the refined tiles' points it writes
            bad = restore_fine(state, writer, record, self.params.refine)
            if bad:
                raise ResumeError(f"{why}: the top layer's points in <{contract.tile_path(0, *bad[0])}> do not "
                                  f"match its resume record; it is damaged; remove it or pass --restart")
        if state.outline is not None:  # outline 'contour': where the vertices moved
            restore_outline(state, writer.layer)
        # The exact float64 state must give back the float32 points the file holds.
        for (k, r, c), pts in tops.items():
            if not np.array_equal(writer.expected_points(k, r, c), pts):
                raise ResumeError(f"{why}: the points in <{contract.tile_path(k, r, c)}> do not "
                                  f"match its resume record; it is damaged; remove it or pass --restart")
        state.take_dirty()  # what was read back is already in the file
        run.next = run.saved = nxt
        run.displaced = float(record["displaced"])
        run.carved_volume = float(record["carved_volume"])
        books = record.get("ledger", {})
        run.ledger = Ledger({p: float(v) for p, v in books.get("carved", {}).items()},
                            {p: float(v) for p, v in books.get("displaced", {}).items()})
        run.carved_faces = int(record["carved_faces"])
        run.refilled_volume, run.settled_volume = record.get("refilled_volume"), record.get("settled_volume")
        run.accumulated_volume = record.get("accumulated_volume")
        r0, c0 = state.grid.tile_origin
        run.active = {(int(r) - r0, int(c) - c0) for r, c in record.get("settle_tiles", [])}
        run.touched = set(record["touched"])
        run.skipped = {p: list(v) for p, v in record["skipped"].items()}
        writer.samples_written = int(record["samples_written"])
        writer.lower_points_samples = int(record.get("lower_points_samples", 0))
        by_path = {c.path: c for c in self.colliders}
        for path in record["prev"]:
            run.prev[path] = by_path[path].pose(last)
        return list(record["warnings"])

    def fail(self, exc: BaseException) -> BaseException:
        """Clean up after a failed or stopped run; the exception to raise.

        A stop or a write error keeps the partial file when it reads back
        whole at a checkpoint, so --resume can continue it. An error in the
        input removes it: resuming would meet the same error.
        """
        writer = self.writer
        partial = writer.partial
        writer.halt()  # a writer process ends first: the file is then as it stays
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
                    f"{record['last_frame']:g}: run the same command again to continue")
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


def _renamed(settings):
    """A resume record's settings with its parameters under their names of today: a
    partial file from before the renaming (docs/names.md) keys them by the old ones."""
    if not isinstance(settings, dict) or not isinstance(settings.get("params"), dict):
        return settings
    return {**settings, "params": {RENAMED.get(k, k): v for k, v in settings["params"].items()}}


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
