"""Re-baking with an artist's edits: ``usdlayer bake IN OUT --edits edits.usda``.

The re-bake keeps OUT's frames before the first edit as they are: it copies
OUT to the partial file and reads the ground state back from OUT's samples at
that frame, as ``--resume`` reads a partial file (:meth:`..writer.Writer.tiles`),
so its cost follows the frames after the edit. OUT holds no state record (its
contract is unchanged): opacities and normals read back exactly, the top
layer's displacement to float32 (the points OUT holds), and the rim-locked
vertices are found in the normals (:func:`..core.edits.infer_locked`). At
every edited frame the edits are made the state (:func:`..core.edits.apply_edits`)
before the frame is written; later frames continue from it. Conserve mode's
per-collider books, settling's active tiles and the exact moves of an outline
``contour`` are not in OUT: a re-bake of such a bake computes the frames before
the edit again, writing none of them
(``recompute``), so its state there is the bake's own, to the last bit; its
cost then follows the frames before the edit too (their compute, not their
writing).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import threading
import warnings
from pathlib import Path

import numpy as np

from ..core import fixed, settle
from ..core.edits import apply_edits, infer_locked
from ..core.state import POINTS
from ..errors import ColliderFrameError, CoverChangedError, Interrupted, ResumeError, UsageError, WriteError
from ..output.outlined import count_lower_points
from ..output.partial import read_record
from ..output.refined import written
from ..params.keyed import ever_on
from ..shot.collider_rules import record_text
from ..usd import contract
from .edits_layer import EditSet, gaps_before, keep_gaps, param_difference, read_edits, trim_after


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
        #: conserve mode's per-collider books, settling's active tiles and the exact moves of an
        #: outline 'contour' are not in OUT: such a re-bake computes the frames before the edit
        #: again (not writing them) to reach its state
        self.recompute = (ever_on(params.conserve)
                          or params.settle_rate > 0 and params.repose_angle < 90
                          or params.outline == "contour"
                          or any(c.rules is not None and ever_on(c.rules.values.get("conserve"))
                                 for c in bake_input.colliders))
        bake = contract.open_bake(output)
        #: OUT's layout: the tiles it holds in full (v7), or None: every tile
        self.reached = None if bake.cover is None else bake.cover.reached
        if (bake.param("refine") or 1) > 1:  # v6 on, with its fine top layer left out
            raise UsageError(f"@{output}@ is a refined bake (refine > 1): --edits cannot "
                             f"re-bake it, since its fine top layer is not in it; bake the shot again "
                             f"with --refine 1 to edit it")
        if params.refine > 1:
            from ..params.check import where

            raise UsageError(f"@{output}@ was baked with refine 1, but "
                             f"{where(params.origin.get('refine', 'default'), 'refine')} = {params.refine}: "
                             f"pass --refine 1 to re-bake it with --edits")
        why = f"@{output}@ is not this bake of @{bake_input.scene.path}@"
        rel = Path(os.path.relpath(os.path.abspath(bake_input.scene.path),
                                   os.path.abspath(Path(output).parent))).as_posix()
        values, version = written(params.values())
        theirs, mine = _collider_rules(bake), json.loads(record_text(bake_input.collider_rules))
        if theirs != mine:  # the colliders' own rule parameters are among the bake's settings
            raise UsageError(f"@{output}@ is not this bake of @{bake_input.scene.path}@: "
                             f"{_rules_difference(theirs, mine)}")
        theirs_soft = _recorded(bake, contract.SOFTNESS)
        mine_soft = bake_input.softness.digest if bake_input.softness is not None else None
        if theirs_soft != mine_soft:  # the painting is among the bake's settings too
            how = ("was painted, and is not now" if mine_soft is None else "was not painted" if theirs_soft is None
                   else "was painted otherwise")
            form = (f"the image @{params.softness_field}@" if params.softness_field else
                    f"primvars:layeredGround:softness" if mine_soft is not None else "its painting")
            raise UsageError(f"{why}: the softness of its ground <{bake_input.scene.ground.path}> {how} "
                             f"({form}); bake it again with --overwrite to use the painting it has now")
        theirs_outline = bake.param("outline") or "cells"  # (authored by a contour bake alone, v9)
        if theirs_outline != params.outline:
            raise UsageError(f"{why}: it was baked with {contract.param_attr('outline')} '{theirs_outline}', "
                             f"not '{params.outline}' (from {params.origin.get('outline', 'default')}); re-bake it "
                             f"with --outline {theirs_outline}, or bake it again with --overwrite for "
                             f"'{params.outline}'")
        if bake.cover is not None:  # a sparse layout (v7), which the re-bake keeps
            version = contract.SPARSE_VERSION
        if bake_input.art_directed:
            version = contract.ART_VERSION
        if params.outline == "contour":
            version = contract.OUTLINE_VERSION
        if bake.version != version:
            raise UsageError(f"@{output}@ is a bake of contract v{bake.version}; --edits continues "
                             f"v{version} bakes: bake it again first")
        subs = list(bake.layer.subLayerPaths)
        if subs != [rel]:
            here = Path(output).parent
            lost = [x for x in subs if not (here / x).exists()]
            if lost:  # copied or moved away from its input
                raise UsageError(f"{why}: its sublayer @{lost[0]}@ does not resolve from its folder @{here}@ "
                                 f"(a bake moved or copied away from its input); bake it again there, or "
                                 f"re-bake it where it was made")
            names = ", ".join(f"@{x}@" for x in subs) or "nothing"
            raise UsageError(f"{why}: it sublayers {names}, not @{rel}@")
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
        self.continued: float | None = None  #: the frame a stopped run of this re-bake had reached
        #: index of the first edited frame (len(frames) when the layer changes nothing)
        self.first = frames.index(self.edits.first) if self.edits.first is not None else len(frames)

    #: the thread writing the copy of OUT to disk (:func:`_write_back`), while it runs
    _syncing: threading.Thread | None = None

    def _written_back(self) -> None:
        """Wait for the copy's write-back (:func:`_write_back`), if one was started."""
        thread, self._syncing = self._syncing, None
        if thread is not None:
            thread.join()

    def _settings(self) -> dict:
        """What a checkpoint of this re-bake records, beside the bake's settings: the edits
        layer (path and content) and OUT as it was when the re-bake began."""
        with open(self.edits.path, "rb") as f:
            digest = hashlib.blake2b(f.read(), digest_size=16).hexdigest()
        st = os.stat(self.output)
        return {"edits": os.path.abspath(self.edits.path), "edits_digest": digest,
                "out_stat": [st.st_size, st.st_mtime_ns]}

    def _continue(self, session) -> bool:
        """Continue the partial file a stopped run of this same re-bake left; True when it
        did. A partial re-bake of other edits, or of OUT as it was before, is discarded
        with a warning (OUT is as it was: nothing is lost); any other partial file is
        refused unless ``restart``."""
        partial = session.writer.partial
        try:
            record = read_record(partial)
        except ResumeError:
            record = None
        mine = (record or {}).get("settings", {}).get("edits")
        if record is None or mine is None:
            if self.restart:
                return False
            raise ResumeError(f"a partial bake @{partial}@ is beside OUT; --edits starts from OUT "
                              f"itself: finish or remove it, or pass --restart to discard it")
        if self.restart:
            return False
        try:
            session.check_record(record)
        except ResumeError as exc:
            why = str(exc).split(": ", 1)[-1].split("; it is kept", 1)[0]
            warnings.warn(f"discarding the partial re-bake @{partial}@ of @{mine}@ ({why}); re-baking "
                          f"from OUT", stacklevel=3)
            return False
        session.continue_from(record)
        self._copied = True
        self.continued = session.frames[int(record["next"]) - 1]
        frames = session.frames
        self._gaps = gaps_before(self.output, frames[self.first], frames[0])
        return True

    def start(self, session) -> None:
        """Begin the partial file as OUT up to the first edit, with the state there edited,
        or continue a stopped run of this re-bake from its last checkpoint."""
        writer, run, state, g = session.writer, session.run, session.state, session.grid
        partial = writer.partial
        writer.recover()  # a save cut short: back to its last checkpoint
        # a checkpoint of a re-bake is no checkpoint of the bake: its record says so
        session.settings.update(self._settings())
        # A crate save appends: what the re-bake trims stays as dead bytes. Once they would
        # be a third of the file, the finished re-bake is written anew, compactly.
        writer.compact_over = int(1.5 * os.path.getsize(self.output))
        if self.first < len(session.frames) and os.path.lexists(partial) and self._continue(session):
            return
        if os.path.lexists(partial):
            os.unlink(partial)
        self._copied = True
        shutil.copyfile(self.output, partial)
        self._syncing = _write_back(partial)
        writer.reopen()
        frames = session.frames
        t = frames[min(self.first, len(frames) - 1)]
        self._gaps: dict = {}
        writer.samples_written = trim_after(writer.layer, t, self._gaps, first=frames[0])
        if session.state.outline is not None:  # (what OUT holds up to the edit)
            writer.lower_points_samples = count_lower_points(writer.layer, g.layers)
        if self.first == len(frames):  # no edit: OUT as it is
            run.next = run.saved = len(frames)
            return
        if self.recompute:  # the bake's loop computes frames 0 .. first again, writing from first on
            for _ in writer.tiles(t):  # (the writer's held-key books, as if it had written OUT)
                pass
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
                h = fixed.transform(tile.points.reshape(-1, 3), R.T)[:, 2].reshape(j1 - j0 + 1, i1 - i0 + 1)
                state.displacement[j0:j1 + 1, i0:i1 + 1] = h - state.rest[j0:j1 + 1, i0:i1 + 1]
                run.displaced_tiles.add((r, c))  # the first checkpoint records it (a resume reads it)
        state.take_dirty()  # what was read back is already in the file
        run.locked[:] = infer_locked(state)
        self.apply(session, t)
        dirty = state.take_dirty()
        run.displaced_tiles.update((r, c) for (k, r, c), what in dirty.items() if k == 0 and POINTS in what)
        writer.write_frame(t, dirty)
        run.locked_saved[:] = False  # the first checkpoint records every lock read back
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
        self._written_back()
        if self.first < len(session.frames):
            session.writer.samples_written += keep_gaps(session.writer.layer, self._gaps,
                                                        session.frames[self.first])

    def apply(self, session, t: float, rp=None) -> bool:
        """Make the edits at frame ``t`` (if any) the state; True when there were some.
        With settling on (``rp``, the rules' parameters), settling acts around the edited
        tiles from then on, as around a collider's work."""
        fe = self.edits.frames.get(t)
        if fe is None:
            return False
        apply_edits(session.state, session.run.locked, fe)
        session.run.windows = {}  # every collider is tested at the next frame: the edit may undo its work
        if rp is not None and settle.settles(rp):
            g, reach = session.state.grid, settle.settle_reach(session.state.grid, rp)
            for r, c in {(r, c) for _, r, c in fe.opacity} | set(fe.heights):
                j0, j1, i0, i1 = g.tile_faces(r, c)
                rows, cols = g.tiles_of_vertices(max(j0 - reach, 0), min(j1 + 1 + reach, g.nv + 1),
                                                 max(i0 - reach, 0), min(i1 + 1 + reach, g.nu + 1))
                session.run.active.update((a, b) for a in rows for b in cols)
        return True

    def fail(self, session, exc: BaseException) -> BaseException:
        """A re-bake that stops or fails leaves OUT as it was. Stopped after a checkpoint,
        it keeps its partial file, which the same re-bake run again continues; otherwise
        the partial file goes."""
        self._written_back()
        if not self._copied:  # a partial file that is not ours: kept
            session.writer.abort(keep=True)
            return exc
        finished = isinstance(exc, WriteError) and exc.kept  # complete, only the move failed
        partial = session.writer.partial
        saved = None
        if isinstance(exc, Interrupted) and os.path.isfile(partial):
            try:
                saved = read_record(partial)
            except ResumeError:
                saved = None
        session.writer.abort(keep=finished or saved is not None)
        if isinstance(exc, CoverChangedError) and exc.time in self.edits.frames:
            return UsageError(f"the edits @{self.edits.path}@ at frame {exc.time:g} change "
                              f"<{contract.tile_path(exc.layer, exc.row, exc.col)}> beside the tiles they edit, "
                              f"which no collider reaches (@{self.output}@ holds it under its rest cover): keep "
                              f"sculpted points two vertices from the tiles without meshes; @{self.output}@ is as "
                              f"it was")
        if isinstance(exc, Interrupted):
            held = (f"; its partial re-bake @{partial}@ holds frames up to {saved['last_frame']:g}: run "
                    f"the same re-bake again to continue it") if saved else ": run the re-bake again"
            return Interrupted(f"stopped by {signal.Signals(exc.signum).name}; @{self.output}@ is as "
                               f"it was{held}", signum=exc.signum)
        return exc


