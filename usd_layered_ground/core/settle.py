"""Matter that moves: refill on revisit, and settling (thesis VI.1).

Carving alone is monotonic: a carved face never turns opaque again. Two rules
move matter back, each in whole *voxels* (one face of one layer,
``du * dv * spacing`` of volume), so every change is counted exactly.

**Refill** (``refill``, a fraction): where a collider's rise lands next to an
old open hole (a column whose top layer is carved, that no collider is in
at this frame), that fraction of the volume of the rise there (within the
rings' width of the hole) falls into the hole instead. It restores the hole's voxels from the
bottom up, deepest first, and the rise next to it is lowered by exactly the volume restored.
Restored faces lose their rim normals (a vertex whose faces in its layer are
all opaque again takes the rest surface's normal; in the top layer, its
geometry's) and the top layer's vertices there are no longer rim-locked.

**Settling** (``repose_angle``, ``settle_rate``): at fixed times, ``settle_rate``
per second of shot time (so the result does not depend on the frame rate),
every settling step

- lets each wall steeper than the angle of repose slump (under a raised rim
  too: the rim's volume is the top layer's displacement, which stays on its
  vertices when the face under it is carved): between two neighbouring columns whose surfaces (rest height less the carved layers
  from the top; a collider in the column is a floor) differ by more than
  ``tan(repose) * cell``, one voxel moves from the top of the higher column to
  the bottom of the hole in the lower one, above any collider in it, so
  matter closes over a collider sitting in sand. The pairs are taken along
  x then y, even pairs then odd ones (by the ground's own index), so each
  column takes part once per pass and the result is the same whatever window
  is computed;
- drops every unsupported tunnel roof by one layer: in a column with no
  collider in it, the top voxel of its first opaque run is carved and the voxel
  under that run is restored;
- flattens every rim steeper than the angle: between the two ends of an edge
  of an opaque top-layer face (a hole's rim included), half the excess height
  moves from the higher to the lower (never below rest), so the displacement's
  sum, the rim's volume, is kept.

Settling moves matter and never makes or loses any: a step moves as many
voxels in as out. It acts only on *active* tiles: those within
:func:`settle_reach` faces of a collider's rules window at some frame. A hole
``L`` layers deep slumps to its angle of repose within ``L * spacing /
tan(repose)`` of its edge, so the bound stops nothing that would move on a
flat ground, and it keeps settling from spreading over a long shot on a
slope steeper than the angle (region bakes add it to their halo).

Painted softness (:attr:`.state.GroundState.carvable`, ``rigid``) holds here too: no
voxel leaves a layer it keeps whole (a wall gives none, a roof does not drop), and a
rigid vertex neither gives nor takes in flattening.
"""

from __future__ import annotations

import math

import numpy as np

from .collision import LayerHit
from .displacement import top_normals
from .grid import Grid, vertices_of_faces
from .state import OPAQUE, GroundState


def settles(rp) -> bool:
    """Whether settling is on."""
    return rp.settle_rate > 0 and rp.repose_angle < 90


def settle_reach(grid: Grid, rp) -> int:
    """Faces beyond a collider's rules window that settling may reach: the
    width a hole of every layer slumps to at the angle of repose, and one."""
    if not settles(rp):
        return 0
    return math.ceil(grid.layers * grid.spacing / (math.tan(math.radians(rp.repose_angle)) * grid.cell)) + 1


def steps_between(t0: float | None, t1: float, rate: float, fps: float) -> int:
    """Settling steps in the shot-time interval (t0, t1] (timecodes; ``fps`` timecodes
    a second): the steps fall at k / rate seconds. None: the first frame, no step."""
    if t0 is None or rate <= 0:
        return 0
    return math.floor(t1 * rate / fps + 1e-9) - math.floor(t0 * rate / fps + 1e-9)


def depth(carved: np.ndarray) -> np.ndarray:
    """(nj, ni) int — carved layers from the top of each column of ``carved`` (L, nj, ni)."""
    L = carved.shape[0]
    return np.where(carved.all(axis=0), L, np.argmin(carved, axis=0))


