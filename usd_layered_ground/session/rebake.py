"""Re-baking with an artist's edits: ``usdlayer bake IN OUT --edits edits.usda``.

The re-bake keeps OUT's frames before the first edit as they are: it copies
OUT to the partial file and reads the ground state back from OUT's samples at
that frame, as ``--resume`` reads a partial file (:meth:`.writer.Writer.tiles`),
so its cost follows the frames after the edit. OUT holds no state record (its
contract is unchanged): opacities and normals read back exactly, the top
layer's displacement to float32 (the points OUT holds), and the rim-locked
vertices are found in the normals (:func:`.core.edits.infer_locked`). At
every edited frame the edits are made the state (:func:`.core.edits.apply_edits`)
before the frame is written; later frames continue from it. Conserve mode's
per-collider books are not in OUT, so a conserve bake is refused.
"""

from __future__ import annotations

import os
import shutil
import signal
from pathlib import Path

import numpy as np

from ..core.edits import apply_edits, infer_locked
from ..core.state import POINTS
from ..errors import ColliderFrameError, Interrupted, ResumeError, UsageError, WriteError
from ..params.keyed import Keyed
from ..usdio import contract
from ..usdio.edits_io import EditSet, keep_gaps, param_difference, read_edits, trim_after
from ..usdio.refined_io import written


