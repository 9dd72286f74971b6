"""The project's checks of a bake against the USD output contract, one tile at a time.

No built-in USD validator checks primvar lengths, hole indices or extents, so
these do (:mod:`usd_layered_ground.tools.validation` runs them as USD
validators), on every tile mesh ``</LayeredGround/Layer_NNN/Tile_RRR_CCC>`` and
at every authored time sample:

- ``layeredGround:PrimvarLengths``: ``primvars:displayOpacity`` is uniform
  (one value per face), or constant ``[1]`` (holes "topology"), ``primvars:normals`` and ``primvars:st`` are vertex
  (one value per point); st may be missing where ``layeredGround:uvs`` is false (v4);
- ``layeredGround:Topology``: ``faceVertexIndices`` lie in ``[0, points)``
  and number ``sum(faceVertexCounts)``, and the faces are the tile's grid
  quads in order, some perhaps left out (holes "topology");
- ``layeredGround:HoleIndices``: ``holeIndices`` are sorted ascending,
  unique, in ``[0, faces)``, and exactly the faces whose ``displayOpacity``
  is 0 (both evaluated at every time either has a sample);
- ``layeredGround:Extent``: ``extent`` contains ``points`` at every sample of
  either, within ``EXTENT_RTOL``;
- ``layeredGround:UnitNormals``: ``| |n| - 1 | < NORMAL_TOL``;
- ``layeredGround:OpacityRange``: ``displayOpacity`` in ``[0, 1]``;
- ``layeredGround:NoFoldedFaces``: every face, drawn as the fan from its first
  corner (USD's, Hydra's and Blender's triangulation), has triangles of positive
  signed area in the ground plane (outline 'contour', v9, moves vertices within
  their layer: none may fold a face, in any layer);
- ``layeredGround:FirstFrameSamples``: every time-sampled attribute has a
  sample at the first baked frame (``customData`` ``layeredGround:frameRange``
  on ``</LayeredGround>``, else the stage's ``startTimeCode``), or its first
  sample is the rest class's value (a rest key), so earlier frames read the
  rest state.

A fault in a value every layer inherits from ``</LayeredGround/Rest>`` is
named once, at the class's path; a tile with a spec of its own in its layer
is named at its own path.

Messages are in USD notation, e.g.
``</LayeredGround/Layer_002/Tile_000_000.holeIndices> at t=14: index 70 is
not carved (displayOpacity 1)``.
"""

from __future__ import annotations

from typing import Callable, Iterable, Iterator

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdValidation

from ..core import fixed
from ..output.refined import rest_size, topology_problem
from ..usd import contract, tokens

#: A normal is unit length when | |n| - 1 | is below this. normal3f is
#: float32 (about 7 digits); 1e-3 still catches any unnormalized vector.
NORMAL_TOL = 1e-3
#: Extent slack, relative to the largest point coordinate: float32 rounding
#: of points and extent computed separately stays far below it.
EXTENT_RTOL = 1e-5
#: Interpolation the contract requires of each tile primvar.
CONTRACT_INTERPOLATION = {
    tokens.OPACITY: UsdGeom.Tokens.uniform,
    tokens.NORMALS: UsdGeom.Tokens.vertex,
    tokens.ST: UsdGeom.Tokens.vertex,
}

#: What a check yields: (attribute name, time or None for the default, message).
Problem = tuple[str, object, str]


def _time_text(t) -> str:
    return "" if t is None else f" at t={t:g}"


