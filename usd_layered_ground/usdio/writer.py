"""Writing the layer stack's samples: the USD output contract v6 (see README).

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
(:meth:`Writer.resume`). A crate save appends in place; if it fails (disk
full), the file is rolled back to its last checkpoint (:func:`_crate_snapshot`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Iterator

import numpy as np
from pxr import Sdf, Tf, Vt

from ..core.grid import column_bounds, faces_present
from ..core.refined_mesh import coarse_of
from ..core.state import NORMALS, OPACITY, POINTS, REFINED
from ..errors import ResumeError, WriteError, tf_reason
from . import partial as partial_io
from . import contract as C
from . import tokens
from .layout import LayerStack
from .refined_io import refined_values
from .tile_values import hole_values, normals_values

#: displayOpacity of each stored uint8 opacity, value / 255 in float32, for a refined
#: tile's values (:func:`.refined_io.refined_values`; the others: :mod:`.tile_values`)
_OPACITY_LUT = np.arange(256, dtype=np.float32) / np.float32(255)

#: Bytes per element of the arrays the writer authors, for the save budget.
_ITEM_BYTES = {Vt.FloatArray: 4, Vt.IntArray: 4, Vt.Vec3fArray: 12, Vt.Vec2fArray: 8}


@dataclass
class TileState:
    """One tile as the partial file holds it at its last complete frame.

    opacity : (fh, fw) uint8 — 255 opaque, 0 carved; None: never sampled (at rest)
    normals : (fh + 1, fw + 1, 3) float32 — ground-frame unit normals; None: at rest
    points : (fh + 1, fw + 1, 3) float32 — tile-local stage-axis points (top layer only); None: at rest
    """

    layer: int
    row: int
    col: int
    opacity: np.ndarray | None
    normals: np.ndarray | None
    points: np.ndarray | None


class Writer(LayerStack):
    """Authors the layered ground into a new layer, frame by frame."""

    #: What each kind of state writes: (state kind, [(key, attribute, type)]);
    #: what OPACITY writes follows the hole form (:data:`_HOLE_ATTRS`).
    _KIND_ATTRS = {
        NORMALS: ((NORMALS, tokens.NORMALS, Sdf.ValueTypeNames.Normal3fArray),),
        POINTS: ((POINTS, tokens.POINTS, Sdf.ValueTypeNames.Point3fArray),
                 ("extent", tokens.EXTENT, Sdf.ValueTypeNames.Float3Array)),
    }
    _HOLE_ATTRS = {
        "opacity": ((OPACITY, tokens.OPACITY, Sdf.ValueTypeNames.FloatArray),
                    ("holes", tokens.HOLES, Sdf.ValueTypeNames.IntArray)),
        "topology": (("counts", tokens.COUNTS, Sdf.ValueTypeNames.IntArray),
                     ("indices", tokens.INDICES, Sdf.ValueTypeNames.IntArray)),
    }

    def kind_attrs(self, kind: str) -> tuple:
        """The (key, attribute, type) a state kind writes in this bake's hole form."""
        if kind == REFINED:  # a refined top-layer tile's mesh (contract v6)
            return self._HOLE_ATTRS["topology"] + (
                (("st", tokens.ST, Sdf.ValueTypeNames.TexCoord2fArray),) if self.rest.uvs else ())
        if kind != OPACITY:
            return self._KIND_ATTRS[kind]
        if self.holes == "both":
            return self._HOLE_ATTRS["opacity"] + self._HOLE_ATTRS["topology"]
        return self._HOLE_ATTRS[self.holes]

    def _tile_spec(self, paths: dict, key: tuple[int, int, int], prop: str) -> Sdf.PrimSpec:
        """The spec of tile ``key`` that holds attribute ``prop``: its ``over`` in
        its layer, or in a ``holes`` variant (holes "both"), made when missing
        (an earlier bake's tile may have one here already). A tile spec of the
        topology form holds a constant displayOpacity of 1 as well."""
        k, r, c = key
        where = C.form_tile_path(self.holes, k, r, c, prop)
        spec = paths.get(where)
        if spec is None:
            spec = self.layer.GetPrimAtPath(where)
            if spec is None:
                spec = (Sdf.PrimSpec(self._layer_specs[k], C.tile_name(r, c), Sdf.SpecifierOver)
                        if where == C.tile_path(k, r, c) else Sdf.CreatePrimInLayer(self.layer, where))
            paths[where] = spec
        if prop == tokens.COUNTS and self.holes != "opacity":
            # (a re-bake may have given it the rest value already, to override an earlier bake)
            a = spec.attributes.get(tokens.OPACITY) or \
                Sdf.AttributeSpec(spec, tokens.OPACITY, Sdf.ValueTypeNames.FloatArray)
            if not (a.HasInfo("interpolation") and a.GetInfo("interpolation") == "constant"):
                a.SetInfo("interpolation", "constant")
                a.default = Vt.FloatArray([1.0])
        return spec

    def _start_kind(self, key: tuple[int, int, int], kind: str, t: float) -> dict[str, Sdf.Path]:
        """Make sure the tile's attributes of ``kind`` exist, ready for a sample at t.

        A tile's first change makes an ``over`` of it in its layer. An attribute
        sampled for the first time after the first frame gets a *rest key* at
        t - 1, a copy of the rest class's value, so that every frame before t,
        int arrays included, reads the rest state. After that, a float
        attribute that changes after a gap gets a held key at t - 1.
        """
        paths = self._attrs.get(key)
        k, r, c = key
        if paths is None:
            paths = self._attrs[key] = {}
        if self._last[kind][key] == -np.inf:
            rest = C.rest_tile_path(r, c)
            for name, prop, typ in self.kind_attrs(kind):
                spec = self._tile_spec(paths, key, prop)
                if spec.attributes.get(prop) is None:
                    Sdf.AttributeSpec(spec, prop, typ)
                paths[name] = spec.path.AppendProperty(prop)
                if t > self.frames[0]:
                    self._set(paths[name], self.layer.GetAttributeAtPath(f"{rest}.{prop}").default, t - 1)
        elif self._last[kind][key] < t - 1:
            for name, _, typ in self.kind_attrs(kind):
                if typ != Sdf.ValueTypeNames.IntArray:  # int arrays hold without a held key
                    self._set(paths[name], self.layer.QueryTimeSample(paths[name], self._last[kind][key]), t - 1)
        self._last[kind][key] = t
        return paths

    def _set(self, path: Sdf.Path, value, t: float, nbytes: int | None = None) -> None:
        self.layer.SetTimeSample(path, t, value)
        self.samples_written += 1
        self.unsaved_bytes += len(value) * _ITEM_BYTES.get(type(value), 4) if nbytes is None else nbytes

    def write_frame(self, t: float, dirty: dict[tuple[int, int, int], set[str]]) -> None:
        """Author samples at time t for the tiles that changed (see :meth:`_start_kind`).

        The values are made per kind for every tile at once (:mod:`.tile_values`),
        then authored tile by tile in one change block.
        """
        items = sorted(dirty.items())
        # a refined top-layer tile (contract v6) is written on its own (:meth:`_write_refined`)
        refined = {key for key, _ in items if key[0] == 0 and self.state.refined(key[1], key[2])}
        holes = hole_values(self.state, self.rest, self.holes,
                            [key for key, what in items if OPACITY in what and key not in refined])
        normals = normals_values(self.state, self.rest,
                                 [key for key, what in items if NORMALS in what and key not in refined])
        with Sdf.ChangeBlock():
            for key, what in items:
                if key in refined:
                    self._write_refined(key, what, t)
                    continue
                if OPACITY in what:
                    attrs = self._start_kind(key, OPACITY, t)
                    for name, (value, nbytes) in holes[key].items():
                        self._set(attrs[name], value, t, nbytes)
                if NORMALS in what:
                    attrs = self._start_kind(key, NORMALS, t)
                    value, nbytes = normals[key]
                    self._set(attrs[NORMALS], value, t, nbytes)
                if POINTS in what and key[0] == 0:
                    k, r, c = key
                    attrs = self._start_kind(key, POINTS, t)
                    pts = self.rest.points(r, c, self.state.top_heights_tile(r, c))
                    self._set(attrs[POINTS], Vt.Vec3fArray.FromNumpy(pts), t)
                    self._set(attrs["extent"], Vt.Vec3fArray.FromNumpy(np.stack(column_bounds(pts))), t)

    def _write_refined(self, key: tuple[int, int, int], what: set[str], t: float) -> None:
        """A refined top-layer tile's samples (:mod:`.refined_io`): its mesh once, when it
        refines, then what changed, every array of the refined length."""
        values = refined_values(self.state, self.rest, key[1], key[2], what, _OPACITY_LUT)
        for kind in (REFINED, OPACITY, NORMALS, POINTS):
            if kind in what:
                attrs = self._start_kind(key, kind, t)
                for name, _, _ in self.kind_attrs(kind):
                    self._set(attrs[name], values[name], t)

    def checkpoint(self, record: dict, *, displacement: dict[tuple[int, int], np.ndarray],
                   locked: dict[tuple[int, int], np.ndarray], more: dict | None = None) -> None:
        """Save what is authored so far, with the resume record of the frames it holds.

        Crate saves append, so RAM stays bounded; a text partial is rewritten whole.

        record : JSON-able — the last complete frame, fingerprints, running totals
        displacement : {(row, col): (fh + 1, fw + 1) float64} — top-layer tiles
            whose displacement changed since the last checkpoint, stage units
        locked : {(row, col): (fh + 1, fw + 1) bool} — top-layer tiles whose
            rim-locked vertices changed since the last checkpoint
        """
        partial_io.write_record(self.layer, record, displacement=displacement, locked=locked, more=more)
        self._save()

    def _save(self) -> None:
        """Save the partial file; on failure roll a crate file back to its last
        save and raise WriteError."""
        snapshot = partial_io.crate_snapshot(self.partial) if self.crate else None
        with partial_io.SignalsHeld():
            try:
                ok, reason = self.layer.Save(), "USD could not save it"
            except Tf.ErrorException as exc:
                ok, reason = False, tf_reason(exc)
            if not ok:
                if snapshot is not None:
                    partial_io.crate_restore(self.partial, snapshot)
                raise WriteError(f"cannot save @{self.partial}@: {reason}")
        self.unsaved_bytes = 0

    #: a crate partial file larger than this many bytes once complete is written anew,
    #: compactly, before its move (a re-bake's: its trimmed samples are dead bytes); None: never
    compact_over: int | None = None

    def finish(self) -> None:
        """Drop the resume record, save, and move the partial file onto OUT."""
        partial_io.drop_record(self.layer)
        self._save()
        if self.compact_over is not None and self.crate and os.path.getsize(self.partial) > self.compact_over:
            with partial_io.SignalsHeld():  # written whole beside itself, then renamed over it
                try:
                    self.layer.Export(str(self.partial))
                except Tf.ErrorException:
                    pass  # the saved file is complete: moved as it is
        try:
            os.replace(self.partial, self.out)
        except OSError as exc:
            raise WriteError(f"cannot move @{self.partial}@ onto @{self.out}@: {exc.strerror or exc}; "
                             f"the complete bake is left in @{self.partial}@", kept=True) from None

    def abort(self, *, keep: bool = False) -> None:
        """Let go of the partial file; remove it unless ``keep``."""
        self.stage = None
        self.layer = None
        if keep:
            return
        try:
            if os.path.lexists(self.partial):
                self.partial.unlink()
        except OSError:
            pass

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
        self._layer_specs = []
        for k in range(g.layers):
            spec = layer.GetPrimAtPath(C.layer_path(k))
            if spec is None or not layer.GetPrimAtPath(C.rest_tile_path(g.tiles_v - 1, g.tiles_u - 1)):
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
                paths = self._attrs[key] = {}
                values = {}
                for kind in (OPACITY, NORMALS, POINTS, REFINED):
                    if kind in (POINTS, REFINED) and k or kind == REFINED and self.holes != "opacity":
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
                    normals = (values[NORMALS].reshape(-1, 3) @ R).astype(np.float32).reshape(
                        j1 - j0 + 1, i1 - i0 + 1, 3)
                if POINTS in values:
                    points = values[POINTS].astype(np.float32).reshape(j1 - j0 + 1, i1 - i0 + 1, 3)
                yield TileState(k, r, c, opacity, normals, points)

    def reopen(self) -> None:
        """Open the partial file again, to continue it (``--resume``)."""
        self.layer = partial_io.reopen(self.partial)

    def resume_arrays(self) -> tuple[dict[tuple[int, int], np.ndarray], dict[tuple[int, int], np.ndarray]]:
        """The exact top-layer state saved with the resume record (see :func:`.partial.resume_arrays`)."""
        return partial_io.resume_arrays(self.layer, self.grid)

    def expected_points(self, r: int, c: int) -> np.ndarray:
        """(fh + 1, fw + 1, 3) float32 — top-layer points of a tile, as written from the state
        (tile-local: :mod:`.rest_tiles`)."""
        j0, j1, i0, i1 = self.grid.tile_faces(r, c)
        return self.rest.points(r, c, self.state.top_heights_tile(r, c)).reshape(j1 - j0 + 1, i1 - i0 + 1, 3)
