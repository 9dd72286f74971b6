"""An artist's edits layer over a bake, read and checked against the output contract.

An *edit* is a time sample of the edits layer's own specs (not its sublayers)
on a tile's ``primvars:displayOpacity`` (any layer) or the top layer's
``points`` whose value differs from the bake's at that time (opacities
compared as the bake stores them, in 1/255 steps). :func:`read_edits` returns
them by frame, as the ground state wants them (:class:`..core.edits.FrameEdits`),
and refuses (:class:`EditsError`, one line naming the spec) what does not fit
the contract: a tile or layer the bake lacks, a sample at no baked frame, an
array of the wrong length, an opacity outside [0, 1], a non-finite value, a
point moved sideways (only heights are edited), a default value (USD would
read it at every frame), edited seams that disagree. Other attributes the
layer authors on tiles are derived by the bake (``holeIndices``, normals,
``extent``, topology): they are listed as ignored.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf

from ..core import fixed
from ..core.edits import FrameEdits, quantize
from ..core.refined_mesh import is_refined_count
from ..errors import EditsError
from ..shot.scene import to_ground_rotation
from ..usd import contract as C
from ..usd import tokens
from ..usd.stage_files import open_layer
from ..words import count

#: Largest sideways move of an edited point, in cells, taken as none (float32 round trips).
SIDEWAYS_TOLERANCE = 1e-4


@dataclass
class EditEntry:
    """One line of ``usdlayer edits``: what one sample changes."""

    path: str  #: the attribute, ``/LayeredGround/Layer_000/Tile_001_002.points``
    frame: float
    count: int  #: faces or vertices whose value differs from the bake's
    what: str  #: a few words: "3 faces restored, 1 carved", "40 vertices, height -0.02 to 0.05"


@dataclass
class EditSet:
    """An edits layer's edits, by frame."""

    path: str
    frames: dict[float, FrameEdits] = field(default_factory=dict)
    entries: list[EditEntry] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)  #: attributes authored on tiles, not read

    @property
    def first(self) -> float | None:
        """The first edited frame, or None when the layer changes nothing."""
        return min(self.frames) if self.frames else None


def read_edits(path: str | os.PathLike, bake: C.Bake, frames: list[float]) -> EditSet:
    """The edits of the layer at ``path`` over ``bake``, whose baked frames are ``frames``."""
    path = os.fspath(path)
    layer = open_layer(path, error=EditsError, prefix=f"cannot open the edits layer @{path}@")
    _check_over(layer, path, bake.path)
    out = EditSet(path)
    reader = _Reader(layer, path, bake, set(frames), out)
    ground = layer.GetPrimAtPath(C.GROUND_PATH)
    if ground is not None:
        for child in ground.nameChildren:
            reader.child(child)
    for t, fe in out.frames.items():
        reader.join_seams(t, fe)
    out.frames = {t: fe for t, fe in sorted(out.frames.items()) if fe.opacity or fe.heights}
    out.entries.sort(key=lambda e: (e.frame, e.path))
    return out


def _check_over(layer: Sdf.Layer, path: str, bake_path: str) -> None:
    """EditsError when the edits layer sublayers files, none of them the bake: it was made
    over another bake (a layer of overs with no sublayer, stronger in the shot, is fine)."""
    subs = list(layer.subLayerPaths)
    if not subs:
        return
    here = os.path.dirname(os.path.abspath(path))
    mine = os.path.abspath(bake_path)
    resolved = [os.path.abspath(os.path.join(here, s)) for s in subs]
    if any(os.path.exists(r) and os.path.exists(mine) and os.path.samefile(r, mine) for r in resolved):
        return
    names = ", ".join(f"@{s}@" for s in subs)
    raise EditsError(f"edits layer @{path}@ sublayers {names}, not the bake @{bake_path}@ it would "
                     f"re-bake: it was made over another bake; nothing was written")