class Tile:
    """One tile mesh seen through a time range, with array lookups."""

    def __init__(self, prim: Usd.Prim, time_range: UsdValidation.ValidationTimeRange):
        self.prim = prim
        self.path = str(prim.GetPath())
        self.interval = time_range.GetInterval()
        self.include_default = time_range.IncludesTimeCodeDefault()
        self._attrs: dict[str, Usd.Attribute | None] = {}

    def attr(self, name: str) -> Usd.Attribute | None:
        if name not in self._attrs:
            a = self.prim.GetAttribute(name)
            self._attrs[name] = a if a and a.HasAuthoredValue() else None
        return self._attrs[name]

    def times(self, *names: str) -> list:
        """Times to evaluate ``names`` at: every sample time of any of them in
        the range, or ``[None]`` (the default value) when none is sampled."""
        ts: set[float] = set()
        for name in names:
            a = self.attr(name)
            if a is not None:
                ts.update(t for t in a.GetTimeSamples() if self.interval.Contains(t))
        if ts:
            return sorted(ts)
        return [None] if self.include_default else []

    def get(self, name: str, t) -> np.ndarray | None:
        """The value at time t (None: default) as an ndarray, zero-copy:
        (N,) for int[] and float[], (N, 3) for point3f[] and normal3f[],
        (2, 3) for an extent, (N, 2) for texCoord2f[]."""
        a = self.attr(name)
        if a is None:
            return None
        v = a.Get(Usd.TimeCode.Default() if t is None else t)
        return None if v is None else np.asarray(v)

    def faces(self, t) -> int | None:
        counts = self.get("faceVertexCounts", t)
        return None if counts is None else len(counts)

    def where(self, name: str, t) -> str:
        """Where a value is authored: the tile's own spec, or the rest class's
        for a value every layer inherits (so each fault is named once)."""
        path = self.path
        a = self.attr(name)
        if a is not None and not self.own_spec:
            node = (a.GetResolveInfo() if t is None else a.GetResolveInfo(t)).GetNode()
            if node:
                path = str(node.path)
        return f"<{path}.{name}>{_time_text(t)}"

    @property
    def own_spec(self) -> bool:
        """Whether the tile has a spec in its own layer (it changed at some frame)."""
        got = getattr(self, "_own", None)
        if got is None:
            got = self._own = any(spec.path == self.prim.GetPath() for spec in self.prim.GetPrimStack())
        return got


def _first(indices: np.ndarray) -> tuple[int, str]:
    """First offending index and an '(and N more)' suffix."""
    more = f" (and {indices.size - 1} more)" if indices.size > 1 else ""
    return int(indices[0]), more


def _g(v) -> str:
    if isinstance(v, np.ndarray) and v.ndim:
        return "(" + ", ".join(f"{float(x):.6g}" for x in v) + ")"
    return f"{float(v):.6g}"


# ----------------------------------------------------------------------
# The checks: each yields (attribute, time, message) for one tile.


def check_primvar_lengths(tile: Tile) -> Iterator[Problem]:
    """Primvar lengths against faces (uniform) and points (vertex)."""
    for name, wanted in CONTRACT_INTERPOLATION.items():
        attr = tile.attr(name)
        if attr is None and name == tokens.ST and not _uvs(tile.prim.GetStage()):
            continue  # parameter uvs = false (v4): the bake leaves st out
        if attr is None:
            yield name, None, f"missing (the contract requires a {wanted} primvar)"
            continue
        primvar = UsdGeom.Primvar(attr)
        interp = primvar.GetInterpolation()
        if name == tokens.OPACITY and interp == UsdGeom.Tokens.constant:
            # holes "topology": carved faces are left out, every face kept is opaque
            for t in tile.times(name):
                v = tile.get(name, t)
                if v is not None and (len(v) != 1 or v[0] != 1):
                    yield name, t, (f"a constant displayOpacity must be [1] (the topology form: "
                                    f"every face kept is opaque), not {len(v)} value(s)")
            continue
        if interp != wanted:
            yield name, None, f"interpolation is {interp}, the contract requires {wanted}"
            continue
        indexed = primvar.IsIndexed()
        for t in tile.times(name, "points", "faceVertexCounts"):
            if indexed:
                v = primvar.GetIndices(Usd.TimeCode.Default() if t is None else t)
                n = len(v) if v is not None else 0
            else:
                v = tile.get(name, t)
                if v is None:
                    continue
                n = len(v)
            if wanted == UsdGeom.Tokens.uniform:
                expected, what = tile.faces(t), "faces"
            else:
                pts = tile.get("points", t)
                expected, what = (None if pts is None else len(pts)), "points"
            if expected is not None and n != expected:
                yield name, t, f"{n} values for {expected} {what} ({wanted}: one per {what[:-1]})"


def _uvs(stage: Usd.Stage) -> bool:
    """Whether the bake carries primvars:st: its ground prim's layeredGround:uvs, true
    when unauthored (before v4 every bake did)."""
    ground = stage.GetPrimAtPath(contract.GROUND_PATH)
    a = ground.GetAttribute(contract.param_attr("uvs")) if ground else None
    return not (a and a.HasAuthoredValue() and a.Get() is False)