def occupied_top(hits: list[LayerHit], window: tuple[int, int, int, int], layers: int) -> np.ndarray:
    """(nj, ni) int — the highest layer a collider is in at each column of a face
    window, at this frame (``layers`` where none is)."""
    j0, j1, i0, i1 = window
    out = np.full((j1 - j0, i1 - i0), layers, dtype=np.int64)
    for h in hits:
        a0, a1, b0, b1 = h.window
        ja, jb, ia, ib = max(a0, j0), min(a1, j1), max(b0, i0), min(b1, i1)
        if ja < jb and ia < ib:
            m = h.mask[ja - a0:jb - a0, ia - b0:ib - b0]
            view = out[ja - j0:jb - j0, ia - i0:ib - i0]
            view[m] = np.minimum(view[m], h.layer)
    return out


def refill(state: GroundState, vwin: tuple[int, int, int, int], start: np.ndarray, new: np.ndarray,
           hits: list[LayerHit], fraction: float, locked: np.ndarray, reach: int) -> tuple[np.ndarray, int]:
    """Refill the old holes beside one collider's rise (see the module).

    vwin : the vertex window of ``start`` and ``new``, (nj, ni) top-layer heights
        above rest before and after this frame's rise
    reach : faces from a hole within which a rise is next to it (the rings' width)

    Returns the new heights, lowered next to the holes by the volume restored,
    and the voxels restored.
    """
    from scipy import ndimage  # (on first use: importing SciPy is 0.3 s of a start-up)
    g = state.grid
    j0, j1, i0, i1 = vwin
    if j1 - j0 < 2 or i1 - i0 < 2 or fraction <= 0:
        return new, 0
    fw = (j0, j1 - 1, i0, i1 - 1)
    carved = state.opacity[:, j0:j1 - 1, i0:i1 - 1] == 0
    d = depth(carved)
    holes = (d > 0) & (occupied_top(hits, fw, g.layers) == g.layers)
    rise = np.maximum(np.maximum(new, 0.0) - np.maximum(start, 0.0), 0.0)  # what rose above rest
    rising = rise > 0
    if not holes.any() or not rising.any():
        return new, 0
    near = rising & ndimage.binary_dilation(vertices_of_faces(holes), iterations=max(1, reach))
    if not near.any():
        return new, 0
    # the holes it refills: those within the same reach of that rise
    beside = near[:-1, :-1] | near[1:, :-1] | near[:-1, 1:] | near[1:, 1:]
    holes &= ndimage.binary_dilation(beside, iterations=max(1, reach))
    volume = float(rise[near].sum()) * g.face_area
    voxel = g.face_area * g.spacing
    n = min(int(math.floor(fraction * volume / voxel)), int(d[holes].sum()))
    if n <= 0:
        return new, 0
    # The voxels of the holes, deepest first, then in row order: each column from its bottom up.
    kk, jj, ii = [], [], []
    left = n
    for k in range(g.layers - 1, -1, -1):
        fj, fi = np.nonzero(holes & (d > k))
        take = min(left, len(fj))
        kk.append(np.full(take, k)), jj.append(fj[:take]), ii.append(fi[:take])
        left -= take
        if not left:
            break
    kk, jj, ii = np.concatenate(kk), np.concatenate(jj) + j0, np.concatenate(ii) + i0
    state.set_voxels(kk, jj, ii, OPAQUE)
    _rest_normals_where_whole(state, kk, jj, ii, locked)
    out = new.copy()
    keep = 1.0 - n * voxel / volume  # the rise next to the holes gives up exactly n voxels
    out[near] = np.maximum(start[near], 0.0) + rise[near] * keep
    return out, n