class Rebake:
    """The edits of one re-bake, read and checked before anything is written."""

    def __init__(self, edits: str, output: str, bake_input, *, restart: bool = False):
        self.output, self.input = output, bake_input
        g, frames, params = bake_input.grid, bake_input.frames, bake_input.params
        if not os.path.isfile(output):
            raise UsageError(f"--edits re-bakes the existing bake @{output}@, which does not exist; "
                             f"bake it first")
        if os.path.exists(edits) and os.path.samefile(edits, output):
            raise UsageError(f"--edits @{edits}@ is OUT itself; give the layer of edits over it")
        conserve = params.conserve
        if any(bool(v) for v in ([v for _, v in conserve.samples] if isinstance(conserve, Keyed)
                                 else [conserve])):
            raise UsageError("--edits cannot continue a conserve-mode bake: each collider's mass "
                             "balance is not in OUT; bake again without --edits")
        if params.settle_rate > 0 and params.repose_angle < 90:
            raise UsageError("--edits cannot continue a settling bake (settleRate > 0): the tiles "
                             "settling acts on are not in OUT; bake again without --edits")
        if params.refine > 1:
            raise UsageError("--edits cannot continue a refined bake (refine > 1): the fine top layer "
                             "is not in OUT; bake again without --edits, or with refine = 1")
        bake = contract.open_bake(output)
        why = f"@{output}@ is not this bake of @{bake_input.scene.path}@"
        rel = Path(os.path.relpath(os.path.abspath(bake_input.scene.path),
                                   os.path.abspath(Path(output).parent))).as_posix()
        values, version = written(params.values())
        if bake.version != version:
            raise UsageError(f"@{output}@ is a bake of contract v{bake.version}; --edits continues "
                             f"v{version} bakes: bake it again first")
        if list(bake.layer.subLayerPaths) != [rel]:
            raise UsageError(f"{why}: it sublayers {list(bake.layer.subLayerPaths)}, not [{rel!r}]")
        mine = (g.x0, g.y0, g.du, g.dv, g.nu, g.nv, g.tile, g.layers, g.spacing)
        theirs = bake.grid
        if mine != (theirs.x0, theirs.y0, theirs.du, theirs.dv, theirs.nu, theirs.nv, theirs.tile,
                    theirs.layers, theirs.spacing):
            raise UsageError(f"{why}: its grid differs ({theirs.nu} x {theirs.nv} faces of "
                             f"{theirs.du:g}, {theirs.layers} layers, not {g.nu} x {g.nv} of {g.du:g}, "
                             f"{g.layers})")
        if bake.frame_range != (frames[0], frames[-1]):
            raise UsageError(f"{why}: it holds frames {bake.frame_range[0]:g}:{bake.frame_range[1]:g}, "
                             f"not {frames[0]:g}:{frames[-1]:g}")
        diff = param_difference(bake, values)
        if diff:
            raise UsageError(f"{why}: it was baked with {diff}")
        self.edits: EditSet = read_edits(edits, bake, frames)
        self.restart = restart
        self._copied = False  #: whether the partial file is this re-bake's copy of OUT
        #: index of the first edited frame (len(frames) when the layer changes nothing)
        self.first = frames.index(self.edits.first) if self.edits.first is not None else len(frames)

    def start(self, session) -> None:
        """Begin the partial file as OUT up to the first edit, with the state there edited."""
        writer, run, state, g = session.writer, session.run, session.state, session.grid
        partial = writer.partial
        if os.path.lexists(partial):
            if not self.restart:
                raise ResumeError(f"a partial bake @{partial}@ is beside OUT; --edits starts from OUT "
                                  f"itself: finish or remove it, or pass --restart to discard it")
            os.unlink(partial)
        self._copied = True
        shutil.copyfile(self.output, partial)
        # a checkpoint of a re-bake is no checkpoint of the bake: its record says so
        session.settings["edits"] = os.path.abspath(self.edits.path)
        writer.reopen()
        frames = session.frames
        t = frames[min(self.first, len(frames) - 1)]
        self._gaps: dict = {}
        writer.samples_written = trim_after(writer.layer, t, self._gaps, first=frames[0])
        if self.first == len(frames):  # no edit: OUT as it is
            run.next = run.saved = len(frames)
            return
        R = writer._R.astype(np.float64)
        for tile in writer.tiles(t):
            k, r, c = tile.layer, tile.row, tile.col
            j0, j1, i0, i1 = g.tile_faces(r, c)
            if tile.opacity is not None:
                state.opacity[k, j0:j1, i0:i1] = tile.opacity
            if tile.normals is not None:
                state.load_normals(k, r, c, tile.normals)
            if tile.points is not None:
                h = (tile.points.reshape(-1, 3).astype(np.float64) @ R)[:, 2].reshape(j1 - j0 + 1, i1 - i0 + 1)
                state.displacement[j0:j1 + 1, i0:i1 + 1] = h - state.rest[j0:j1 + 1, i0:i1 + 1]
        state.take_dirty()  # what was read back is already in the file
        run.locked[:] = infer_locked(state)
        self.apply(session, t)
        dirty = state.take_dirty()
        run.displaced_tiles.update((r, c) for (k, r, c), what in dirty.items() if k == 0 and POINTS in what)
        writer.write_frame(t, dirty)
        run.locked_saved[:] = run.locked
        run.next = run.saved = self.first + 1
        area = g.du * g.dv
        run.displaced = float(np.maximum(state.displacement, 0).sum()) * area
        run.touched = {c.path for c in session.colliders}  # they touched it before, in OUT
        for src in session.colliders:  # each collider's pose at the edited frame, as resume reads it
            if not src.enabled_at(t):
                continue
            try:
                run.prev[src.path] = src.pose(t)
            except ColliderFrameError:
                if not session.skip_bad_frames:
                    raise

    def finish(self, session) -> None:
        """Before the final save: the frames before the first edit read as in OUT, to the ulp."""
        if self.first < len(session.frames):
            session.writer.samples_written += keep_gaps(session.writer.layer, self._gaps,
                                                        session.frames[self.first])

    def apply(self, session, t: float) -> bool:
        """Make the edits at frame ``t`` (if any) the state; True when there were some."""
        fe = self.edits.frames.get(t)
        if fe is None:
            return False
        apply_edits(session.state, session.run.locked, fe)
        session.run.windows = {}  # every collider is tested at the next frame: the edit may undo its work
        return True

    def fail(self, session, exc: BaseException) -> BaseException:
        """A re-bake that stops or fails leaves OUT as it was and removes its partial file
        (a re-bake starts from OUT, never from a partial file)."""
        if not self._copied:  # a partial file that is not ours: kept
            session.writer.abort(keep=True)
            return exc
        finished = isinstance(exc, WriteError) and exc.kept  # complete, only the move failed
        session.writer.abort(keep=finished)
        if isinstance(exc, Interrupted):
            return Interrupted(f"stopped by {signal.Signals(exc.signum).name}; @{self.output}@ is as "
                               f"it was: run the re-bake again", signum=exc.signum)
        return exc


def note(edits: EditSet, output: str) -> str:
    """The line a re-bake ends with: the edits layer would still override OUT."""
    frames = ", ".join(f"{t:g}" for t in edits.frames) or "none"
    return (f"the edits layer @{edits.path}@ still holds its values at every frame when composed over "
            f"@{output}@ (edited frames: {frames}; OUT now holds them at those frames): mute or "
            f"remove it from the shot")