def check_topology(tile: Tile) -> Iterator[Problem]:
    """faceVertexIndices in range and as many as faceVertexCounts says."""
    for t in tile.times("faceVertexIndices", "faceVertexCounts", "points"):
        idx, counts, pts = (tile.get(n, t) for n in ("faceVertexIndices", "faceVertexCounts", "points"))
        if idx is None or counts is None:
            yield "faceVertexIndices", t, "missing topology (faceVertexCounts and faceVertexIndices)"
            continue
        if int(counts.sum()) != len(idx):
            yield "faceVertexIndices", t, (f"{len(idx)} indices, but faceVertexCounts add up to "
                                            f"{int(counts.sum())}")
        if pts is not None:
            bad = np.flatnonzero((idx < 0) | (idx >= len(pts)))
            if bad.size:
                i, more = _first(bad)
                yield "faceVertexIndices", t, (f"index {int(idx[i])} at position {i} is out of range "
                                                f"[0, {len(pts)}){more}")
                continue
        if pts is not None and (np.any(counts != 4) or len(idx) != 4 * len(counts) or not _quads_fit(tile, pts)):
            why = topology_problem(tile.prim, idx, counts, len(pts))  # contract v6: a refined top-layer tile
            if why:
                yield "faceVertexIndices", t, why
            continue
        yield from _grid_quads(idx, counts, t)


def _quads_fit(tile: Tile, pts: np.ndarray) -> bool:
    """Whether the tile has its rest tile's point count (else it may be refined)."""
    size = rest_size(tile.prim)
    return size is None or len(pts) == (size[0] + 1) * (size[1] + 1)


def _grid_quads(idx: np.ndarray, counts: np.ndarray, t) -> Iterator[Problem]:
    """Faces that are the tile's grid quads, in grid order, some perhaps left
    out (holes "topology"): each [a, a + 1, a + w + 2, a + w + 1] for one row
    width w, with a ascending."""
    if len(counts) == 0 or len(idx) != int(counts.sum()):
        return
    bad = np.flatnonzero(counts != 4)
    if bad.size:
        i, more = _first(bad)
        yield "faceVertexCounts", t, f"face {i} has {int(counts[i])} vertices; every tile face is a quad{more}"
        return
    q = idx.reshape(-1, 4).astype(np.int64)
    w = int(np.median(q[:, 2] - q[:, 0])) - 2  # the row width most faces agree on
    want = q[:, :1] + np.array([0, 1, w + 2, w + 1])
    off = np.flatnonzero(np.any(q != want, axis=1) | np.r_[False, np.diff(q[:, 0]) <= 0])
    if off.size:
        i, more = _first(off)
        yield "faceVertexIndices", t, (f"face {i} ({', '.join(map(str, q[i]))}) is not the next quad of "
                                        f"the tile's grid{more}")


def check_hole_indices(tile: Tile) -> Iterator[Problem]:
    """holeIndices sorted, unique, in range, and the faces of opacity 0."""
    name = tokens.HOLES
    if tile.attr(name) is None:
        yield name, None, "missing (the contract requires holeIndices, empty when nothing is carved)"
        return
    for t in tile.times(name, tokens.OPACITY, "faceVertexCounts"):
        holes = tile.get(name, t)
        faces = tile.faces(t)
        if holes is None or faces is None:
            continue
        out = np.flatnonzero((holes < 0) | (holes >= faces))
        if out.size:
            i, more = _first(out)
            yield name, t, f"index {int(holes[i])} at position {i} is out of range [0, {faces}){more}"
        step = np.diff(holes)
        dup = np.flatnonzero(step == 0)
        if dup.size:
            i, more = _first(dup)
            yield name, t, f"index {int(holes[i])} appears more than once (positions {i}, {i + 1}){more}"
        down = np.flatnonzero(step < 0)
        if down.size:
            i, more = _first(down)
            yield name, t, (f"not sorted ascending: {int(holes[i])} before {int(holes[i + 1])} "
                            f"at position {i}{more}")
        opacity = tile.get(tokens.OPACITY, t)
        if opacity is None or len(opacity) != faces:
            continue  # check_primvar_lengths reports it
        inside = holes[(holes >= 0) & (holes < faces)]
        carved = opacity == 0  # (faces,) bool
        not_carved = inside[~carved[inside]]
        if not_carved.size:
            f, more = _first(not_carved)
            yield name, t, f"index {f} is not carved (displayOpacity {_g(opacity[f])}){more}"
        listed = np.zeros(faces, dtype=bool)
        listed[inside] = True
        missed = np.flatnonzero(carved & ~listed)
        if missed.size:
            f, more = _first(missed)
            yield name, t, f"face {f} is carved (displayOpacity 0) but not listed{more}"


