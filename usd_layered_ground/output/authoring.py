"""Authoring a bake's samples into its partial file: the half of the writer that
touches USD (:class:`Author`), run in the bake's own process or in a writer
process beside it (:mod:`.writer_proc`). Both run this same code on the same
messages, so the two give the same file by construction.

:class:`.writer.Writer` makes each frame's values as numpy arrays and keeps the
held-key books; it hands the author one *frame*: a list of *ops*, one per tile
and state kind, ``(key, kind, mode, last, values)``, where ``mode`` is
:data:`NEW` (the tile's first sample of that kind: its attributes are made,
with a rest key at ``t - 1`` after the first frame), :data:`GAP` (a held key at
``t - 1``, a copy of the sample at ``last``, for every float attribute) or
:data:`GO` (just the sample), and ``values`` one array per attribute of the
kind (:func:`kind_attrs`), or None for the rest class's value of that tile.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Vt

from ..core.state import NORMALS, OPACITY, POINTS, REFINED
from ..errors import WriteError, tf_reason
from ..usd import contract as C
from ..usd import tokens
from . import journal
from . import partial as partial_io

GO, NEW, GAP = 0, 1, 2  #: an op's mode (module docstring)

_T = Sdf.ValueTypeNames
#: What each kind of state writes: [(key, attribute, type)]; OPACITY's follows the hole form.
_KIND_ATTRS = {
    NORMALS: ((NORMALS, tokens.NORMALS, _T.Normal3fArray),),
    POINTS: ((POINTS, tokens.POINTS, _T.Point3fArray), ("extent", tokens.EXTENT, _T.Float3Array)),
}
_HOLE_ATTRS = {
    "opacity": ((OPACITY, tokens.OPACITY, _T.FloatArray), ("holes", tokens.HOLES, _T.IntArray)),
    "topology": (("counts", tokens.COUNTS, _T.IntArray), ("indices", tokens.INDICES, _T.IntArray)),
}
#: The Vt array each attribute type is authored as, from numpy
_VT = {str(_T.FloatArray): Vt.FloatArray, str(_T.IntArray): Vt.IntArray, str(_T.Normal3fArray): Vt.Vec3fArray,
       str(_T.Point3fArray): Vt.Vec3fArray, str(_T.Float3Array): Vt.Vec3fArray,
       str(_T.TexCoord2fArray): Vt.Vec2fArray}


def kind_attrs(kind: str, holes: str, uvs: bool) -> tuple:
    """The (key, attribute, type) a state kind writes in hole form ``holes``."""
    if kind == REFINED:  # a refined top-layer tile's mesh (contract v6)
        return _HOLE_ATTRS["topology"] + ((("st", tokens.ST, _T.TexCoord2fArray),) if uvs else ())
    if kind != OPACITY:
        return _KIND_ATTRS[kind]
    if holes == "both":
        return _HOLE_ATTRS["opacity"] + _HOLE_ATTRS["topology"]
    return _HOLE_ATTRS[holes]


class Author:
    """Authors frames into a partial file's layer and saves its checkpoints.

    partial : the partial file; holes, uvs : the bake's hole form and whether it writes UVs
    first : the bake's first frame (a sample after it gets a rest key)
    """

    def __init__(self, partial: str | os.PathLike, holes: str, uvs: bool, first: float, layers: int):
        self.partial, self.holes, self.uvs, self.first, self.layers = Path(partial), holes, uvs, first, layers
        self.crate = self.partial.suffix.lower() in (".usdc", ".usd")
        self.layer: Sdf.Layer | None = None
        self._paths: dict[tuple, Sdf.Path] = {}
        self._specs: dict[str, Sdf.PrimSpec] = {}
        self._by_kind: dict[tuple, tuple] = {}  #: (tile, kind): its attributes' paths (:meth:`_kind_paths`)
        self._rest: dict[tuple, object] = {}  #: (row, column, attribute): the rest class's value
        self._attrs = {kind: kind_attrs(kind, holes, uvs) for kind in (OPACITY, NORMALS, POINTS, REFINED)}
        #: per kind: (attribute, Vt array type) of each of its attributes, in order
        self._vt = {kind: tuple((prop, _VT[str(typ)]) for _, prop, typ in attrs) for kind, attrs in self._attrs.items()}
        self._commit: threading.Thread | None = None  #: the last save's commit, running (:meth:`save`)
        self._failed: str | None = None  #: why that commit failed

    def attach(self, layer: Sdf.Layer) -> None:
        """Author into ``layer`` (the partial file, open in this process)."""
        self.layer = layer
        self._layer_specs = [layer.GetPrimAtPath(C.layer_path(k)) for k in range(self.layers)]
        self._paths.clear()
        self._specs.clear()
        self._by_kind.clear()
        self._rest.clear()

    def open(self) -> None:
        """Open the partial file from disk, without any sample after its resume record's
        last frame (a writer process's start, or continuing it)."""
        layer = partial_io.reopen(self.partial)
        spec = layer.GetPrimAtPath(C.RESUME_PATH)
        record = partial_io.record_of(layer) if spec else None
        if record is not None:
            erase_after(layer, float(record["last_frame"]))
        self.attach(layer)

    # --- frames ------------------------------------------------------------------
    def _spec(self, key: tuple[int, int, int], prop: str) -> Sdf.PrimSpec:
        """The spec of tile ``key`` that holds attribute ``prop``: its ``over`` in
        its layer, or in a ``holes`` variant (holes "both"), made when missing
        (an earlier bake's tile may have one here already). A tile spec of the
        topology form holds a constant displayOpacity of 1 as well."""
        k, r, c = key
        where = C.form_tile_path(self.holes, k, r, c, prop)
        spec = self._specs.get(where)
        if spec is None:
            spec = self.layer.GetPrimAtPath(where)
            if spec is None:
                spec = (Sdf.PrimSpec(self._layer_specs[k], C.tile_name(r, c), Sdf.SpecifierOver)
                        if where == C.tile_path(k, r, c) else Sdf.CreatePrimInLayer(self.layer, where))
            self._specs[where] = spec
        if prop == tokens.COUNTS and self.holes != "opacity":
            # (it may hold the rest value already, given to override an earlier bake)
            a = spec.attributes.get(tokens.OPACITY) or Sdf.AttributeSpec(spec, tokens.OPACITY, _T.FloatArray)
            if not (a.HasInfo("interpolation") and a.GetInfo("interpolation") == "constant"):
                a.SetInfo("interpolation", "constant")
                a.default = Vt.FloatArray([1.0])
        return spec

    def _path(self, key: tuple[int, int, int], prop: str) -> Sdf.Path:
        got = self._paths.get((key, prop))
        if got is None:
            got = self._paths[(key, prop)] = Sdf.Path(C.form_tile_path(self.holes, *key, prop)).AppendProperty(prop)
        return got

    def _kind_paths(self, key: tuple[int, int, int], kind: str) -> tuple:
        """The paths of tile ``key``'s attributes of ``kind``, in :func:`kind_attrs` order."""
        got = self._by_kind.get((key, kind))
        if got is None:
            got = self._by_kind[(key, kind)] = tuple(self._path(key, prop) for _, prop, _ in self._attrs[kind])
        return got

    def _rest_value(self, key: tuple[int, int, int], prop: str):
        """The rest class's value of attribute ``prop`` of tile ``key``'s row and column."""
        where = (key[1], key[2], prop)
        got = self._rest.get(where)
        if got is None:
            got = self._rest[where] = self.layer.GetAttributeAtPath(
                f"{C.rest_tile_path(key[1], key[2])}.{prop}").default
        return got

    def frame(self, t: float, ops: list) -> None:
        """Author one frame's ops (module docstring), in one change block."""
        layer, vts, by_kind = self.layer, self._vt, self._by_kind
        put = layer.SetTimeSample
        with Sdf.ChangeBlock():
            for key, kind, mode, last, values in ops:
                paths = by_kind.get((key, kind)) or self._kind_paths(key, kind)
                if mode == NEW:
                    for p, (_, prop, typ) in zip(paths, self._attrs[kind]):
                        spec = self._spec(key, prop)
                        if spec.attributes.get(prop) is None:
                            Sdf.AttributeSpec(spec, prop, typ)
                        if t > self.first:
                            put(p, t - 1, self._rest_value(key, prop))
                elif mode == GAP:
                    for p, (_, _, typ) in zip(paths, self._attrs[kind]):
                        if typ != _T.IntArray:  # int arrays hold without a held key
                            put(p, t - 1, layer.QueryTimeSample(p, last))
                for p, (prop, vt), value in zip(paths, vts[kind], values):
                    # (None: the rest class's value of the tile)
                    put(p, t, self._rest_value(key, prop) if value is None else vt.FromNumpy(value))

    # --- saves -------------------------------------------------------------------
    def checkpoint(self, record: dict, displacement: dict, locked: dict, more: dict | None) -> None:
        """Save what is authored so far with its resume record (:func:`.partial.write_record`)."""
        partial_io.write_record(self.layer, record, displacement=displacement, locked=locked, more=more)
        self.save()

    def save(self, then=None) -> None:
        """Save the partial file, crash-consistently (:mod:`.journal`): a crate file's
        tail is journaled first, and the journal removed once the save is fsynced. That
        commit runs in a thread of its own while the bake goes on (:meth:`sync` waits
        for it; the next save does first); a final save, with ``then`` (the move of a
        finished bake), commits after ``then``, at once. A failed save rolls the file
        back to its last save and raises WriteError."""
        self.sync()  # the last save durable, its journal gone
        partial = self.partial
        with partial_io.SignalsHeld():  # (the commit's thread starts with them held too)
            old = journal.crate_tail(partial) if self.crate else None
            try:
                journaled = old is not None and journal.begin(partial)
            except OSError as exc:
                raise WriteError(f"cannot save @{partial}@: cannot write its journal "
                                 f"@{journal.journal_path(partial)}@: {exc.strerror or exc}") from None
            try:
                ok, reason = self.layer.Save(), "USD could not save it"
            except Tf.ErrorException as exc:
                ok, reason = False, tf_reason(exc)
            if ok and journaled:
                journal.point("saved", partial, old[1:])
            if not ok:
                self._roll_back(journaled)
                raise WriteError(f"cannot save @{partial}@: {reason}")
            if not journaled:
                if then is not None:
                    then()
                return
            if then is None:
                self._commit = threading.Thread(target=self._durable, name="usdlayer-commit")
                self._commit.start()
                return
            try:
                journal.sync(partial)
            except OSError as exc:
                self._roll_back(journaled)
                raise WriteError(f"cannot save @{partial}@: {exc.strerror or exc}") from None
            journal.point("synced")
            try:
                then()
                journal.point("moved")
            finally:
                journal.drop(partial)

    def _durable(self) -> None:
        """The commit of a save (its thread): fsync the partial file, then drop its journal."""
        try:
            journal.sync(self.partial)
            journal.point("synced")
            journal.drop(self.partial)
        except OSError as exc:
            self._failed = exc.strerror or str(exc)

    def sync(self) -> None:
        """Wait for the last save's commit; a commit that failed (the partial file could
        not be fsynced) rolls the file back to the save before and raises WriteError."""
        commit, self._commit = self._commit, None
        if commit is not None:
            commit.join()
        failed, self._failed = self._failed, None
        if failed is not None:
            self._roll_back(True)
            raise WriteError(f"cannot save @{self.partial}@: {failed}")

    def _roll_back(self, journaled: bool) -> None:
        if journaled:
            try:
                journal.rollback(self.partial)
            except OSError:
                pass  # the journal stays: the next run rolls it back

    def finish(self, out: str | os.PathLike, compact_over: int | None) -> None:
        """Drop the resume record, save, compact when larger than ``compact_over``
        bytes, and move the partial file onto ``out``. Until it is moved, the journal
        of the last save holds the last checkpoint (a compacted file, written whole
        and renamed into place, needs none)."""
        partial_io.drop_record(self.layer)
        compact = compact_over is not None and self.crate
        self.save(then=None if compact else lambda: self._move(out))
        self.sync()  # (a compacted file is written anew: the save before it durable first)
        if compact and os.path.getsize(self.partial) > compact_over:
            with partial_io.SignalsHeld():  # written whole beside itself, then renamed over it
                try:
                    self.layer.Export(str(self.partial))
                except Tf.ErrorException:
                    pass  # the saved file is complete: moved as it is
        if compact:
            self._move(out)

    def _move(self, out: str | os.PathLike) -> None:
        try:
            os.replace(self.partial, out)
        except OSError as exc:
            raise WriteError(f"cannot move @{self.partial}@ onto @{out}@: {exc.strerror or exc}; "
                             f"the complete bake is left in @{self.partial}@", kept=True) from None


def erase_after(layer: Sdf.Layer, last: float) -> None:
    """Erase every time sample after ``last`` (none, unless the file was tampered with)."""
    paths: list[Sdf.Path] = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: paths.append(p) if p.IsPropertyPath() else None)
    for p in paths:
        for t in layer.ListTimeSamplesForPath(p):
            if t > last:
                layer.EraseTimeSample(p, t)