class _Reader:
    def __init__(self, layer: Sdf.Layer, path: str, bake: C.Bake, frames: set[float], out: EditSet):
        self.layer, self.path, self.bake, self.frames, self.out = layer, path, bake, frames, out
        self.g = bake.grid
        self.R = to_ground_rotation(bake.up).T  # stage rows @ R: ground rows
        self.out_heights: dict[tuple[float, int, int], np.ndarray] = {}

    def fail(self, where: str, why: str) -> EditsError:
        return EditsError(f"edits layer @{self.path}@: <{where}> {why}; nothing was written")

    def child(self, spec: Sdf.PrimSpec) -> None:
        name, g = spec.name, self.g
        if name in (C.REST_NAME,):
            raise self.fail(spec.path, "edits the rest class, which every layer inherits; edit a "
                                       "layer's tiles instead")
        k = C.parse_layer_name(name)
        if k is None:
            return  # not the ground's layers (Looks, the artist's own prims)
        if k >= g.layers:
            raise self.fail(spec.path, f"is no layer of @{self.bake.path}@, which has {g.layers} "
                                       f"(Layer_000 to {C.layer_name(g.layers - 1)})")
        for tile in spec.nameChildren:
            rc = C.parse_tile_name(tile.name)
            if rc is None or not (0 <= rc[0] < g.tiles_v and 0 <= rc[1] < g.tiles_u):
                raise self.fail(tile.path, f"is no tile of @{self.bake.path}@, whose layers hold "
                                           f"{g.tiles_v} x {g.tiles_u} tiles (Tile_000_000 to "
                                           f"{C.tile_name(g.tiles_v - 1, g.tiles_u - 1)})")
            for attr in tile.attributes:
                self.attribute(k, *rc, attr)

    def attribute(self, k: int, r: int, c: int, attr: Sdf.AttributeSpec) -> None:
        name, where = attr.name, str(attr.path)
        if name not in (tokens.OPACITY, tokens.POINTS):
            self.out.ignored.append(where)
            return
        if self.bake.covered(r, c):  # contract v7: no mesh of it, no state a re-bake continues there
            raise self.fail(where, f"edits tile {r}, {c}, which no collider reaches: @{self.bake.path}@ "
                                   f"holds it under its rest cover (a sparse layout, contract v7), with no "
                                   f"tile mesh to edit; edit the tiles the colliders reach")
        if name == tokens.POINTS and k:
            whose = ("the bake's own (its hole edges, outline 'contour')" if self.bake.version is not None
                     and self.bake.version >= C.OUTLINE_VERSION else "the rest surface's")
            raise self.fail(where, f"edits a layer below the top one, whose points are {whose}; only "
                                   f"the top layer's heights can be edited")
        if name == tokens.OPACITY and self.bake.holes != "opacity":
            raise self.fail(where, f"edits displayOpacity, but @{self.bake.path}@ writes its holes "
                                   f"as '{self.bake.holes}', with no per-face opacity")
        if attr.HasDefaultValue():
            raise self.fail(where, "holds a default value, which USD reads at every frame; key the "
                                   "edit at its frame instead")
        j0, j1, i0, i1 = self.g.tile_faces(r, c)
        fh, fw = j1 - j0, i1 - i0
        for t in self.layer.ListTimeSamplesForPath(attr.path):
            if t not in self.frames:
                lo, hi = self.bake.frame_range
                raise self.fail(where, f"has a sample at time {t:g}, which is no baked frame "
                                       f"({lo:g} to {hi:g})")
            value = self.layer.QueryTimeSample(attr.path, t)
            if k == 0 and self.refined(where, r, c, name, t, value, fh, fw):
                continue
            if name == tokens.OPACITY:
                self.opacity(where, k, r, c, t, value, fh, fw)
            else:
                self.points(where, r, c, t, value, fh, fw)

    def refined(self, where, r, c, name, t, value, fh, fw) -> bool:
        """Whether a sample of a top-layer tile has a refined tile's length (contract v6) and
        equals the bake's (a DCC writing every value back: no edit); any other is refused."""
        n = len(value) if value is not None else 0
        if not is_refined_count(n, fh, fw, faces=name == tokens.OPACITY):
            return False
        theirs = self.bake.tile_value(0, r, c, name, t)
        if theirs is not None and np.array_equal(np.asarray(theirs), np.asarray(value)):
            return True
        raise self.fail(where, f"edits a refined tile at frame {t:g} (refine > 1: its fine top layer is "
                               f"no state a re-bake continues); edit a bake made with --refine 1")

    def opacity(self, where, k, r, c, t, value, fh, fw) -> None:
        a = np.asarray(value, dtype=np.float64).ravel() if value is not None else np.zeros(0)
        if a.size != fh * fw:
            raise self.fail(where, f"has {a.size} values at frame {t:g}; the tile has {fh} x {fw} "
                                   f"faces and takes {fh * fw}, one a face")
        bad = np.flatnonzero(~np.isfinite(a) | (a < 0) | (a > 1))
        if len(bad):
            raise self.fail(where, f"has opacity {a[bad[0]]:g} at face {bad[0]}, frame {t:g}; an "
                                   f"opacity lies in [0, 1]")
        mine = quantize(a).reshape(fh, fw)
        theirs = quantize(self.bake.tile_opacity(k, r, c, t))
        diff = mine != theirs
        if not diff.any():
            return
        self.out.frames.setdefault(t, FrameEdits()).opacity[(k, r, c)] = mine
        restored = int(np.count_nonzero(diff & (theirs == 0)))
        carved = int(np.count_nonzero(diff & (mine == 0)))
        other = int(np.count_nonzero(diff)) - restored - carved
        words = [f"{count(restored, 'face')} restored"] if restored else []
        words += [f"{carved} carved"] if carved else []
        words += [f"{count(other, 'other opacity', 'other opacities')}"] if other else []
        self.out.entries.append(EditEntry(where, t, int(np.count_nonzero(diff)), ", ".join(words)))

    def points(self, where, r, c, t, value, fh, fw) -> None:
        n = (fh + 1) * (fw + 1)
        a = np.asarray(value, dtype=np.float32).reshape(-1, 3) if value is not None else np.zeros((0, 3))
        if len(a) != n:
            raise self.fail(where, f"has {len(a)} points at frame {t:g}; the tile has "
                                   f"{fh + 1} x {fw + 1} vertices and takes {n}")
        if not np.isfinite(a).all():
            raise self.fail(where, f"has a non-finite point at frame {t:g}")
        theirs = self.bake.tile_array(0, r, c, tokens.POINTS, t, (n, 3), None).astype(np.float32)
        mine_g, theirs_g = fixed.transform(a, self.R.T), fixed.transform(theirs, self.R.T)
        side = np.abs(mine_g[:, :2] - theirs_g[:, :2]).max(axis=1)
        if self.bake.version is not None and self.bake.version >= C.OUTLINE_VERSION:
            # outline 'contour': the bake's hole edges are off the grid; a DCC that puts the points
            # back on the rest surface puts them on the grid: either is no sideways move (the
            # re-bake places its edges itself: only heights are read)
            grid = np.zeros((fh + 1, fw + 1, 2), dtype=np.float32)
            grid[..., 0] = (self.g.du * np.arange(fw + 1))[None, :]
            grid[..., 1] = (self.g.dv * np.arange(fh + 1))[:, None]
            side = np.minimum(side, np.abs(mine_g[:, :2] - grid.reshape(-1, 2)).max(axis=1))
        if side.max() > SIDEWAYS_TOLERANCE * min(self.g.du, self.g.dv):
            i = int(side.argmax())
            raise self.fail(where, f"moves vertex {i} sideways by {side[i]:.3g} at frame {t:g}; "
                                   f"only the heights of the top layer's points can be edited")
        diff = mine_g[:, 2] != theirs_g[:, 2]  # heights alone: a sideways ulp is no edit
        if not diff.any():
            return
        self.out.frames.setdefault(t, FrameEdits()).heights[(r, c)] = mine_g[:, 2].reshape(fh + 1, fw + 1)
        self.out_heights[(t, r, c)] = theirs_g[:, 2].reshape(fh + 1, fw + 1)
        dh = (mine_g[:, 2] - theirs_g[:, 2])[diff]
        self.out.entries.append(EditEntry(where, t, int(diff.sum()),
                                          f"{count(int(diff.sum()), 'vertex', 'vertices')}, height {dh.min():+.4g} to "
                                          f"{dh.max():+.4g}"))

    def join_seams(self, t: float, fe: FrameEdits) -> None:
        """Edited tiles side by side share their seam vertices: where one tile moved a seam
        vertex and the other left it as the bake has it, the move wins; two moves that differ
        are refused."""
        for (r, c), a in sorted(fe.heights.items()):
            for (r2, c2), sa, sb in (((r, c + 1), np.s_[:, -1], np.s_[:, 0]),
                                     ((r + 1, c), np.s_[-1, :], np.s_[0, :])):
                b = fe.heights.get((r2, c2))
                if b is None:
                    continue
                oa = self.out_heights[(t, r, c)][sa]
                va, vb = a[sa], b[sb]
                clash = (va != oa) & (vb != oa) & (va != vb)
                if clash.any():
                    raise self.fail(f"{C.tile_path(0, r, c)}.points", f"and <{C.tile_path(0, r2, c2)}"
                                    f".points> move a vertex they share to different heights at "
                                    f"frame {t:g}; give the seam one height")
                va[va == oa] = vb[va == oa]
                vb[:] = va


