"""Fresh matter that fills trails back in: ``accumulationRate`` (issue 28, item 3).

The rate is in layer spacings of fresh matter per second of shot time, keyable;
its keys are integrated over shot time: the amount fallen by shot time ``s``
seconds is ``A(s)``, the integral from 0 to ``s`` of the rate, exact for
keys that interpolate linearly and hold outside (:func:`amount`). Over one
frame's interval (t0, t1], every column takes what ``A`` passed:

- **holes** fill from the bottom up: a column whose top layer is carved and
  that no collider is in at this frame gets ``floor(A(t1)) - floor(A(t0))``
  whole voxels back, from the deepest carved layer of its open hole up (the
  carved layers counted from the top, :func:`.settle.depth`; a tunnel under
  an opaque face is no open hole). Restored faces lose their rim normals as
  refilled ones do (:func:`.settle._rest_normals_where_whole`);
- **the top layer's displacement** returns toward rest by the same height:
  a raised rim settles, a lowered vertex rises, in *ticks* of ``1 /``
  :data:`TICKS` layer spacing, ``floor(A(t1) * TICKS) - floor(A(t0) * TICKS)``
  of them. A vertex's height is held as a whole number of ticks from its first
  step on (``q * k``, ``q = spacing / TICKS``, ``k`` the fewest ticks reaching
  it): ``n`` ticks lower it to ``q * max(k - n, 0)``, so two intervals give
  exactly what their union gives, bit for bit.

Both step at fixed shot times, whole voxels and whole ticks, and both compose
exactly, so given the same state when the colliders stop, the result at every
shared shot time is the same at any frame rate (as settling's: :mod:`.settle`).
Each column is its own: no neighbour is read, so a region bake's columns are
the serial bake's. Only columns with a carved top face or a displaced vertex
change; :class:`Accumulation` keeps the tiles that may hold one, so a frame
costs the trails, not the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .collision import LayerHit
from .grid import rest_normals
from .settle import _rest_normals_where_whole, depth, occupied_top
from .state import OPACITY, OPAQUE, POINTS, GroundState

#: Ticks of the displacement's return to rest in one layer spacing (a power of two: the
#: amount's scaling by it is exact).
TICKS = 2 ** 16


def on(rate) -> bool:
    """Whether a value of ``accumulation_rate`` (a number, or keyed: anything with
    ``samples``) accumulates anything."""
    samples = getattr(rate, "samples", None)
    return any(v > 0 for _, v in samples) if samples is not None else rate > 0


def amount(rate, t: float, fps: float) -> float:
    """A: the layer spacings fallen from shot time 0 to timecode ``t`` (``fps`` timecodes a
    second), the integral of ``rate`` (a number, or keyed: ``samples`` of (timecode, rate),
    linear between them, held outside); negative before time 0."""
    s = t / fps
    samples = getattr(rate, "samples", None)
    if samples is None:
        return float(rate) * s
    pts = [(float(tk) / fps, float(v)) for tk, v in samples]
    return _integral(pts, s) - _integral(pts, 0.0)


def _integral(pts: list[tuple[float, float]], s: float) -> float:
    """The integral of the piecewise-linear rate through ``pts`` (seconds, rate) from the
    first key to ``s`` (negative before it): trapezoids between keys, held outside."""
    u0, r0 = pts[0]
    if s <= u0:
        return r0 * (s - u0)
    total = 0.0
    for (ua, ra), (ub, rb) in zip(pts, pts[1:]):
        if s < ub:
            w = (s - ua) / (ub - ua)
            return total + (s - ua) * (ra + ((1.0 - w) * ra + w * rb)) * 0.5
        total += (ub - ua) * (ra + rb) * 0.5
    un, rn = pts[-1]
    return total + rn * (s - un)


def ticks(rate, t: float, fps: float) -> int:
    """floor(A(t) * TICKS), A of :func:`amount` (to 1e-9 of a spacing, as settling's steps):
    the ticks fallen by timecode ``t``; ``ticks // TICKS`` are the whole spacings."""
    return math.floor((amount(rate, t, fps) + 1e-9) * TICKS)


@dataclass
class Accrual:
    """What one frame's interval adds to every column: ``voxels`` whole cells to each open
    hole, ``ticks`` of ``1 / TICKS`` spacing of height toward rest to each displaced vertex."""

    voxels: int = 0
    ticks: int = 0
    #: the tiles tracked (:class:`Accumulation`), updated in place; None: every tile is looked at
    source: "Accumulation | None" = None


@dataclass
class AccumulateStats:
    """What :func:`accumulate` did at one frame."""

    voxels: int = 0  #: carved voxels made opaque again
    displaced: float = 0.0  #: change of the volume above the rest surface, stage units^3 (<= 0 for rims)


class Accumulation:
    """A bake's accumulation: its rate, the frame rate, and the tiles of the state that may
    hold a carved top face or a displaced vertex (every other column is left as it is)."""

    def __init__(self, rate, fps: float):
        self.rate, self.fps = rate, fps
        #: (tiles_v, tiles_u) bool over the state's window, None until the first frame looks
        self.live: np.ndarray | None = None

    @classmethod
    def of(cls, rate, fps: float) -> "Accumulation | None":
        """The accumulation of a bake with ``accumulation_rate`` = ``rate``; None when it is off."""
        return cls(rate, fps) if on(rate) else None

    def due(self, t0: float | None, t1: float) -> Accrual:
        """What the interval (t0, t1] (timecodes) adds; None ``t0``: the first frame, nothing."""
        if t0 is None:
            return Accrual(source=self)
        a, b = ticks(self.rate, t0, self.fps), ticks(self.rate, t1, self.fps)
        if b <= a:  # (a rate keyed to 0 holds; never less)
            return Accrual(source=self)
        return Accrual(b // TICKS - a // TICKS, b - a, self)

    def saw(self, state: GroundState, dirty: dict) -> None:
        """The tiles a frame changed (``GroundState.take_dirty``: the ground's (layer, row,
        column)) may hold a carved top face or a displaced vertex now (an edit's too)."""
        if self.live is None:
            return
        r0, c0 = state.grid.tile_origin
        for (k, r, c), what in dirty.items():
            if k == 0 and (OPACITY in what or POINTS in what):
                self.live[r - r0, c - c0] = True

    def tiles(self, state: GroundState) -> np.ndarray:
        """The tiles to look at this frame: those found at the first frame, and every tile
        whose top layer changed since (this frame's marks included)."""
        g = state.grid
        if self.live is None or self.live.shape != (g.tiles_v, g.tiles_u):
            self.live = _live(state, 0, g.tiles_v, 0, g.tiles_u)
        else:
            for kind in (OPACITY, POINTS):
                got = state.dirty_tiles(0, kind)
                if got:
                    rr, cc = np.array(sorted(got)).T
                    self.live[rr, cc] = True
        return self.live


def _tiles_any(mask: np.ndarray, t: int) -> np.ndarray:
    """Per tile of side ``t``, whether any face of ``mask`` (faces from a tile corner) is set."""
    h, w = mask.shape
    H, W = -(-h // t) * t, -(-w // t) * t
    if (H, W) != (h, w):
        m = np.zeros((H, W), dtype=bool)
        m[:h, :w] = mask
        mask = m
    return mask.reshape(H // t, t, W // t, t).any(axis=(1, 3))


def _live(state: GroundState, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    """(r1 - r0, c1 - c0) bool — the tiles of the state's tile range whose top layer has a
    carved face or a face with a displaced vertex."""
    g = state.grid
    j0, _, i0, _ = g.tile_faces(r0, c0)
    _, j1, _, i1 = g.tile_faces(r1 - 1, c1 - 1)
    v = state.displacement[j0:j1 + 1, i0:i1 + 1] != 0
    faces = (state.opacity[0, j0:j1, i0:i1] == 0) | v[:-1, :-1] | v[1:, :-1] | v[:-1, 1:] | v[1:, 1:]
    return _tiles_any(faces, g.tile)


def fewest_ticks(x: np.ndarray, q: float) -> np.ndarray:
    """(n,) float64, whole numbers — for each ``x`` >= 0, the fewest ``k`` with ``q * k >= x``
    in float64 (``q * k`` computed as here): for ``x = q * m``, ``m`` itself."""
    k = np.ceil(x / q)
    for _ in range(4):  # x / q is within an ulp: one step each way at most
        up = q * k < x
        down = (k > 0) & (q * (k - 1) >= x)
        if not (up.any() or down.any()):
            break
        k = k + up - down
    return k


def accumulate(state: GroundState, accrual: Accrual, hits: list[LayerHit], locked: np.ndarray) -> AccumulateStats:
    """Add one frame's accrual (see the module). ``hits``: every collider's at this frame
    (a column one is in keeps its hole); ``locked``: rim-locked top-layer vertices, updated."""
    g = state.grid
    stats = AccumulateStats()
    src = accrual.source
    live = src.tiles(state) if src is not None else np.ones((g.tiles_v, g.tiles_u), dtype=bool)
    if accrual.voxels <= 0 and accrual.ticks <= 0:
        return stats
    rows, cols = np.flatnonzero(live.any(axis=1)), np.flatnonzero(live.any(axis=0))
    if not len(rows):
        return stats
    r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    j0, _, i0, _ = g.tile_faces(r0, c0)
    _, j1, _, i1 = g.tile_faces(r1 - 1, c1 - 1)
    if accrual.voxels > 0:
        stats.voxels = _fill(state, (j0, j1, i0, i1), accrual.voxels, hits, locked)
    if accrual.ticks > 0:
        stats.displaced = _toward_rest(state, (j0, j1 + 1, i0, i1 + 1), accrual.ticks, locked)
    if src is not None:  # tiles left wholly at rest are no longer looked at
        live[r0:r1, c0:c1] = _live(state, r0, r1, c0, c1)
    return stats


def _fill(state: GroundState, win: tuple[int, int, int, int], voxels: int, hits: list[LayerHit],
          locked: np.ndarray) -> int:
    """Each open hole of the face window that no collider is in gets ``voxels`` cells back,
    from its bottom up; returns the cells restored."""
    g = state.grid
    j0, j1, i0, i1 = win
    fj, fi = np.nonzero(state.opacity[0, j0:j1, i0:i1] == 0)
    if not len(fj):
        return 0
    free = occupied_top(hits, win, g.layers)[fj, fi] == g.layers
    fj, fi = fj[free] + j0, fi[free] + i0
    if not len(fj):
        return 0
    d = depth(state.opacity[:, fj, fi] == 0)  # (n,): the open hole of each column
    low = np.maximum(d - voxels, 0)
    counts = d - low
    col = np.repeat(np.arange(len(fj)), counts)
    kk = low[col] + (np.arange(len(col)) - np.repeat(np.cumsum(counts) - counts, counts))
    jj, ii = fj[col], fi[col]
    n = state.set_voxels(kk, jj, ii, OPAQUE)
    _rest_normals_where_whole(state, kk, jj, ii, locked)
    return n


def _toward_rest(state: GroundState, vwin: tuple[int, int, int, int], n: int, locked: np.ndarray) -> float:
    """Every displaced vertex of the vertex window ``n`` ticks toward rest (see the module);
    the normals around them follow. Returns the change of the volume above rest."""
    g = state.grid
    j0, j1, i0, i1 = vwin
    old = state.displacement[j0:j1, i0:i1]
    vj, vi = np.nonzero(old)
    if not len(vj):
        return 0.0
    d = old[vj, vi]
    q = g.spacing / TICKS
    k = fewest_ticks(np.abs(d), q)
    size = q * np.maximum(k - n, 0.0)
    new = np.where(d > 0, size, -size) + 0.0  # (+ 0.0: no -0)
    volume = float((np.maximum(new, 0.0) - np.maximum(d, 0.0)).sum()) * (g.du * g.dv)
    full = old.copy()
    full[vj, vi] = new
    changed = np.zeros(old.shape, dtype=bool)
    changed[vj, vi] = new != d
    state.set_displacement(vwin, full)
    _normals_around(state, vwin, changed, locked)
    return volume


def _normals_around(state: GroundState, vwin: tuple[int, int, int, int], changed: np.ndarray,
                    locked: np.ndarray) -> None:
    """The top layer's geometry normals at the vertices beside (and at) those ``changed``
    (over the vertex window), where ``locked`` does not hold them, as
    :func:`.displacement.top_normals` computes them."""
    if not changed.any():
        return
    g = state.grid
    near = changed.copy()
    near[1:] |= changed[:-1]
    near[:-1] |= changed[1:]
    wide = near.copy()
    wide[:, 1:] |= near[:, :-1]
    wide[:, :-1] |= near[:, 1:]
    rj, ri = np.flatnonzero(wide.any(axis=1)), np.flatnonzero(wide.any(axis=0))
    j0, i0 = vwin[0], vwin[2]
    a0, a1, b0, b1 = j0 + int(rj[0]), j0 + int(rj[-1]) + 1, i0 + int(ri[0]), i0 + int(ri[-1]) + 1
    # one vertex more on each side, so the window's border takes central differences
    e0, e1, f0, f1 = max(a0 - 1, 0), min(a1 + 1, g.nv + 1), max(b0 - 1, 0), min(b1 + 1, g.nu + 1)
    h = state.rest[e0:e1, f0:f1] + state.displacement[e0:e1, f0:f1]
    nrm = rest_normals(h, g.du, g.dv)[a0 - e0:a1 - e0, b0 - f0:b1 - f0]
    at = wide[a0 - j0:a1 - j0, b0 - i0:b1 - i0] & ~locked[a0:a1, b0:b1]
    vj, vi = np.nonzero(at)
    state.set_normals(0, vj + a0, vi + b0, nrm[vj, vi])
