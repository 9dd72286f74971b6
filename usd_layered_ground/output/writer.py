"""Writing the layer stack's samples: the USD output contract v6 (docs/output.md).

The output layer sublayers the input by a relative path. Under
``/LayeredGround``, the class ``Rest`` holds every tile's rest state once,
and one Xform per layer inherits it, offset down by its own translate. A tile
gets an ``over`` in its layer only when it first changes; per frame only the
tiles the state reports dirty get samples. An attribute's first sample after
the first frame comes with a *rest key* at ``t - 1``, and a float attribute
that changes again after a gap gets a *held key* at ``t - 1``, a copy of its
old value, so linear interpolation never blends across the gap.

The bake writes to a partial file beside OUT and moves it into place when it
is complete, so a failed bake never leaves a half-written OUT.

Checkpoints and resume. Every ``save_every`` frames, or sooner once ``save_mib``
MiB of samples are unsaved, the partial file is saved,
with a *resume record*: an ``over`` prim ``</LayeredGroundResume>`` (never
part of OUT: :meth:`Writer.finish` removes it) whose ``customData`` holds the
last complete frame, the input's fingerprint, the settings and the running
totals as JSON, and whose attributes hold what the contract's float32 samples
cannot give back exactly: each top-layer tile's float64 displacement and its
rim-locked vertices, written only for the tiles that changed since the last
checkpoint. Everything else is read back from the samples themselves
(:meth:`Writer.resume`). A crate save appends in place, its old tail journaled
beside the file until the save is durable (:mod:`.journal`): a save that fails
(disk full) or is cut short (the process killed) is rolled back to the last
checkpoint.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Iterator

import numpy as np
from pxr import Sdf

from ..core import cover, fixed
from ..core.grid import column_bounds, faces_present
from ..core.refined_mesh import coarse_of
from ..core.state import NORMALS, OPACITY, POINTS, REFINED
from ..errors import CoverChangedError, ResumeError, WriteError
from ..usd import contract as C
from ..usd import tokens
from . import journal
from . import partial as partial_io
from .authoring import GAP, GO, NEW, Author, kind_attrs
from .layout import LayerStack
from .refined import refined_values
from .tile_values import hole_values, normals_values

#: displayOpacity of each stored uint8 opacity, value / 255 in float32, for a refined
#: tile's values (:func:`.refined.refined_values`; the others: :mod:`.tile_values`)
_OPACITY_LUT = np.arange(256, dtype=np.float32) / np.float32(255)


@dataclass
class TileState:
    """One tile as the partial file holds it at its last complete frame.

    opacity : (fh, fw) uint8 — 255 opaque, 0 carved; None: never sampled (at rest)
    normals : (fh + 1, fw + 1, 3) float32 — ground-frame unit normals; None: at rest
    points : (fh + 1, fw + 1, 3) float32 — tile-local stage-axis points (the top layer's, and a
        lower layer's in a bake with outline 'contour'); None: at rest
    """

    layer: int
    row: int
    col: int
    opacity: np.ndarray | None
    normals: np.ndarray | None
    points: np.ndarray | None


class Writer(LayerStack):
    """Authors the layered ground into a new layer, frame by frame.

    It makes each frame's values (numpy arrays) and keeps the held-key books;
    its author (:class:`.authoring.Author`) authors and saves them, in this
    process, or in a writer process beside it when ``proc`` is given
    (:class:`.writer_proc.WriterProcess`): the same code on the same values.
    """

    def __init__(self, *args, proc=None, **kw):
        super().__init__(*args, **kw)
        #: the writer process that authors and saves, or None: this process does
        self.proc = proc
        self.author = proc or Author(self.partial, self.holes, self.rest.uvs, self.frames[0], self.grid.layers)
        # per kind, once: its attributes, and which of them are float arrays (the ones a gap keys)
        self._books = {}
        for kind in (OPACITY, NORMALS, POINTS, REFINED):
            attrs = self.kind_attrs(kind)
            self._books[kind] = (len(attrs), [typ != Sdf.ValueTypeNames.IntArray for _, _, typ in attrs])

    def kind_attrs(self, kind: str) -> tuple:
        """The (key, attribute, type) a state kind writes in this bake's hole form."""
        return kind_attrs(kind, self.holes, self.rest.uvs)

    def begin(self) -> None:
        """Create the partial file with the layout (:meth:`.layout.LayerStack.begin`); a
        writer process continues it from disk, so it is saved first."""
        super().begin()
        if self.proc is None:
            self.author.attach(self.layer)
            return
        layout = Author(self.partial, self.holes, self.rest.uvs, self.frames[0], self.grid.layers)
        layout.attach(self.layer)
        layout.save()
        layout.sync()  # durable, its journal gone, before the writer process takes the file over
        self.proc.open(self.partial, self.holes, self.rest.uvs, self.frames[0], self.grid.layers)

    def reopen(self) -> None:
        """Open the partial file again, to continue it (``--resume``)."""
        self.layer = partial_io.reopen(self.partial)
        if self.proc is None:
            self.author.attach(self.layer)
        else:  # (it drops any sample after the record's last frame, as :meth:`tiles` does here)
            self.proc.open(self.partial, self.holes, self.rest.uvs, self.frames[0], self.grid.layers)

    def _op(self, key: tuple[int, int, int], kind: str, t: float, values: tuple, sizes: tuple) -> tuple:
        """The author's op for a tile's sample of ``kind`` at t (:mod:`.authoring`), and its
        books: an attribute sampled for the first time after the first frame gets a
        *rest key* at t - 1, a copy of the rest class's value, so that every frame
        before t, int arrays included, reads the rest state; after that, a float
        attribute that changes after a gap gets a held key at t - 1. The save budget
        counts a rest or held key as the size of the sample it comes before.

        values : one array (None: the rest class's value) per attribute, in :meth:`kind_attrs`
            order; sizes : the bytes of each
        """
        books = self._last[kind]
        last = books[key]
        books[key] = t
        if kind == POINTS and key[0]:  # a lower layer's points (outline 'contour'), and its key before
            self.lower_points_samples += 1 if last >= t - 1 or last == -np.inf and t <= self.frames[0] else 2
        if last >= t - 1:  # (the common case: sampled at the frame before)
            self.samples_written += len(values)
            self.unsaved_bytes += sum(sizes)
            return key, kind, GO, last, values
        count, floats = self._books[kind]
        nbytes = sum(sizes)
        if last == -np.inf:
            mode = NEW
            keys = (count, nbytes) if t > self.frames[0] else (0, 0)
        else:
            mode = GAP
            floats = [n for f, n in zip(floats, sizes) if f]
            keys = (len(floats), sum(floats))
        self.samples_written += count + keys[0]
        self.unsaved_bytes += nbytes + keys[1]
        return key, kind, mode, last, values

    def write_frame(self, t: float, dirty: dict[tuple[int, int, int], set[str]]) -> None:
        """Hand the author the samples at time t of the tiles that changed (see :meth:`_op`).

        The values are made per kind for every tile at once (:mod:`.tile_values`),
        then authored tile by tile in one change block.
        """
        items = sorted(dirty.items())
        if self.reached is not None:
            self._check_reached(t, items)
        # a refined top-layer tile (contract v6) is written on its own (:meth:`_refined_ops`)
        fine = self.state.fine is not None
        refined = {key for key, _ in items if key[0] == 0 and self.state.refined(key[1], key[2])} if fine else ()
        holes = hole_values(self.state, self.rest, self.holes,
                            [key for key, what in items if OPACITY in what and key not in refined])
        normals = normals_values(self.state, self.rest,
                                 [key for key, what in items if NORMALS in what and key not in refined])
        ops = []
        op = self._op
        outlined = self.state.outline is not None  # (a lower layer's points move too: contract v9)
        for key, what in items:
            if key in refined:
                ops += self._refined_ops(key, what, t)
                continue
            if OPACITY in what:
                ops.append(op(key, OPACITY, t, *holes[key]))
            if NORMALS in what:
                ops.append(op(key, NORMALS, t, *normals[key]))
            if POINTS in what and (key[0] == 0 or outlined):
                pts = self._points(*key)
                ext = np.stack(column_bounds(pts))
                ops.append(op(key, POINTS, t, (pts, ext), (12 * len(pts), 12 * len(ext))))
        self.author.frame(t, ops)

    def _check_reached(self, t: float, items: list) -> None:
        """WriteError when a tile under the rest cover changed: the reach missed it."""
        keys = np.array([key for key, _ in items], dtype=np.int64).reshape(-1, 3)
        outside = ~self.reached[keys[:, 1], keys[:, 2]]
        if outside.any():
            k, r, c = keys[np.flatnonzero(outside)[0]].tolist()
            raise CoverChangedError(f"<{C.tile_path(k, r, c)}> changes at frame {t:g}, but no collider reaches "
                                    f"it over the shot: the layout holds it under the rest cover (contract v7)",
                                    layer=k, row=r, col=c, time=t)

    def _refined_ops(self, key: tuple[int, int, int], what: set[str], t: float) -> list[tuple]:
        """A refined top-layer tile's samples (:mod:`.refined`): its mesh once, when it
        refines, then what changed, every array of the refined length."""
        values = refined_values(self.state, self.rest, key[1], key[2], what, _OPACITY_LUT)
        ops = []
        for kind in (REFINED, OPACITY, NORMALS, POINTS):
            if kind in what:
                arrays = tuple(values[name] for name, _, _ in self.kind_attrs(kind))
                ops.append(self._op(key, kind, t, arrays, tuple(a.nbytes for a in arrays)))
        return ops

    def checkpoint(self, record: dict, *, displacement: dict[tuple[int, int], np.ndarray],
                   locked: dict[tuple[int, int], np.ndarray], more: dict | None = None) -> None:
        """Save what is authored so far, with the resume record of the frames it holds.

        Crate saves append, so RAM stays bounded; a text partial is rewritten whole.
        Either way a kill at any moment leaves the last checkpoint (:mod:`.journal`).
        A writer process saves it while this process goes on (:meth:`sync` waits).

        record : JSON-able — the last complete frame, fingerprints, running totals
        displacement : {(row, col): (fh + 1, fw + 1) float64} — top-layer tiles
            whose displacement changed since the last checkpoint, stage units
        locked : {(row, col): (fh + 1, fw + 1) bool} — top-layer tiles whose
            rim-locked vertices changed since the last checkpoint
        """
        self.author.checkpoint(record, displacement, locked, more)
        self.unsaved_bytes = 0

    #: a crate partial file larger than this many bytes once complete is written anew,
    #: compactly, before its move (a re-bake's: its trimmed samples are dead bytes); None: never
    compact_over: int | None = None

    def finish(self) -> None:
        """Drop the resume record, save, and move the partial file onto OUT."""
        self.author.finish(self.out, self.compact_over)
        self.halt()

    def sync(self) -> None:
        """Wait until the writer process has authored and saved everything handed to it,
        durably; raise its error (WriteError). In-process, wait for the last save's commit."""
        if self.proc is not None:
            self.proc.sync()
        else:
            self.author.sync()  # the last save's commit (:meth:`.authoring.Author.save`)

    def halt(self) -> None:
        """Stop the writer process, saving nothing more, and wait for it to end; a save it
        was killed in (or one whose rollback failed) is rolled back to its last checkpoint
        (:meth:`recover`)."""
        try:
            if self.proc is not None:
                self.proc.halt()
            else:
                self.author.sync()
        except WriteError:
            pass  # (rolled back)
        try:
            self.recover()
        except WriteError:
            pass  # the journal stays: the next run rolls the file back

    def recover(self) -> None:
        """Roll the partial file back to its last checkpoint when a save was cut short
        (the process killed): the journal beside it (:mod:`.journal`) holds it. Raises
        WriteError when the file cannot be written."""
        try:
            journal.rollback(self.partial)
        except OSError as exc:
            raise WriteError(f"cannot roll @{self.partial}@ back to its last checkpoint from "
                             f"@{journal.journal_path(self.partial)}@: {exc.strerror or exc}") from None

    def abort(self, *, keep: bool = False) -> None:
        """Let go of the partial file (the writer process ends first); remove it unless ``keep``."""
        self.halt()
        self.stage = None
        self.layer = None
        if self.proc is None:
            self.author.layer = None  # the partial file's layer goes (a new run may create it anew)
        if keep:
            return
        for path in (self.partial, journal.journal_path(self.partial)):
            try:
                if os.path.lexists(path):
                    path.unlink()
            except OSError:
                pass

    def _layout_probe(self) -> str:
        """A prim every partial file of this layout holds: the last rest tile, or the
        last cover block of a sparse one."""
        g = self.grid
        if self.reached is None:
            return C.rest_tile_path(g.tiles_v - 1, g.tiles_u - 1)
        br, bc = cover.blocks(g, self.reached)[-1][:2]
        return C.cover_path(br, bc)

    def tiles(self, last: float) -> Iterator[TileState]:
        """Every tile the reopened partial file holds a spec of, at its last sample
        (at most ``last``). Tiles without one are at rest.

        Sets up the held-key bookkeeping as if this writer had written those
        samples. Samples after ``last`` (none, unless the file was tampered
        with) are erased. Raises ResumeError when the file's layout is not
        this version's.
        """
        layer, path = self.layer, str(self.partial)
        g = self.grid
        R = self._R.astype(np.float32)
        outlined = self.state.outline is not None  # (lower layers' points: contract v9)
        self._layer_specs = []
        for k in range(g.layers):
            spec = layer.GetPrimAtPath(C.layer_path(k))
            if spec is None or not layer.GetPrimAtPath(self._layout_probe()):
                raise ResumeError(f"the partial bake @{path}@ lacks <{C.layer_path(k)}> or its rest "
                                  f"tiles; it is damaged or from another version")
            self._layer_specs.append(spec)
        for k in range(g.layers):
            holders = [self._layer_specs[k]]
            if self.holes == "both":
                for form in C.HOLES_VARIANTS:
                    where = C.variant_tile_path(form, k, 0, 0).rsplit("/", 1)[0]
                    spec = layer.GetPrimAtPath(where)
                    if spec is None:
                        raise ResumeError(f"the partial bake @{path}@ lacks <{where}>; it is damaged "
                                          f"or from another version")
                    holders.append(spec)
            names = sorted({child.name for spec in holders for child in spec.nameChildren})
            for tile_name in names:
                rc = C.parse_tile_name(tile_name)
                if rc is None or not (0 <= rc[0] < g.tiles_v and 0 <= rc[1] < g.tiles_u):
                    raise ResumeError(f"the partial bake @{path}@ holds <{C.layer_path(k)}/{tile_name}>, "
                                      f"which is no tile of this grid; it is damaged or from another bake")
                r, c = rc
                j0, j1, i0, i1 = g.tile_faces(r, c)
                key = (k, r, c)
                paths = {}
                values = {}
                for kind in (OPACITY, NORMALS, POINTS, REFINED):
                    if kind == REFINED and (k or self.holes != "opacity") or kind == POINTS and k and not outlined:
                        continue
                    attrs = self.kind_attrs(kind)
                    first = tokens.INDICES if kind == OPACITY and self.holes == "topology" else attrs[0][1]
                    main = Sdf.Path(C.form_tile_path(self.holes, k, r, c, first)).AppendProperty(first)
                    spec = layer.GetAttributeAtPath(main)
                    if spec is None or (spec.HasDefaultValue() and not layer.ListTimeSamplesForPath(main)):
                        continue  # never sampled (a default only overrides an earlier bake)
                    for name, prop, _ in attrs:
                        p = paths[name] = Sdf.Path(C.form_tile_path(self.holes, k, r, c, prop)).AppendProperty(prop)
                        for t in layer.ListTimeSamplesForPath(p):
                            if t > last:
                                layer.EraseTimeSample(p, t)
                    times = layer.ListTimeSamplesForPath(main)
                    if not times:
                        raise ResumeError(f"the partial bake @{path}@ has no sample of <{main}> up to "
                                          f"time {last:g}; it is damaged")
                    self._last[kind][key] = times[-1]
                    values[kind] = np.asarray(layer.QueryTimeSample(main, times[-1]))
                opacity = normals = points = None
                if REFINED in values:  # a refined tile (contract v6): its opacity on the carving grid;
                    # its carving grid's normals and heights are in the resume record (.refined_io)
                    idx = layer.QueryTimeSample(paths["indices"], self._last[REFINED][key])
                    values = {OPACITY: coarse_of(values[OPACITY], j1 - j0, i1 - i0, faces=True, indices=idx)} \
                        if OPACITY in values else {}
                if OPACITY in values and self.holes == "topology":
                    opacity = np.where(faces_present(values[OPACITY], j1 - j0, i1 - i0), 255, 0).astype(np.uint8)
                elif OPACITY in values:
                    opacity = np.rint(values[OPACITY].astype(np.float64) * 255).astype(np.uint8).reshape(
                        j1 - j0, i1 - i0)
                if NORMALS in values:
                    # Written as n @ R.T with R a signed permutation: this undoes it exactly.
                    normals = fixed.transform(values[NORMALS].reshape(-1, 3), R.T).astype(np.float32).reshape(
                        j1 - j0 + 1, i1 - i0 + 1, 3)
                if POINTS in values:
                    points = values[POINTS].astype(np.float32).reshape(j1 - j0 + 1, i1 - i0 + 1, 3)
                yield TileState(k, r, c, opacity, normals, points)

    def resume_arrays(self) -> tuple[dict[tuple[int, int], np.ndarray], dict[tuple[int, int], np.ndarray]]:
        """The exact top-layer state saved with the resume record (see :func:`.partial.resume_arrays`)."""
        return partial_io.resume_arrays(self.layer, self.grid)

    def _points(self, k: int, r: int, c: int) -> np.ndarray:
        """(N, 3) float32 — the points of the ground's tile (r, c) of layer k as written from the
        state: the top layer's displaced, a lower layer's at rest (its frame is offset down), the
        vertices :mod:`..core.outline` moved where they are (tile-local: :mod:`.rest_tiles`)."""
        state = self.state
        if k == 0:
            h = state.top_heights_tile(r, c)
        else:
            j0, j1, i0, i1 = state.tile_faces(r, c)
            h = state.rest[j0:j1 + 1, i0:i1 + 1]
        return self.rest.points(r, c, h, state.outline_tile(k, r, c))

    def expected_points(self, k: int, r: int, c: int) -> np.ndarray:
        """(fh + 1, fw + 1, 3) float32 — layer k's points of a tile, as written from the state."""
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        return self._points(k, r, c).reshape(j1 - j0 + 1, i1 - i0 + 1, 3)
