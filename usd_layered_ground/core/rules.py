"""The interaction rules of the thesis, applied once per frame.

- Rim normals (III.2.3, IV.4): in every layer the collider crosses, the
  vertices on the rim of the carved region and one more ring around it take
  the inverse of the collider's outward normal at its point closest to them.
  Only vertices within 90 degrees of the direction of motion change.
- Top-layer displacement (IV.5.3, IV.6): rings grown around the top layer's
  contact region are lifted by their translation heights, scaled by the
  penetration depth (IV.6.1), smoothed by the adaptive filter (III.2.5) and
  gated by the motion case (III.2.6, IV.6).
- Upward motion from below (IV.6.3): the top layer bulges in the shape of the
  collider's footprint before the collider breaks through.

Several colliders: every collider's proposal is computed from the state at
the start of the frame and the proposals are combined by their maximum, so the
order of colliders never matters. Carving is their union.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from .collision import LayerHit, Posed
from .grid import Grid
from .rings import adaptive_filter, euclidean_distance, grid_rings, ring_lift
from .state import GroundState

#: Motion slower than this many cells per frame counts as no motion.
STILL = 1e-6
#: Motion within this many degrees of the horizontal counts as lateral.
LATERAL_ANGLE = 15.0
#: Half-angle of the front cone of a lateral motion, which gets the full height.
FRONT_HALF_ANGLE = 45.0
#: Conserve mode rescales a frame's height increments by at most this factor.
CONSERVE_MAX_SCALE = 50.0

NONE, DOWNWARD, ANGLED, LATERAL, UPWARD = "none", "downward", "angled", "lateral", "upward"


@dataclass
class RuleParams:
    """The rule parameters, in the units the kernels use."""

    ring_heights: np.ndarray  #: (R,) fractions of the penetration depth
    filter_sizes: np.ndarray  #: (R,) box half-widths, vertices
    scale: float
    cap: float  #: highest displacement, stage units
    euclidean: bool
    blend: float
    downward_angle: float  #: degrees
    compression: float
    conserve: bool

    @classmethod
    def from_params(cls, p, grid: Grid) -> "RuleParams":
        return cls(np.asarray(p.ring_heights, float), np.asarray(p.filter_sizes, int),
                   p.displacement_scale, p.displacement_max * grid.spacing,
                   p.ring_metric == "euclidean", p.blend, p.downward_angle, p.compression, p.conserve)

    @property
    def margin(self) -> int:
        """Vertices around a collider's footprint that its rings and filter can reach."""
        return len(self.ring_heights) + int(self.filter_sizes.max(initial=0)) + 2


def classify(velocity: np.ndarray, cell: float, *, downward_angle: float) -> str:
    """Motion case of a velocity (ground frame, stage units per timecode)."""
    if not np.all(np.isfinite(velocity)):
        raise ValueError(f"velocity {tuple(np.asarray(velocity).tolist())} is not finite")
    speed = float(np.linalg.norm(velocity))
    if speed < STILL * cell:
        return NONE
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, -velocity[2] / speed))))
    if elevation >= downward_angle:
        return DOWNWARD
    if elevation >= LATERAL_ANGLE:
        return ANGLED
    if elevation > -LATERAL_ANGLE:
        return LATERAL
    return UPWARD


@dataclass
class ColliderFrame:
    """What the rules need of one collider at one frame."""

    posed: Posed  #: pose at the frame's timecode
    velocity: np.ndarray  #: (3,) ground frame, per timecode
    hits: list[LayerHit] = field(default_factory=list)  #: every layer hit this frame, all sub-steps

    @property
    def centre(self) -> np.ndarray:
        lo, hi = self.posed.ground_bounds
        return 0.5 * (lo + hi)


@dataclass
class RuleStats:
    displaced_delta: float = 0.0  #: change of the volume above the rest surface, stage units^3
    cases: dict[str, str] = field(default_factory=dict)  #: collider -> motion case


