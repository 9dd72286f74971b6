"""Which faces of which layers a posed collider covers (thesis III.2.1, IV.3).

A face of layer ``k`` is in collision when its centre, at the layer's rest
height, is inside the collider. Only the layers that the collider's vertical
extent crosses are tested, and in them only the faces under its footprint
grown by one face: the thesis's grown-selection window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Iterable, NamedTuple

import numpy as np

from . import fixed
from .caps import open_columns_inside
from .grid import Grid
from .scanline import column_points, columns_inside, columns_winding, reaching
from .shapes import Bounds, MeshShape, Shape

#: A collider that moves more than this fraction of a cell between two samples
#: is sampled again in between, so the tunnel it leaves has no gaps.
SUBSTEP_FRACTION = 0.5


@dataclass
class Posed:
    """A collider at one instant, in the ground frame."""

    name: str  #: the prim path, for messages and to order colliders
    shape: Shape  #: in the collider's local frame
    to_ground: np.ndarray  #: (4, 4) float64 — local to ground frame, column vectors
    #: (V, 3) float64 — a mesh collider's points in the ground frame (None for
    #: the analytic shapes): a deforming mesh is tested there, and sub-steps
    #: follow the farthest moving point
    ground_vertices: np.ndarray | None = None

    @cached_property
    def to_local(self) -> np.ndarray:
        return fixed.inverse_affine(self.to_ground)

    @cached_property
    def corners(self) -> np.ndarray:
        """(8, 3) float64 — the local bound's corners in the ground frame."""
        lo, hi = self.shape.bounds()
        c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        return fixed.affine(c, self.to_ground)

    @property
    def centre(self) -> np.ndarray:
        """(3,) float64 — the centre of :attr:`ground_bounds`: the point whose
        motion between two frames is the collider's velocity."""
        lo, hi = self.ground_bounds
        return 0.5 * (lo + hi)

    @cached_property
    def ground_bounds(self) -> Bounds:
        """The ground-frame bound of the local bound's corners."""
        return Bounds(self.corners.min(axis=0), self.corners.max(axis=0))

    def to_local_points(self, p: np.ndarray) -> np.ndarray:
        """Ground-frame points (N, 3) float64 into the local frame, float64."""
        return fixed.affine(p, self.to_local)

    def normals_to_ground(self, n: np.ndarray) -> np.ndarray:
        """Local-frame normals (N, 3) into unit ground-frame normals."""
        g = fixed.transform(n, self.to_local[:3, :3].T)  # inverse transpose of to_ground
        return g / np.maximum(fixed.norm(g), 1e-300)[:, None]


@dataclass
class LayerHit:
    """Faces of one layer inside a collider, over a face window.

    The hits of one :func:`collide` call share ``stack``, the masks of layers
    ``stack_start, stack_start + 1, ...`` over the window (empty layers included).
    """

    layer: int
    window: tuple[int, int, int, int]  #: (j0, j1, i0, i1) half-open face window
    mask: np.ndarray  #: (j1 - j0, i1 - i0) bool — face centre inside
    stack: np.ndarray | None = None  #: (layers, j1 - j0, i1 - i0) bool
    stack_start: int = 0


def _hits(ks: np.ndarray, win: tuple[int, int, int, int], inside: np.ndarray) -> list[LayerHit]:
    any_k = inside.any(axis=(1, 2))
    k0 = int(ks[0])
    return [LayerHit(int(ks[n]), win, inside[n], inside, k0) for n in np.flatnonzero(any_k).tolist()]


def within(hits: list[LayerHit], carvable: np.ndarray) -> list[LayerHit]:
    """The hits of one :func:`collide` call in the layers painted softness lets be
    carved: layer k of face (j, i) only where k < ``carvable[j, i]`` ((nv, nu), the
    state's :attr:`.state.GroundState.carvable`). The same hits where it takes none away."""
    if not hits:
        return hits
    h = hits[0]
    j0, j1, i0, i1 = h.window
    ks = np.arange(h.stack_start, h.stack_start + len(h.stack))
    allowed = ks[:, None, None] < carvable[None, j0:j1, i0:i1]
    if allowed.all():
        return hits
    return _hits(ks, h.window, h.stack & allowed)


def vertex_window(grid: Grid, posed: Posed, grow: int) -> tuple[int, int, int, int] | None:
    """Vertices ``(j0, j1, i0, i1)`` (half-open) of the faces under a collider's
    ground bound grown by ``grow`` faces, or None off the grid."""
    lo, hi = posed.ground_bounds
    fw = grid.face_window(lo[0], lo[1], hi[0], hi[1], grow=grow)
    if fw is None:
        return None
    j0, j1, i0, i1 = fw
    return j0, j1 + 1, i0, i1 + 1


def hit_mask(hits: list[LayerHit], layer: int, vwin: tuple[int, int, int, int]) -> np.ndarray | None:
    """(j1 - j0 - 1, i1 - i0 - 1) bool — faces of ``layer`` that any of ``hits``
    covers, over the faces of the vertex window ``vwin``; None when no hit is
    of that layer."""
    j0, j1, i0, i1 = vwin
    out = None
    for h in hits:
        if h.layer != layer:
            continue
        a0, a1, b0, b1 = h.window
        if out is None:
            out = np.zeros((j1 - j0 - 1, i1 - i0 - 1), dtype=bool)
        ja, jb = max(a0, j0), min(a1, j1 - 1)
        ia, ib = max(b0, i0), min(b1, i1 - 1)
        if ja < jb and ia < ib:
            out[ja - j0:jb - j0, ia - i0:ib - i0] |= h.mask[ja - a0:jb - a0, ia - b0:ib - b0]
    return out