def _rest_normals_where_whole(state: GroundState, kk, jj, ii, locked: np.ndarray) -> None:
    """Vertices of restored voxels whose faces in their layer are all opaque again
    take the rest surface's normal; top-layer ones are no longer rim-locked."""
    g = state.grid
    if not len(kk):
        return
    kk = np.asarray(kk, dtype=np.int64)
    vk = np.tile(kk, 4)
    vj = np.concatenate([jj, jj, jj + 1, jj + 1])
    vi = np.concatenate([ii, ii + 1, ii, ii + 1])
    key = np.unique((vk * (g.nv + 1) + vj) * (g.nu + 1) + vi)
    vk, rem = np.divmod(key, (g.nv + 1) * (g.nu + 1))
    vj, vi = np.divmod(rem, g.nu + 1)
    whole = np.ones(len(key), dtype=bool)
    for a in (0, 1):
        for b in (0, 1):
            fj, fi = vj - a, vi - b
            ok = (fj >= 0) & (fj < g.nv) & (fi >= 0) & (fi < g.nu)
            whole[ok] &= state.opacity[vk[ok], fj[ok], fi[ok]] != 0
    vk, vj, vi = vk[whole], vj[whole], vi[whole]
    if len(vk):
        state.set_normals_many(vk, vj, vi, state.rest_normals[vj, vi])
        top = vk == 0
        if top.any():  # the top layer's: no longer rim-locked, they take their geometry's normal
            tj, ti = vj[top], vi[top]
            locked[tj, ti] = False
            top_normals(state, (int(tj.min()), int(tj.max()) + 1, int(ti.min()), int(ti.max()) + 1), locked)


def settle(state: GroundState, steps: int, tiles: set[tuple[int, int]], hits: list[LayerHit], rp,
           face_heights: np.ndarray, locked: np.ndarray) -> int:
    """Run ``steps`` settling steps over the active ``tiles`` (this state's tile
    indices); returns the voxels moved. ``hits``: every collider's at this frame.
    Restored voxels lose their rim normals as refilled ones do."""
    from scipy import ndimage  # (on first use: importing SciPy is 0.3 s of a start-up)
    if steps <= 0 or not tiles or not settles(rp):
        return 0
    g = state.grid
    rows, cols = [t[0] for t in tiles], [t[1] for t in tiles]
    j0, _, i0, _ = g.tile_faces(min(rows), min(cols))
    _, j1, _, i1 = g.tile_faces(max(rows), max(cols))
    active = np.zeros((j1 - j0, i1 - i0), dtype=bool)
    for r, c in tiles:
        a0, a1, b0, b1 = g.tile_faces(r, c)
        active[a0 - j0:a1 - j0, b0 - i0:b1 - i0] = True
    # Only columns with a carved voxel take part (a voxel moves only into a hole, and only
    # a column beside one gives), and each step reaches no more than two columns
    # further: the steps run over the rectangle around them, grown by that, alone.
    live = (state.opacity[:, j0:j1, i0:i1] == 0).any(axis=0)
    raised = state.displacement[j0:j1 + 1, i0:i1 + 1] > 0
    live |= raised[:-1, :-1] | raised[1:, :-1] | raised[:-1, 1:] | raised[1:, 1:]  # a rim flattens too
    if not live.any():
        return 0
    rows, cols = np.flatnonzero(live.any(axis=1)), np.flatnonzero(live.any(axis=0))
    grow = 2 * steps + 2  # a step's passes reach two columns along an axis, and its stair test one more
    a0, a1 = max(int(rows[0]) - grow, 0), min(int(rows[-1]) + 1 + grow, j1 - j0)
    b0, b1 = max(int(cols[0]) - grow, 0), min(int(cols[-1]) + 1 + grow, i1 - i0)
    active = active[a0:a1, b0:b1]
    j0, j1, i0, i1 = j0 + a0, j0 + a1, i0 + b0, i0 + b1
    occ = occupied_top(hits, (j0, j1, i0, i1), g.layers)
    base = face_heights[j0:j1, i0:i1]
    thr = math.tan(math.radians(rp.repose_angle)) * g.cell
    moved = 0
    for _ in range(steps):
        for axis in (1, 0):
            for parity in (0, 1):
                moved += _slump(state, (j0, j1, i0, i1), active, occ, base, thr, axis, parity, locked)
        moved += _drop_roofs(state, (j0, j1, i0, i1), active, occ, locked)
        changed = np.zeros((j1 - j0 + 1, i1 - i0 + 1), dtype=bool)
        for axis in (1, 0):
            for parity in (0, 1):
                changed |= _flatten(state, (j0, j1, i0, i1), active, thr, axis, parity)
        if changed.any():  # the normals of the flattened vertices and of those beside them
            vj, vi = np.nonzero(ndimage.binary_dilation(changed))
            top_normals(state, (int(vj.min()) + j0, int(vj.max()) + j0 + 1,
                                int(vi.min()) + i0, int(vi.max()) + i0 + 1), locked)
    return moved