def _vertex_window(grid: Grid, posed: Posed, grow: int) -> tuple[int, int, int, int] | None:
    lo, hi = posed.ground_bounds
    fw = grid.face_window(lo[0], lo[1], hi[0], hi[1], grow=grow)
    if fw is None:
        return None
    j0, j1, i0, i1 = fw
    return j0, j1 + 1, i0, i1 + 1


def _vertices_of_faces(faces: np.ndarray) -> np.ndarray:
    """(nj + 1, ni + 1) bool — vertices of any true face of (nj, ni)."""
    v = np.zeros((faces.shape[0] + 1, faces.shape[1] + 1), dtype=bool)
    v[:-1, :-1] |= faces
    v[1:, :-1] |= faces
    v[:-1, 1:] |= faces
    v[1:, 1:] |= faces
    return v


def _window_mask(hits: list[LayerHit], layer: int, vwin) -> np.ndarray | None:
    """Faces of ``layer`` hit this frame, over the face window matching vwin."""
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


def _footprint(hits: list[LayerHit], vwin) -> np.ndarray | None:
    """Faces hit in any layer this frame, projected onto the window."""
    out = None
    for k in sorted({h.layer for h in hits}):
        m = _window_mask(hits, k, vwin)
        if m is not None:
            out = m if out is None else out | m
    return out


# ---------------------------------------------------------------------------
# Rim normals


def rim_vertices_stack(carved: np.ndarray) -> np.ndarray:
    """(layers, nj + 1, ni + 1) bool — rim of the carved faces plus one ring
    around it, in every layer of a stack at once.

    carved : (layers, nj, ni) bool — carved faces of each layer over a window

    The rim is the vertices shared by a carved and an opaque face (IV.4); the
    extra ring is the opaque vertices next to the rim (Fig. 29).
    """
    nk, nj, ni = carved.shape
    touch_carved = np.zeros((nk, nj + 1, ni + 1), dtype=bool)
    touch_open = np.zeros_like(touch_carved)
    for a in (slice(0, nj), slice(1, nj + 1)):
        for b in (slice(0, ni), slice(1, ni + 1)):
            touch_carved[:, a, b] |= carved
            touch_open[:, a, b] |= ~carved
    rim = touch_carved & touch_open
    grown = rim.copy()  # 3 x 3 dilation of each layer, by shifts
    grown[:, 1:, :] |= rim[:, :-1, :]
    grown[:, :-1, :] |= rim[:, 1:, :]
    g2 = grown.copy()
    g2[:, :, 1:] |= grown[:, :, :-1]
    g2[:, :, :-1] |= grown[:, :, 1:]
    return rim | (g2 & ~touch_carved)