def footprint(hits: list[LayerHit], vwin: tuple[int, int, int, int]) -> np.ndarray | None:
    """Faces hit in any layer, projected onto the faces of the vertex window
    ``vwin`` (as :func:`hit_mask`); None when there is no hit."""
    out = None
    for k in sorted({h.layer for h in hits}):
        m = hit_mask(hits, k, vwin)
        if m is not None:
            out = m if out is None else out | m
    return out


def _layers_met(grid: Grid, face_heights: np.ndarray, posed: Posed):
    """The face window under ``posed``'s bound grown by one face, and the layers
    whose face centres its vertical extent meets there: ``(win, ks)``, or None."""
    lo, hi = posed.ground_bounds
    win = grid.face_window(lo[0], lo[1], hi[0], hi[1], grow=1)
    if win is None:
        return None
    j0, j1, i0, i1 = win
    hc = face_heights[j0:j1, i0:i1]
    s = grid.spacing
    # Layer k's centres sit at hc - k s; keep the k whose range meets [lo.h, hi.h].
    k0 = max(0, math.ceil((float(hc.min()) - hi[2]) / s - 1e-9))
    k1 = min(grid.layers - 1, math.floor((float(hc.max()) - lo[2]) / s + 1e-9))
    return None if k0 > k1 else (win, np.arange(k0, k1 + 1))


def reaches(grid: Grid, face_heights: np.ndarray, posed: Posed) -> bool:
    """Whether ``posed``'s bound meets the layers: :func:`collide` tests its inside there."""
    return _layers_met(grid, face_heights, posed) is not None


def shaped_nothing(name: str, ground: str, frames: str, grid: Grid, face_heights: np.ndarray,
                   poses: Iterable[tuple[float, Posed]]) -> str:
    """The warning for collider ``name``, which carved no face over ``frames``
    (``poses``: its ``(time, pose)`` there, read until one answers). A sheet
    (:attr:`MeshShape.sheet`) whose bound met the layers crossed the ground
    with no inside to carve; any other collider never reached it."""
    for t, posed in poses:
        shape = posed.shape
        if not isinstance(shape, MeshShape) or shape.watertight:
            break  # it has an inside: it never reached a face centre
        if reaches(grid, face_heights, posed) and shape.sheet:
            return (f"collider <{name}> crossed the ground <{ground}> (first at time {t:g} of frames {frames}) "
                    f"but has no inside, so it shapes nothing: it is an open sheet whose faces enclose no "
                    f"volume, and only a collider's inside carves; give it thickness or close it to collide")
    return f"collider <{name}> never touched the ground <{ground}> over frames {frames}; it leaves the ground untouched"


def collide(grid: Grid, face_heights: np.ndarray, posed: Posed) -> list[LayerHit]:
    """Faces of every layer whose centre is inside ``posed``.

    face_heights : (nv, nu) float64 — rest height of the top layer's face centres
    """
    met = _layers_met(grid, face_heights, posed)
    if met is None:
        return []
    win, ks = met
    j0, j1, i0, i1 = win
    hc = face_heights[j0:j1, i0:i1]
    s = grid.spacing
    xs, ys = grid.face_x(i0, i1), grid.face_y(j0, j1)
    nj, ni, nk = j1 - j0, i1 - i0, len(ks)
    shape = posed.shape
    heights = hc[None, :, :] - s * ks[:, None, None]
    if isinstance(shape, MeshShape):
        # rigid or deforming, by the float64 scanline: the same bits on every
        # machine, where a ray caster's answer near an edge is not
        gv = posed.ground_vertices
        if gv is None:
            gv = fixed.affine(shape.vertices, posed.to_ground)
        if not shape.watertight:
            return _hits(ks, win, open_columns_inside(shape, gv, posed.to_local, xs, ys, heights))
        sealed, t = shape.sealed, shape.triangles
        if sealed:
            t = t[reaching(gv, t, float(heights.max()))]
        tris = np.take(gv, t, axis=0)  # (T, 3, 3); take: 4x faster
        if _mirrors(posed):  # wound inward in the ground frame: its winding number is -1 inside
            return _hits(ks, win, columns_winding(tris, xs, ys, heights, sealed=sealed) < 0)
        return _hits(ks, win, columns_inside(tris, xs, ys, heights, sealed=sealed))
    inside = posed.shape.contains(posed.to_local_points(column_points(xs, ys, heights)))
    return _hits(ks, win, inside.reshape(nk, nj, ni))


def _mirrors(posed: Posed) -> bool:
    """Whether the pose mirrors: it turns the sign of winding numbers in the ground frame."""
    m = posed.to_ground[:3, :3]
    return fixed.det3(m) < 0


class Substeps(NamedTuple):
    """Answer of :func:`substep_count`."""

    count: int  #: sample at ``t_prev + k (t - t_prev) / count`` for k = 1..count
    capped: bool  #: true when ``max_substeps`` limited the count


def substep_count(prev: Posed, cur: Posed, cell: float, max_substeps: int, *,
                  displacement: float | None = None) -> Substeps:
    """Samples needed between two poses so no point moves more than half a cell.

    displacement : the largest motion to cover, when the caller knows which
        points matter (a deforming collider's points in the ground,
        :func:`.contact.contact_displacement`); by default every corner of the
        bound and every mesh vertex.
    """
    if prev is cur:
        return Substeps(1, False)
    if displacement is not None:
        disp = displacement
    else:
        disp = float(np.max(fixed.norm(cur.corners - prev.corners)))
        pv, cv = prev.ground_vertices, cur.ground_vertices
        if pv is not None and cv is not None and pv.shape == cv.shape:
            disp = max(disp, float(np.max(fixed.norm(cv - pv))))
    n = max(1, math.ceil(disp / (SUBSTEP_FRACTION * cell) - 1e-9))
    return Substeps(min(n, max_substeps), n > max_substeps)