def _pairs(g: Grid, win, n: int, axis: int, parity: int) -> tuple[tuple, tuple, int]:
    """Index pairs (a, b) of neighbours along ``axis`` (1: x, 0: y) over ``n`` entries
    of a window starting at ``win``'s corner: b is the next entry, and a's ground
    index has the ``parity``, so every window pairs the ground the same way.
    Returns a, b and the first entry of a."""
    j0, _, i0, _ = win
    first = ((g.i_off + i0) if axis == 1 else (g.j_off + j0)) % 2
    start = (parity - first) % 2
    a = [slice(None)] * 2
    b = [slice(None)] * 2
    a[axis] = slice(start, n - 1, 2)
    b[axis] = slice(start + 1, n, 2)
    return tuple(a), tuple(b), start


def _flatten(state, win, active, thr, axis, parity) -> np.ndarray:
    """One pass of rim flattening: between the two ends of an edge of an opaque
    top-layer face whose heights differ by more than the angle allows, half the
    excess of displacement moves from the higher to the lower (never below rest), so
    the sum of displacement, the rim's volume, stays what it was."""
    g = state.grid
    j0, j1, i0, i1 = win
    fa = active & (state.opacity[0, j0:j1, i0:i1] != 0)
    # Matter flows along the surface: between the two ends of an edge of an active,
    # opaque face, the rim of a hole included. Vertices on the window's border take
    # no part (the window ends where the active tiles do, or far from any change).
    inner = np.zeros((j1 - j0 + 1, i1 - i0 + 1), dtype=bool)
    inner[1:-1, 1:-1] = True
    disp = state.displacement[j0:j1 + 1, i0:i1 + 1]
    h = state.rest[j0:j1 + 1, i0:i1 + 1] + disp
    a, b, _ = _pairs(g, win, h.shape[axis], axis, parity)
    # the faces either side of each edge (a, b): on an x edge the faces below and above
    pad = np.pad(fa, 1, constant_values=False)
    if axis == 1:
        surf = pad[:-1, 1:-1] | pad[1:, 1:-1]  # (nj + 1, ni): edge (j, i)-(j, i + 1)
    else:
        surf = pad[1:-1, :-1] | pad[1:-1, 1:]  # (nj, ni + 1): edge (j, i)-(j + 1, i)
    edge = surf[a]
    diff = h[a] - h[b]
    step = g.du if axis == 1 else g.dv
    limit = thr * step / g.cell  # the angle's rise over one edge
    pair = inner[a] & inner[b] & edge & (np.abs(diff) > limit)
    if state.rigid is not None:  # painted softness: a rigid vertex neither gives nor takes
        rigid = state.rigid[j0:j1 + 1, i0:i1 + 1]
        pair &= ~rigid[a] & ~rigid[b]
    if not pair.any():
        return np.zeros(h.shape, dtype=bool)
    move = np.where(pair, 0.5 * (np.abs(diff) - limit), 0.0)
    move = np.where(diff > 0, np.minimum(move, disp[a]), np.minimum(move, disp[b]))
    new = disp.copy()
    give = np.where(diff > 0, move, -move)  # from a to b where a is higher
    new[a] -= give
    new[b] += give
    new = np.maximum(new, 0.0)
    changed = new != disp
    state.set_displacement((j0, j1 + 1, i0, i1 + 1), new)
    return changed