def check_extent(tile: Tile) -> Iterator[Problem]:
    """extent contains points at every sample of either."""
    name = tokens.EXTENT
    if tile.attr(tokens.POINTS) is None:
        return
    if tile.attr(name) is None:
        yield name, None, "missing (the contract requires an extent wherever there are points)"
        return
    for t in tile.times(name, tokens.POINTS):
        ext, pts = tile.get(name, t), tile.get(tokens.POINTS, t)
        if ext is None or pts is None or len(pts) == 0:
            continue
        if ext.shape != (2, 3):
            yield name, t, f"has {len(ext)} values, an extent has 2 (min and max corners)"
            continue
        tol = EXTENT_RTOL * max(float(np.abs(pts).max()), float(np.abs(ext).max()))
        outside = np.flatnonzero(((pts < ext[0] - tol) | (pts > ext[1] + tol)).any(axis=1))
        if outside.size:
            i, more = _first(outside)
            yield name, t, (f"[{_g(ext[0])}, {_g(ext[1])}] does not contain point {i} "
                            f"{_g(pts[i])}{more}")


def check_unit_normals(tile: Tile) -> Iterator[Problem]:
    """primvars:normals are unit length."""
    name = tokens.NORMALS
    for t in tile.times(name):
        n = tile.get(name, t)
        if n is None or n.size == 0:
            continue
        length = fixed.norm(n.astype(np.float64))  # (N,)
        bad = np.flatnonzero(~(np.abs(length - 1.0) < NORMAL_TOL))  # NaN fails too
        if bad.size:
            i, more = _first(bad)
            yield name, t, f"normal {i} has length {_g(length[i])}, not 1{more}"


def check_opacity_range(tile: Tile) -> Iterator[Problem]:
    """primvars:displayOpacity in [0, 1]."""
    name = tokens.OPACITY
    for t in tile.times(name):
        op = tile.get(name, t)
        if op is None:
            continue
        bad = np.flatnonzero(~((op >= 0) & (op <= 1)))  # NaN fails too
        if bad.size:
            i, more = _first(bad)
            yield name, t, f"value {_g(op[i])} at face {i} is outside [0, 1]{more}"


def _ground_xy(prim: Usd.Prim, pts: np.ndarray) -> np.ndarray:
    """(N, 2) float64 — ground-plane x and y of stage-axis points: stage (X, Y) on a Z-up
    stage, (X, -Z) on a Y-up one (the ground frame keeps its right-handed x, y, up)."""
    p = pts.astype(np.float64)
    if UsdGeom.GetStageUpAxis(prim.GetStage()) == UsdGeom.Tokens.z:
        return p[:, :2]
    return np.stack([p[:, 0], -p[:, 2]], axis=1)


