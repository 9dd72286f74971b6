"""Painted softness: where the ground yields, read from the ground mesh or an image.

The ground mesh's float primvar ``primvars:layeredGround:softness`` (vertex, varying,
faceVarying, uniform or constant; time-sampled values are read at every frame), or the
image ``layeredGround:softnessField`` (channel ``softnessChannel``, read as
``restHeightField`` is: :mod:`.heightfield`), paints a softness s in [0, 1] over the
ground; both at once are refused. Only one that has a value below 1 is *used*: a
softness of 1 everywhere bakes exactly as none (the same output, stamped as before).

Sampling. Each grid vertex takes the value at its (x, y) on the ground mesh (nudged
off the mesh's edges by a ten-billionth of the rectangle, and onto the mesh's bound
where within a millionth of it, the float32 rounding of its border; one further out is
outside): the triangle of the mesh's highest crossing of the vertex's column, found by
:func:`..core.scanline.column_weights`, and the barycentric mix of its corners' values
(a uniform primvar: its face's value; constant: the one value); a vertex no triangle
covers takes 1. An image is laid over the mesh's ``primvars:st`` where it has one (the
st found the same way, the image sampled bilinearly at it as :class:`.heightfield.HeightField`
samples the rectangle, st (0, 0) to (1, 1) standing for the rectangle's corners), else
over the rectangle with the registration ``usdlayer maps`` writes (docs/maps.md).

What it does (:attr:`..core.state.GroundState.carvable`, ``rigid``): a face takes the
least softness of its four vertices, s_f, and collider carving reaches its layers
k < ceil(s_f * layerCount) only (k = 0 the top; less :data:`STEP_TOL` in the ceiling,
so sampling's rounding adds no layer); a vertex of softness 0 is never raised,
and a collider's penetration depth for the rings' lift is at most the carved depth
(:func:`..core.displacement.depth_cap`).
"""

from __future__ import annotations

import hashlib
from functools import cached_property

import numpy as np
from pxr import Usd, UsdGeom

from ..core.grid import Grid
from ..core.scanline import column_weights
from ..errors import ParameterError, SceneError
from ..params.check import where
from . import scene as scene_io
from .heightfield import HeightField, read_height_field

PRIMVAR = "layeredGround:softness"  #: the primvar's name (primvars:layeredGround:softness)
_INTERPOLATIONS = ("constant", "uniform", "varying", "vertex", "faceVarying")
#: columns sampled at once: bounds the crossings' memory
_BAND = 1 << 20
#: a vertex's carvable layers are ceil(s * layerCount - STEP_TOL): a softness within this
#: many layers of a step counts as the step, so the rounding of the sampling (a grid
#: vertex a few float32 ulps off a painted mesh vertex) adds no layer and keeps 0 rigid
STEP_TOL = 1e-4
#: each column's offset, as a fraction of the rectangle's extent: off the edges of the
#: mesh (a column on an edge shared by two triangles could miss both by rounding), far
#: too little to change a value by the tolerance
NUDGE = (1.4142135623e-10, 1.7320508075e-10)
#: a vertex this fraction of the rectangle's extent outside the mesh's bound is on it: the
#: float32 rounding of the mesh's border points (a vertex further out takes 1)
ONTO = 1e-6


def _when(t) -> str:
    return "at its default" if t.IsDefault() else f"at time {t.GetValue():g}"