def param_difference(bake: C.Bake, values: dict) -> str | None:
    """The first ``layeredGround:*`` parameter that ``bake``'s ground prim authors
    otherwise than a bake with ``values`` would (defaults and keys), as
    ``"layeredGround:layerCount = 4, not 6"``; None when all agree."""
    from pxr import Usd

    from ..usd.parameters import author_ground_params

    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim(C.GROUND_PATH)
    author_ground_params(prim, values, doc=False)
    mine = stage.GetRootLayer().GetPrimAtPath(C.GROUND_PATH)
    theirs = bake.layer.GetPrimAtPath(C.GROUND_PATH)
    for attr in mine.attributes:
        other = theirs.attributes.get(attr.name)
        a = (attr.default if attr.HasDefaultValue() else None, _samples(stage.GetRootLayer(), attr.path))
        b = (None, {}) if other is None else (other.default if other.HasDefaultValue() else None,
                                              _samples(bake.layer, other.path))
        if _plain(a) != _plain(b):
            return f"{attr.name} = {_plain(b[0]) if not b[1] else _plain(b[1])}, not " \
                   f"{_plain(a[0]) if not a[1] else _plain(a[1])}"
    return None


def _samples(layer: Sdf.Layer, path: Sdf.Path) -> dict:
    return {t: layer.QueryTimeSample(path, t) for t in layer.ListTimeSamplesForPath(path)}