def fan_areas(xy: np.ndarray, idx: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Twice the signed areas of every face's fan triangles (c0, c_m, c_m+1), m = 1 .. n - 2,
    and the face each belongs to: (M,) float64, (M,) int64. A tile's quads are counter-clockwise
    seen from above, so every area is positive unless the face folds."""
    if len(counts) and len(idx) == 4 * len(counts) and np.all(counts == 4):  # a grid tile: quads only
        q = xy[idx.reshape(-1, 4)]  # (F, 4, 2)
        e1, e2, e3 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0], q[:, 3] - q[:, 0]
        areas = np.concatenate([e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0], e2[:, 0] * e3[:, 1] - e2[:, 1] * e3[:, 0]])
        return areas, np.tile(np.arange(len(counts)), 2)
    starts = np.cumsum(counts) - counts
    areas, faces = [], []
    for m in range(1, int(counts.max(initial=0)) - 1):
        f = np.flatnonzero(counts > m + 1)
        a, b, c = (xy[idx[starts[f] + o]] for o in (0, m, m + 1))
        areas.append((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
        faces.append(f)
    if not areas:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    return np.concatenate(areas), np.concatenate(faces)


def check_no_folded_faces(tile: Tile) -> Iterator[Problem]:
    """Every fan triangle of every face has positive signed area in the ground plane. Not
    without an authored upAxis: the ground plane is unknown (a built-in validator says so)."""
    name = tokens.POINTS
    if not tile.prim.GetStage().HasAuthoredMetadata(UsdGeom.Tokens.upAxis):
        return
    for t in tile.times(name, "faceVertexIndices", "faceVertexCounts"):
        pts, idx, counts = (tile.get(n, t) for n in (name, "faceVertexIndices", "faceVertexCounts"))
        if pts is None or idx is None or counts is None or len(pts) == 0:
            continue
        if int(counts.sum()) != len(idx) or np.any(idx < 0) or np.any(idx >= len(pts)) or np.any(counts < 3):
            continue  # check_topology reports it
        areas, faces = fan_areas(_ground_xy(tile.prim, pts.reshape(-1, 3)), idx, counts)
        bad = np.flatnonzero(~(areas > 0))  # NaN fails too
        if bad.size:
            folded = np.unique(faces[bad])
            f, more = _first(folded)
            corners = ", ".join(str(int(v)) for v in idx[int(np.cumsum(counts)[f] - counts[f]):][:int(counts[f])])
            yield name, t, (f"face {f} (points {corners}) folds: a triangle of its fan from its first corner "
                            f"has signed area {_g(0.5 * areas[bad[np.argmax(faces[bad] == f)]])} in the "
                            f"ground plane, not > 0{more}")


def first_frame(stage: Usd.Stage) -> float:
    """The first baked frame: customData layeredGround:frameRange[0] on the
    ground prim, else the stage's startTimeCode."""
    ground = stage.GetPrimAtPath(contract.GROUND_PATH)
    if ground:
        rng = ground.GetCustomDataByKey(contract.metadata_key(contract.FRAME_RANGE))
        if rng is not None:
            try:
                return float(rng[0])
            except (TypeError, IndexError, ValueError):
                pass
    return stage.GetStartTimeCode()


def check_first_frame_samples(tile: Tile) -> Iterator[Problem]:
    """Every time-sampled attribute of a tile reads the rest state before it changes:
    its first sample is at the first baked frame, or is a copy of the rest class's value."""
    first = first_frame(tile.prim.GetStage())
    if not tile.interval.Contains(first):
        return
    rest_path = Sdf.Path(contract.REST_PATH).AppendChild(tile.prim.GetName())
    rest = tile.prim.GetStage().GetPrimAtPath(rest_path)
    for attr in tile.prim.GetAuthoredAttributes():
        samples = attr.GetTimeSamples()
        if not samples or samples[0] <= first:
            continue
        rest_attr = rest.GetAttribute(attr.GetName()) if rest else None
        want = rest_attr.Get() if rest_attr else None
        got = attr.Get(samples[0])
        if want is None:
            yield attr.GetName(), None, (f"samples start at t={samples[0]:g}, after the first baked frame "
                                         f"t={first:g}, and <{rest_path}> has no "
                                         f"rest value to read before them")
        elif got is None or not np.array_equal(np.asarray(got), np.asarray(want)):
            yield attr.GetName(), samples[0], (f"the first sample is not the rest value of "
                                               f"<{rest_attr.GetPath()}>, so frames {first:g} to "
                                               f"{samples[0]:g} read a changed state")


#: (validator name, doc, check): the project's validators.
CHECKS: list[tuple[str, str, Callable[[Tile], Iterable[Problem]]]] = [
    ("PrimvarLengths", "Tile primvars have one value per face (uniform) or per point (vertex).",
     check_primvar_lengths),
    ("Topology", "Tile faceVertexIndices are in range and match faceVertexCounts.", check_topology),
    ("HoleIndices", "Tile holeIndices are sorted, unique, in range, and the faces of opacity 0.",
     check_hole_indices),
    ("Extent", "Tile extent contains the points at every sample.", check_extent),
    ("UnitNormals", "Tile primvars:normals are unit length.", check_unit_normals),
    ("OpacityRange", "Tile primvars:displayOpacity lies in [0, 1].", check_opacity_range),
    ("NoFoldedFaces", "Every tile face's fan triangles have positive area in the ground plane.",
     check_no_folded_faces),
    ("FirstFrameSamples", "Every time-sampled tile attribute has a sample at the first baked frame, "
     "or its first sample is the rest class's value.", check_first_frame_samples),
]