def _recorded(bake, key: str):
    """The ground prim's ``layeredGround`` customData ``key`` in a bake, or None."""
    prim = bake.layer.GetPrimAtPath(contract.GROUND_PATH)
    return dict(prim.customData).get(contract.CUSTOM_DATA_KEY, {}).get(key) if prim else None


def _collider_rules(bake) -> dict:
    """The colliders' own rule parameters a bake records (contract v8), by path; empty when none."""
    text = _recorded(bake, contract.COLLIDER_RULES)
    return json.loads(text) if text else {}


def _rules_difference(theirs: dict, mine: dict) -> str:
    """The first collider parameter a bake's record (``theirs``) holds otherwise than this one's."""
    for path in sorted(set(theirs) | set(mine)):
        a, b = theirs.get(path, {}), mine.get(path, {})
        for name in sorted(set(a) | set(b)):
            if a.get(name) != b.get(name):
                was = "none" if name not in a else _shown(a[name])
                now = "none" if name not in b else _shown(b[name])
                return (f"it was baked with <{path}>.layeredGround:{name} = {was}, not {now} (a collider's "
                        f"own rule parameters are part of the bake's settings): bake it again")
    return "its colliders' own rule parameters differ"


def _shown(v) -> str:
    """A recorded value as text: numbers as %g, keys as their (time: value) pairs."""
    if isinstance(v, dict) and "keyed" in v:
        return "keys " + ", ".join(f"{t:g}: {_shown(x)}" for t, x in v["keyed"])
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, list):
        return "[" + ", ".join(_shown(x) for x in v) + "]"
    return str(v)


def _write_back(path: str | os.PathLike) -> threading.Thread:
    """Start writing the copy of OUT at ``path`` to disk (an fsync, in a thread of its own),
    while the frames after the edit are baked. The final save fsyncs the partial file before
    it is moved onto OUT; it then waits only for the bytes the re-bake wrote, not for the
    copy's. A failure here is not raised: that fsync meets it again, and says it."""
    def sync() -> None:
        try:
            fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:
            return
        try:
            os.fsync(fd)
        except OSError:
            pass
        finally:
            os.close(fd)

    thread = threading.Thread(target=sync, name="usdlayer-write-back", daemon=True)
    thread.start()
    return thread


def note(edits: EditSet, output: str) -> str:
    """The line a re-bake ends with: the edits layer would still override OUT."""
    frames = ", ".join(f"{t:g}" for t in edits.frames) or "none"
    return (f"the edits layer @{edits.path}@ still holds its values at every frame when composed over "
            f"@{output}@ (edited frames: {frames}; OUT now holds them at those frames): mute or "
            f"remove it from the shot")