def _plain(v):
    """A USD value as plain Python, for comparison and messages."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, tuple):
        return tuple(_plain(x) for x in v)
    if hasattr(v, "__len__") and not isinstance(v, str):
        return [_plain(x) for x in v]
    return str(v) if v is not None and not isinstance(v, (bool, int, float, str)) else v


def trim_after(layer: Sdf.Layer, t: float, gaps: dict | None = None, *, first: float | None = None) -> int:
    """Erase every tile sample after time ``t`` from a copy of a bake, as if it had been
    baked up to ``t``: an attribute left with no value goes, and a tile ``over`` left
    with nothing goes too (the writer makes them again when the tile changes).
    An attribute whose one sample left is at ``t`` (after ``first``, the first baked
    frame) held the rest key of a change after ``t``: it goes too, so that a sample
    the re-bake writes at ``t`` comes with its rest key before it. Returns the tile
    samples left.

    gaps : filled with what :func:`keep_gaps` needs to give the frames before ``t``
        back exactly: {attribute path: (last sample before t, its value, the sample
        after it, its value)} of the interpolated attributes with frames in between.
    """
    holders = [C.GROUND_PATH]
    left = 0
    gaps = {} if gaps is None else gaps
    with Sdf.ChangeBlock():
        while holders:
            spec = layer.GetPrimAtPath(holders.pop())
            if spec is None:
                continue
            for vs in spec.variantSets.values():  # the holes variants of a bake of "both"
                holders += [str(v.primSpec.path) for v in vs.variants.values()]
            for child in list(spec.nameChildren):
                if C.parse_layer_name(child.name) is not None:
                    holders.append(str(child.path))
                elif C.parse_tile_name(child.name) is not None and C.parse_layer_name(spec.name) is not None:
                    left += _trim_tile(layer, spec, child, t, gaps, first)
    return left


#: The attribute types USD interpolates: a frame in a gap reads a blend of the samples around it.
_INTERPOLATED = (Sdf.ValueTypeNames.FloatArray, Sdf.ValueTypeNames.Point3fArray,
                 Sdf.ValueTypeNames.Normal3fArray, Sdf.ValueTypeNames.Float3Array)


def _trim_tile(layer: Sdf.Layer, parent: Sdf.PrimSpec, tile: Sdf.PrimSpec, t: float, gaps: dict,
               first: float | None) -> int:
    left = 0
    for attr in list(tile.attributes):
        times = layer.ListTimeSamplesForPath(attr.path)
        kept = [ts for ts in times if ts <= t]
        if kept == [t] and first is not None and t > first and len(times) > 1:
            kept = []  # the rest key of a later change
        before = [ts for ts in kept if ts < t]
        if before and before[-1] < t - 1 and len(before) < len(times) and attr.typeName in _INTERPOLATED:
            # frames before t in a gap: what they read depends on the sample after it
            after = times[len(before)]
            gaps[attr.path] = (before[-1], layer.QueryTimeSample(attr.path, before[-1]), after,
                               layer.QueryTimeSample(attr.path, after))
        left += len(kept)
        if len(kept) == len(times):
            continue
        for ts in times[len(kept):]:
            layer.EraseTimeSample(attr.path, ts)
        if not kept and not attr.HasDefaultValue():
            tile.RemoveProperty(attr)
    if not tile.attributes and not tile.nameChildren:
        del parent.nameChildren[tile.name]
    return left


def keep_gaps(layer: Sdf.Layer, gaps: dict, t: float) -> int:
    """Give the frames before ``t`` back exactly as the bake read them.

    A frame in a gap reads a blend of the samples around it (a vector array blends
    two equal samples to within a float32 ulp of their value), so it depends on
    the sample after the gap. Where the re-bake moved or changed the sample after
    a gap that holds frames before ``t`` (see :func:`trim_after`: a held key at
    ``t`` that an edit overwrote, a sample after ``t`` erased), those frames get
    samples of the values they read in the bake. Returns the samples added.
    """
    from ..usd.interpolate import usd_lerp

    added = 0
    for path, (s, vs, after, va) in gaps.items():
        times = layer.ListTimeSamplesForPath(path)
        nxt = next((x for x in times if x > s), None)
        if nxt == after and np.array_equal(np.asarray(layer.QueryTimeSample(path, nxt)), np.asarray(va)):
            continue
        a, b = np.asarray(vs), np.asarray(va)
        f = s + 1
        while f < t:  # every frame of the gap: one sample less would move the others' rounding
            layer.SetTimeSample(path, f, type(vs).FromNumpy(usd_lerp(a, b, (f - s) / (after - s))))
            added += 1
            f += 1
    return added


def gaps_before(output: str, t: float, first: float) -> dict:
    """The gaps :func:`trim_after` finds in the bake ``output`` before ``t`` (what
    :func:`keep_gaps` needs), read from a copy in memory: ``output`` is not changed."""
    from ..usd.stage_files import open_layer

    gaps: dict = {}
    trim_after(open_layer(output), t, gaps, first=first)
    return gaps