def _slump(state, win, active, occ, base, thr, axis, parity, locked) -> int:
    """One pass of wall slumping over pairs of neighbours along ``axis`` (1: x, 0: y)."""
    g = state.grid
    j0, j1, i0, i1 = win
    L, sp = g.layers, g.spacing
    d = depth(state.opacity[:, j0:j1, i0:i1] == 0)
    floor = np.minimum(d, occ)  # a collider in the column is a floor
    surface = base - floor * sp
    can_give = active & (d < occ)  # its top voxel lies above any collider in it
    if state.carvable is not None:  # painted softness: ... and in a layer it lets be carved
        can_give &= d < state.carvable[j0:j1, i0:i1]
    can_take = active & (floor > 0)
    n = surface.shape[axis]
    a, b, start = _pairs(g, win, n, axis, parity)
    # A step of two layers or more slumps where it is steeper than the angle; a step
    # of one layer only where the stair goes on beside it (a one-layer stair may be
    # gentler than it looks pair by pair), so no voxel moves back uphill.
    pad = [(0, 0), (0, 0)]
    pad[axis] = (1, 1)
    wide = np.pad(surface, pad, mode="edge")
    wact = np.pad(active, pad, constant_values=False)
    before = [slice(None)] * 2
    after = [slice(None)] * 2
    before[axis] = slice(start, n - 1, 2)  # a - 1, in the padded array
    after[axis] = slice(start + 3, n + 2, 2)  # b + 1
    sa, sb = surface[a], surface[b]
    # a neighbour that is no active column (or past the window) stands for the column itself
    up = np.where(wact[tuple(before)], wide[tuple(before)], sa)
    down = np.where(wact[tuple(after)], wide[tuple(after)], sb)
    diff = sa - sb
    eps = 1e-9 * sp
    big = np.abs(diff) > max(thr, 2 * sp - eps)
    one = (np.abs(diff) > thr) & (np.abs(diff) >= sp - eps)
    fwd = (diff > 0) & (big | one & (np.maximum(up - sb, sa - down) > 2 * thr)) & can_give[a] & can_take[b]
    back = (diff < 0) & (big | one & (np.maximum(down - sa, sb - up) > 2 * thr)) & can_give[b] & can_take[a]
    if not (fwd.any() or back.any()):
        return 0
    give = np.zeros_like(active)
    take = np.zeros_like(active)
    give[a] |= fwd
    take[b] |= fwd
    give[b] |= back
    take[a] |= back
    gj, gi = np.nonzero(give)
    tj, ti = np.nonzero(take)
    state.set_voxels(d[gj, gi], gj + j0, gi + i0, 0)
    kk, jj, ii = floor[tj, ti] - 1, tj + j0, ti + i0
    state.set_voxels(kk, jj, ii, OPAQUE)
    _rest_normals_where_whole(state, kk, jj, ii, locked)
    return int(len(gj))


def _drop_roofs(state, win, active, occ, locked) -> int:
    """Every unsupported tunnel roof, in a column no collider is in, drops one layer."""
    g = state.grid
    j0, j1, i0, i1 = win
    L = g.layers
    carved = state.opacity[:, j0:j1, i0:i1] == 0
    d = depth(carved)
    k = np.arange(L)[:, None, None]
    # below the first opaque run: the first carved layer under it
    below = carved & (k > d[None])
    runs = np.where(below.any(axis=0), np.argmax(below, axis=0), L)
    roof = active & (occ == L) & (d < L) & (runs < L)
    if state.carvable is not None:  # painted softness: a roof in a layer it keeps whole holds
        roof &= d < state.carvable[j0:j1, i0:i1]
    fj, fi = np.nonzero(roof)
    if not len(fj):
        return 0
    state.set_voxels(d[fj, fi], fj + j0, fi + i0, 0)
    kk, jj, ii = runs[fj, fi], fj + j0, fi + i0
    state.set_voxels(kk, jj, ii, OPAQUE)
    _rest_normals_where_whole(state, kk, jj, ii, locked)
    return int(len(fj))