def motion_gate(positions: np.ndarray, centre: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """(N,) bool — vertices within 90 degrees of the direction of motion (all,
    when there is no motion): only these change at this frame (III.2.3)."""
    if not np.any(velocity):
        return np.ones(len(positions), dtype=bool)
    return (positions - centre) @ velocity >= 0


def propose_rim_normals(state: GroundState, cf: ColliderFrame) -> tuple | None:
    """Rim normals one collider asks for, every crossed layer at once:
    ``(layer, vj, vi, normals, distance)`` arrays, or None.

    The normal is the inverse of the collider's outward normal at its point
    closest to the vertex; ``distance`` is how far that point is, which picks
    the winner where two colliders' rims meet.
    """
    g = state.grid
    vwin = _vertex_window(g, cf.posed, grow=2)
    if vwin is None:
        return None
    j0, j1, i0, i1 = vwin
    ks = np.array(sorted({h.layer for h in cf.hits}), dtype=np.int64)
    if len(ks) == 0:
        return None
    # Every crossed layer at once: (layers, faces j, faces i).
    carved = state.opacity[ks, j0:j1 - 1, i0:i1 - 1] == 0
    sel = rim_vertices_stack(carved)
    # Vertices on the window's own border may border faces outside it.
    if j0 > 0:
        sel[:, 0, :] = False
    if j1 < g.nv + 1:
        sel[:, -1, :] = False
    if i0 > 0:
        sel[:, :, 0] = False
    if i1 < g.nu + 1:
        sel[:, :, -1] = False
    kk, vj, vi = np.nonzero(sel)
    if len(kk) == 0:
        return None
    vj, vi, layer = vj + j0, vi + i0, ks[kk]
    h = state.rest[vj, vi] - layer * g.spacing
    top = layer == 0
    h[top] += state.displacement[vj[top], vi[top]]
    pos = np.stack([g.vertex_x[vi], g.vertex_y[vj], h], axis=1)
    keep = motion_gate(pos, cf.centre, cf.velocity)
    if not keep.any():
        return None
    layer, vj, vi, pos = layer[keep], vj[keep], vi[keep], pos[keep]
    # One closest-point query for every layer's rim at once.
    q_local, n_local = cf.posed.shape.closest(cf.posed.to_local_points(pos))
    q = q_local @ cf.posed.to_ground[:3, :3].T + cf.posed.to_ground[:3, 3]
    dist = np.linalg.norm(q - pos, axis=1)
    normals = 0.0 - cf.posed.normals_to_ground(n_local)  # the inverse faces the collider
    return layer, vj, vi, normals, dist


def apply_rim_normals(state: GroundState, frames: list[ColliderFrame], locked: np.ndarray) -> int:
    """Turn rim normals toward the colliders in every layer they cross.

    Where several colliders claim a vertex, the one whose surface is nearest
    wins (ties: the first prim path in name order), whatever their order.
    """
    props = [got for cf in sorted(frames, key=lambda f: f.posed.name)
             if (got := propose_rim_normals(state, cf)) is not None]
    if not props:
        return 0
    layer, vj, vi, n, d = (np.concatenate(x) for x in zip(*props))
    if len(props) > 1:
        g = state.grid
        key = (layer * (g.nv + 1) + vj) * (g.nu + 1) + vi
        # stable sort by (vertex, distance): the first of each vertex is the nearest,
        # and between equals the earlier collider in name order
        order = np.lexsort((d, key))
        _, first = np.unique(key[order], return_index=True)
        pick = order[first]
        layer, vj, vi, n = layer[pick], vj[pick], vi[pick], n[pick]
    top = layer == 0
    locked[vj[top], vi[top]] = True
    return state.set_normals_many(layer, vj, vi, n)


# ---------------------------------------------------------------------------
# Top-layer displacement


def _gate_heights(prev: np.ndarray, target: np.ndarray, case: str, xs: np.ndarray, ys: np.ndarray,
                  centre: np.ndarray, velocity: np.ndarray, blend: float) -> np.ndarray:
    """Combine the filtered target with the previous heights by motion case (IV.6)."""
    if case in (NONE, DOWNWARD, UPWARD):
        return np.maximum(prev, target)  # rise all around
    d = velocity[:2] / max(np.linalg.norm(velocity[:2]), 1e-300)
    qx, qy = np.meshgrid(xs - centre[0], ys - centre[1])
    qn = np.hypot(qx, qy)
    cos = np.where(qn > 0, (qx * d[0] + qy * d[1]) / np.maximum(qn, 1e-300), 1.0)
    if case == ANGLED:
        # The overlapping shape: all around, biased forward (Figs. 40-42).
        gain = blend + (1.0 - blend) * 0.5 * (1.0 + cos)
        return np.maximum(prev, gain * target)
    # Lateral (Figs. 43-45): full height in front, a blended fraction averaged
    # with the previous height toward the sides, nothing behind.
    front = cos >= math.cos(math.radians(FRONT_HALF_ANGLE))
    side = (cos >= 0) & ~front
    out = prev.copy()
    out[front] = np.maximum(prev[front], target[front])
    out[side] = np.maximum(prev[side], 0.5 * (prev[side] + blend * target[side]))
    return out


def propose_displacement(state: GroundState, cf: ColliderFrame, rp: RuleParams, case: str):
    """This collider's proposed top-layer heights: ``(vwin, heights, changes)`` or None.

    heights : (nj, ni) — never below the frame's starting heights
    changes : (nj, ni) bool — the vertices this collider's rule may move
    """
    g = state.grid
    vwin = _vertex_window(g, cf.posed, grow=rp.margin)
    if vwin is None or len(rp.ring_heights) == 0:
        return None
    j0, j1, i0, i1 = vwin
    prev = state.displacement[j0:j1, i0:i1]
    rest = state.rest[j0:j1, i0:i1]
    xs, ys = g.vertex_x[i0:i1], g.vertex_y[j0:j1]
    top_faces = _window_mask(cf.hits, 0, vwin)
    lo, hi = cf.posed.ground_bounds
    if top_faces is not None and top_faces.any():
        contact = _vertices_of_faces(top_faces)
        # IV.6.1: the deeper the collider below the surface, the higher the rim.
        depth = max(0.0, float(rest[contact].max()) - lo[2])
        unit = depth * rp.scale * (1.0 - rp.compression)
        if rp.euclidean:
            dist = euclidean_distance(contact, g.du, g.dv, g.cell)
            lift = ring_lift(dist, rp.ring_heights, euclidean=True) * unit
            rings = np.where(contact, 0, np.minimum(np.ceil(dist), len(rp.ring_heights) + 1)).astype(np.int16)
            rings[rings > len(rp.ring_heights)] = -1
        else:
            rings = grid_rings(contact, len(rp.ring_heights))
            lift = ring_lift(rings, rp.ring_heights, euclidean=False) * unit
        blocky = np.where(rings > 0, np.minimum(lift, rp.cap), prev)
        blocky[contact] = 0.0
        target = np.minimum(adaptive_filter(blocky, rings, sizes=rp.filter_sizes), rp.cap)
        changes = rings > 0
        gated = _gate_heights(prev, target, DOWNWARD if case == UPWARD else case, xs, ys,
                              cf.centre, cf.velocity, rp.blend)
        return vwin, np.where(changes, gated, prev), changes
    if case != UPWARD:
        return None
    # IV.6.3: from below, before breaching, bulge in the footprint's shape.
    foot = _footprint(cf.hits, vwin)
    if foot is None or not foot.any():
        return None
    fv = _vertices_of_faces(foot)
    gap = float(rest[fv].min()) - hi[2]
    reach = max(hi[2] - lo[2], g.cell)
    if gap <= 0 or gap >= reach:
        return None
    height = rp.cap * (1.0 - gap / reach) * (1.0 - rp.compression)
    inner = ndimage.distance_transform_edt(fv)
    profile = inner / inner.max()  # highest at the centre, least at the edges
    rings = grid_rings(fv, len(rp.ring_heights))
    blocky = np.where(fv, height * profile, np.where(rings > 0, 0.0, prev))
    sizes = rp.filter_sizes
    # The footprint is filtered like ring 1; the rings around it like their own.
    filt = adaptive_filter(blocky, np.where(fv, 1, rings), sizes=sizes)
    target = np.minimum(filt, rp.cap)
    changes = fv | (rings > 0)
    return vwin, np.where(changes, np.maximum(prev, target), prev), changes


def _top_normals(state: GroundState, vwin, locked: np.ndarray) -> None:
    """Recompute the top layer's normals from its displaced geometry (unlocked vertices)."""
    g = state.grid
    j0, j1, i0, i1 = vwin
    a0, a1, b0, b1 = max(j0 - 1, 0), min(j1 + 1, g.nv + 1), max(i0 - 1, 0), min(i1 + 1, g.nu + 1)
    h = state.rest[a0:a1, b0:b1] + state.displacement[a0:a1, b0:b1]
    dx = np.gradient(h, g.du, axis=1) if h.shape[1] > 1 else np.zeros_like(h)
    dy = np.gradient(h, g.dv, axis=0) if h.shape[0] > 1 else np.zeros_like(h)
    n = np.stack([-dx, -dy, np.ones_like(h)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n = n[j0 - a0:j1 - a0, i0 - b0:i1 - b0] + 0.0  # + 0.0 turns -0 into 0
    free = ~locked[j0:j1, i0:i1]
    vj, vi = np.nonzero(free)
    state.set_normals(0, vj + j0, vi + i0, n[vj, vi])


def apply_rules(state: GroundState, frames: list[ColliderFrame], rp: RuleParams,
                locked: np.ndarray, *, carved_total: float, displaced_total: float) -> RuleStats:
    """Apply every rule for one frame.

    locked : (nv + 1, nu + 1) bool — top-layer vertices whose normal faces a
        collider (rim normals persist; the geometry does not overwrite them)
    carved_total, displaced_total : volumes so far (stage units^3), for conserve mode
    """
    g = state.grid
    stats = RuleStats()
    stats.cases = {cf.posed.name: classify(cf.velocity, g.cell, downward_angle=rp.downward_angle)
                   for cf in frames}
    # Every proposal reads the frame's starting state ...
    proposals = [got for cf in frames
                 if (got := propose_displacement(state, cf, rp, stats.cases[cf.posed.name])) is not None]
    if proposals:
        ncols = g.nu + 1
        flat = [((np.arange(w[0], w[1])[:, None] * ncols + np.arange(w[2], w[3])[None, :]).ravel())
                for w, _, _ in proposals]
        union = np.unique(np.concatenate(flat))
        start = state.displacement.ravel()[union]
        positions = [np.searchsorted(union, f) for f in flat]
        # ... and they combine by their maximum, so collider order never matters.
        raw = start.copy()
        moving = np.zeros(len(union), dtype=bool)
        for pos, (_, heights, changes) in zip(positions, proposals):
            np.maximum.at(raw, pos, heights.ravel())
            moving[pos[changes.ravel()]] = True
        carved_pos = np.concatenate([
            pos[_vertices_of_faces(state.opacity[0, w[0]:w[1] - 1, w[2]:w[3] - 1] == 0).ravel()]
            for pos, (w, _, _) in zip(positions, proposals)])
        area = g.du * g.dv

        def settle(gain: float) -> np.ndarray:
            out = np.where(moving, np.maximum(start, np.minimum(gain * raw, rp.cap)), start)
            # Carved faces of the top layer keep their vertices at rest (IV.5.3).
            out[carved_pos] = 0.0
            return out

        def volume(h: np.ndarray) -> float:
            return float((np.maximum(h, 0) - np.maximum(start, 0)).sum()) * area

        new = settle(1.0)
        if rp.conserve:
            # III.2.4: scale the frame's rim so the displaced volume follows the
            # carved one; the rise grows monotonically with the gain: bisect it.
            need = (1.0 - rp.compression) * carved_total - displaced_total
            lo, hi = 0.0, CONSERVE_MAX_SCALE
            if volume(settle(hi)) <= need:
                new = settle(hi)
            elif volume(settle(lo)) >= need:
                new = settle(lo)
            else:
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if volume(settle(mid)) < need else (lo, mid)
                new = settle(hi)
        stats.displaced_delta = volume(new)
        for pos, (w, _, _) in zip(positions, proposals):
            j0, j1, i0, i1 = w
            state.set_displacement(w, new[pos].reshape(j1 - j0, i1 - i0))
    apply_rim_normals(state, frames, locked)
    for w, _, _ in proposals:
        _top_normals(state, w, locked)
    return stats