class Softness:
    """The ground's painted softness, read and checked (:func:`read_softness`); :meth:`apply`
    sets a state's carving limits from it at a frame."""

    def __init__(self, ground: scene_io.GroundSpec, layers: int, *, primvar=None, corner_index=None,
                 tris=None, field: HeightField | None = None, st=None, animated: bool = False,
                 count: int = 0):
        self.ground, self.layers, self.count = ground, layers, count  #: count: the primvar's values
        self.primvar, self.corner_index, self.tris = primvar, corner_index, tris
        self.field, self.st = field, st  #: st: (T, 3, 2) float64, each triangle's corners' st
        self.animated = animated  #: the primvar has time samples: read at every frame
        self._weights: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._last: np.ndarray | None = None  #: the corner values the state holds
        self._set = False

    @cached_property
    def digest(self) -> str:
        """What paints the softness, as 32 hex digits: the primvar's interpolation and
        every authored value (each time sample's), or the image's pixels and the st laid
        under them, and the ground's triangles either way. A bake records it (contract v8):
        ``--resume`` and ``--edits`` refuse another painting."""
        h = hashlib.blake2b(digest_size=16)
        if self.primvar is not None:
            h.update(self.primvar.GetInterpolation().encode())
            times = self.primvar.GetAttr().GetTimeSamples()
            for t in times or [None]:
                at = Usd.TimeCode.Default() if t is None else Usd.TimeCode(t)
                h.update(np.float64(np.nan if t is None else t).tobytes())
                h.update(np.ascontiguousarray(self.primvar.ComputeFlattened(at), dtype=np.float64))
        else:
            h.update(np.ascontiguousarray(self.field.values, dtype=np.float64))
            h.update(b"st" if self.st is not None else b"rect")
            if self.st is not None:
                h.update(np.ascontiguousarray(self.st, dtype=np.float64))
        if self.tris is not None:
            h.update(np.ascontiguousarray(self.tris, dtype=np.float64))
        return h.hexdigest()

    def apply(self, state, t: float) -> bool:
        """Set ``state``'s :attr:`carvable` and :attr:`rigid` (over its grid, a window of
        the ground's) from the softness at time ``t``; returns whether they changed."""
        if self._set and not self.animated:
            return False
        values = None
        if self.primvar is not None:
            values = _read(self.primvar, Usd.TimeCode(t), self.ground.path, self.count, quiet=True)
            if self._set and np.array_equal(values, self._last):
                return False
        s = self.vertex_values(state.grid, values)
        carvable, rigid = limits(s, self.layers)
        changed = not (_same(carvable, state.carvable) and _same(rigid, state.rigid))
        state.carvable, state.rigid = carvable, rigid
        self._last, self._set = values, True
        if not self.animated:  # sampled once for good: its columns' triangles and weights go
            self._weights.clear()  # (a 4096-square window's are 540 MB)
        return changed

    def vertex_values(self, g: Grid, values: np.ndarray | None) -> np.ndarray:
        """(nv + 1, nu + 1) float64 — the softness at the vertices of ``g`` (a window's alike),
        from the primvar's ``values`` (flattened), or the image."""
        xs, ys = g.vertex_x, g.vertex_y
        if self.field is not None and self.st is None:
            return self.field.sample(self.ground.rect, xs, ys)
        tri, w = self._columns(g)
        hit = tri >= 0
        out = np.ones(tri.shape)
        if self.field is None:
            out[hit] = _mix(w[hit], values[self.corner_index][tri[hit]])
            return out
        st = _mix(w[hit, :, None], self.st[tri[hit]])
        out[hit] = self.field.sample_points((0.0, 0.0, 1.0, 1.0), st[:, 0], st[:, 1])
        return out

    def _columns(self, g: Grid) -> tuple[np.ndarray, np.ndarray]:
        """The triangle and weights of each vertex column of ``g``, at the rest surface's columns."""
        key = (g.j_off, g.i_off, g.nv, g.nu)
        if key not in self._weights:
            rect, tris = self.ground.rect, self.tris
            extent = max(rect[2] - rect[0], rect[3] - rect[1])
            lo = tris[..., :2].min(axis=(0, 1)) if len(tris) else np.zeros(2)
            hi = tris[..., :2].max(axis=(0, 1)) if len(tris) else np.zeros(2)
            # nudged off the edges inside the mesh, and onto its bound where within float32 rounding
            # of it (a border vertex); a vertex further out stays out: it takes 1
            tol = ONTO * extent
            cx = _onto(g.vertex_x + NUDGE[0] * extent, lo[0], hi[0], tol)
            cy = _onto(g.vertex_y + NUDGE[1] * extent, lo[1], hi[1], tol)
            rows = max(1, _BAND // len(cx))
            parts = [column_weights(self.tris, cx, cy[j:j + rows]) for j in range(0, len(cy), rows)]
            self._weights[key] = (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
        return self._weights[key]


def _onto(v: np.ndarray, lo: float, hi: float, tol: float) -> np.ndarray:
    """``v`` clipped onto [lo, hi] where it lies within ``tol`` of it, else as it is."""
    return np.where((v >= lo - tol) & (v <= hi + tol), np.clip(v, lo, hi), v)


def _mix(w: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Barycentric mix of corner values, elementwise in a fixed order (no BLAS: core.fixed)."""
    return w[:, 0] * corners[:, 0] + w[:, 1] * corners[:, 1] + w[:, 2] * corners[:, 2]


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))


def limits(s: np.ndarray, layers: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """From vertex softness (nv + 1, nu + 1): each vertex's layers ceil(s * layers - STEP_TOL)
    in [0, layers]; each face's carvable layers, the least of its four vertices' (the
    least softness's: ceil is monotonic), (nv, nu) int16; and the rigid vertices (none).
    Both None where every face may carve every layer (softness 1: the core's path
    without softness)."""
    k = np.clip(np.ceil(np.asarray(s, dtype=np.float64) * layers - STEP_TOL), 0, layers).astype(np.int16)
    carvable = np.minimum(np.minimum(k[:-1, :-1], k[1:, :-1]), np.minimum(k[:-1, 1:], k[1:, 1:]))
    if int(carvable.min(initial=layers)) >= layers:
        return None, None
    return carvable, k == 0


def _read(primvar, t, path: str, expected: int, *, quiet: bool = False) -> np.ndarray:
    """The primvar's flattened values at ``t`` (float64), checked: length ``expected``,
    each in [0, 1]; ParameterError in one line naming the prim, the time and the value."""
    got = primvar.ComputeFlattened(t)
    name = f"<{path}>.primvars:{PRIMVAR}"
    if got is None:
        raise ParameterError(f"{name} has no value {_when(t)}")
    try:
        v = np.asarray(got, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} is a {primvar.GetTypeName()}, not a float array") from None
    if len(v) != expected:
        raise ParameterError(f"{name} ({primvar.GetInterpolation()}) holds {len(v)} values {_when(t)}, "
                             f"not the {expected} its interpolation takes on this mesh")
    if not quiet:
        bad = np.flatnonzero(~((v >= 0) & (v <= 1)))
        if len(bad):
            raise ParameterError(f"{name} {_when(t)} holds {v[bad[0]]:g} (element {int(bad[0])}): softness "
                                 f"is 0 (rigid) to 1 (as without it)")
    return v


def read_softness(scene: scene_io.Scene, params, grid: Grid) -> Softness | None:
    """The ground's painted softness, read and checked, or None when none is painted or
    every value is 1. Raises ParameterError (exit 2) in one line for both forms at once,
    a value outside [0, 1], a primvar of the wrong length or an unreadable image."""
    spec = scene.ground
    prim = scene.stage.GetPrimAtPath(spec.path)
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(PRIMVAR) if prim else None
    painted = bool(pv) and pv.HasAuthoredValue()
    image = params.softness_field
    origin = where(params.origin.get("softness_field", "default"), "softness_field")
    if painted and image:
        raise ParameterError(f"the ground <{spec.path}> has both primvars:{PRIMVAR} and {origin} = "
                             f"@{image}@: paint softness one way, not both")
    if not (painted or image):
        return None
    is_mesh = bool(prim) and prim.IsA(UsdGeom.Mesh)
    if painted and not is_mesh:
        raise ParameterError(f"the ground <{spec.path}> is no Mesh: primvars:{PRIMVAR} paints a mesh's vertices")
    t0 = scene.stage.GetStartTimeCode()
    tris = corners = face = idx = None
    if is_mesh:
        corners, face, idx = scene_io.fan(prim, t0)
        if not len(corners):
            tris = np.zeros((0, 3, 3))
        elif params.rest_surface == "ground" and spec.triangles is not None:  # (the rest surface's: the same)
            tris = spec.triangles
        else:
            tris = scene_io.world_triangles(scene, prim, t0)
    if image:
        try:
            field = read_height_field(image, int(params.softness_channel), origin=origin)
        except SceneError as e:
            raise ParameterError(str(e)) from None
        bad = np.argwhere(~((field.values >= 0) & (field.values <= 1)))
        if len(bad):
            r, c = (int(x) for x in bad[0])
            raise ParameterError(f"{origin} @{image}@ holds {field.values[r, c]:g} at pixel column {c}, row {r}: "
                                 f"softness is 0 (rigid) to 1 (as without it)")
        if float(field.values.min()) >= 1.0:
            return None
        st = None
        stv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st") if is_mesh else None
        if stv and stv.HasAuthoredValue() and len(corners):
            n = _expected(prim, stv.GetInterpolation(), t0, idx)
            got = stv.ComputeFlattened(t0)
            uv = np.asarray(got if got is not None else [], dtype=np.float64).reshape(-1, 2)
            if len(uv) != n:
                raise ParameterError(f"<{spec.path}>.primvars:st ({stv.GetInterpolation()}) holds {len(uv)} "
                                     f"values at time {t0:g}, not the {n} its interpolation takes on this mesh: "
                                     f"{origin} is laid over it")
            st = uv[_corner_index(stv.GetInterpolation(), corners, face, idx)]
        return Softness(spec, grid.layers, field=field, st=st, tris=tris)
    interp = pv.GetInterpolation()
    if interp not in _INTERPOLATIONS:
        raise ParameterError(f"<{spec.path}>.primvars:{PRIMVAR} has interpolation {interp!r}, none of "
                             f"{', '.join(_INTERPOLATIONS)}")
    n = _expected(prim, interp, t0, idx)
    times = pv.GetAttr().GetTimeSamples()
    lowest = min(float(_read(pv, Usd.TimeCode(t) if times else Usd.TimeCode.Default(), spec.path, n).min(initial=1.0))
                 for t in (times or [None]))
    if lowest >= 1.0:
        return None
    soft = Softness(spec, grid.layers, primvar=pv, corner_index=_corner_index(interp, corners, face, idx),
                    tris=tris, animated=len(times) > 1, count=n)
    return soft


def _expected(prim, interp: str, t, idx: np.ndarray) -> int:
    """How many values a primvar of ``interp`` holds on the mesh ``prim``."""
    mesh = UsdGeom.Mesh(prim)
    if interp in ("vertex", "varying"):
        return len(mesh.GetPointsAttr().Get(t) or [])
    if interp == "faceVarying":
        return len(idx)
    if interp == "uniform":
        return len(mesh.GetFaceVertexCountsAttr().Get(t) or [])
    return 1


def _corner_index(interp: str, corners: np.ndarray, face: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(T, 3) int64 — the value of each triangle corner, as an index into the primvar's values."""
    if interp in ("vertex", "varying"):
        return idx[corners]
    if interp == "faceVarying":
        return corners
    if interp == "uniform":
        return np.repeat(face[:, None], 3, axis=1)
    return np.zeros_like(corners)
