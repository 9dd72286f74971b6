"""Writing the layer stack's samples: the USD output contract v5 (see README).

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
from ..core.state import NORMALS, OPACITY, POINTS
from ..errors import ResumeError, WriteError, tf_reason
from . import partial as partial_io
from . import contract as C
from . import tokens
from .layout import LayerStack

#: displayOpacity of a stored uint8 opacity: value / 255, divided in float32 (a
#: float32 division is correctly rounded: the same bits as a table of the 256
#: quotients, and 5x faster than gathering from one).
_OPACITY_SCALE = np.float32(255)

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
        if prop == tokens.COUNTS:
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

        The values are made per kind for every tile at once (:meth:`_hole_values`,
        :meth:`_normals_values`), then authored tile by tile in one change block.
        """
        items = sorted(dirty.items())
        holes = self._hole_values([key for key, what in items if OPACITY in what])
        normals = self._normals_values([key for key, what in items if NORMALS in what])
        with Sdf.ChangeBlock():
            for key, what in items:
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

    def _by_size(self, keys: list[tuple[int, int, int]]) -> dict[tuple[int, int], list[tuple[int, int, int]]]:
        """Tiles grouped by their size in faces: each group is one batch."""
        if not keys:
            return {}
        g, t = self.state.grid, self.grid.tile
        if g.nv % t == 0 and g.nu % t == 0:  # every tile whole
            return {(t, t): keys}
        fh, fw = self.state.tile_sizes(keys)
        groups: dict[tuple[int, int], list[tuple[int, int, int]]] = {}
        for key, size in zip(keys, zip(fh.tolist(), fw.tolist())):
            groups.setdefault(size, []).append(key)
        return groups

    def _hole_values(self, keys: list[tuple[int, int, int]]) -> dict[tuple[int, int, int], dict]:
        """{tile: {attribute key: (value, bytes)}} — what the hole form writes of each
        tile's opacity, made for all ``keys`` at once."""
        out: dict[tuple[int, int, int], dict] = {}
        for (fh, fw), group in self._by_size(keys).items():
            ops = self.state.opacity_tiles(group).reshape(len(group), -1)
            whole = ops.min(axis=1) == 255
            faces = fh * fw
            if self.holes != "topology":
                lut = ops.astype(np.float32) / _OPACITY_SCALE
                # (np.nonzero of the flat array: 8x faster than of the 2-d one)
                carved = np.flatnonzero(ops.ravel() == 0)
                face = (carved % faces).astype(np.int32)
                ends = np.searchsorted(carved, faces * np.arange(len(group) + 1))
            if self.holes != "opacity":
                counts0, indices0 = self.rest.topo(fh, fw)
                quads = self.rest.quads(fh, fw)
            for n, key in enumerate(group):
                got = out[key] = {}
                if self.holes != "topology":
                    if whole[n]:
                        opacity, holes = self.rest.opaque(faces)
                    else:
                        opacity = Vt.FloatArray.FromNumpy(lut[n])
                        holes = Vt.IntArray.FromNumpy(face[ends[n]:ends[n + 1]])
                    got[OPACITY] = (opacity, 4 * faces)
                    got["holes"] = (holes, 4 * len(holes))
                if self.holes != "opacity":
                    # a carved face (opacity 0) is left out; every face kept is opaque
                    counts, indices = counts0, indices0
                    if not whole[n]:
                        kept = quads[ops[n] > 0]
                        counts = Vt.IntArray.FromNumpy(np.full(len(kept), 4, np.int32))
                        indices = Vt.IntArray.FromNumpy(kept.ravel())
                    got["counts"] = (counts, 4 * len(counts))
                    got["indices"] = (indices, 4 * len(indices))
        return out

    def _normals_values(self, keys: list[tuple[int, int, int]]) -> dict[tuple[int, int, int], tuple]:
        """{tile: (normals in stage axes, bytes)}, made for all ``keys`` at once; rest
        normals are shared by every layer."""
        out: dict[tuple[int, int, int], tuple] = {}
        own = []
        for key in keys:
            if self.state.has_normal_overrides(*key):
                own.append(key)
            else:
                v = self.rest.rest_normals(key[1], key[2])
                out[key] = (v, 12 * len(v))
        for group in self._by_size(own).values():
            if self.rest.identity:  # the store's own rows (views of whole tiles), no copy
                rows = self.state.normals_rows(group)
            else:
                rows = self.rest.to_stage(self.state.normals_tiles(group).reshape(-1, 3)).reshape(len(group), -1)
            # one flat float32 row per tile: FromNumpy of a flat array is the faster path
            for key, row in zip(group, rows):
                out[key] = (Vt.Vec3fArray.FromNumpy(row), 4 * len(row))
        return out

    def checkpoint(self, record: dict, *, displacement: dict[tuple[int, int], np.ndarray],
                   locked: dict[tuple[int, int], np.ndarray]) -> None:
        """Save what is authored so far, with the resume record of the frames it holds.

        Crate saves append, so RAM stays bounded; a text partial is rewritten whole.

        record : JSON-able — the last complete frame, fingerprints, running totals
        displacement : {(row, col): (fh + 1, fw + 1) float64} — top-layer tiles
            whose displacement changed since the last checkpoint, stage units
        locked : {(row, col): (fh + 1, fw + 1) bool} — top-layer tiles whose
            rim-locked vertices changed since the last checkpoint
        """
        partial_io.write_record(self.layer, record, displacement=displacement, locked=locked)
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

    def finish(self) -> None:
        """Drop the resume record, save, and move the partial file onto OUT."""
        partial_io.drop_record(self.layer)
        self._save()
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
                for kind in (OPACITY, NORMALS, POINTS):
                    if kind == POINTS and k:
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
